"""Campaigns on Ray: the smoke campaign matches the local engine mission by mission, a killed worker loses
and duplicates nothing, and ``--resume`` completes an interrupted campaign with the same table.

The Ray tests skip when Ray is not installed (``pip install 'armor-mav[ray]'``; the dev extra has it)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sitl_support import REPO

from training.campaign import load_campaign, run_campaign
from training.campaign_results import RESULTS_FILE, read_records

SMOKE = REPO / "campaigns" / "smoke.toml"


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_engine(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    run_campaign(load_campaign(SMOKE), out, workers=2, progress=False)
    return out


def _missions(out: Path) -> dict[tuple[str, int], dict]:
    _, records = read_records(out / RESULTS_FILE)
    keys = [(r["controller"], r["k"]) for r in records]
    assert len(keys) == len(set(keys)), f"a mission was recorded twice: {keys}"
    assert all(r["status"] == "done" for r in records), [r.get("error") for r in records]
    return {(r["controller"], r["k"]): r for r in records}


def _same_missions(a: Path, b: Path) -> None:
    ma, mb = _missions(a), _missions(b)
    assert set(ma) == set(mb) == {(c, k) for c in ("pid", "armor") for k in range(2)}
    for key in ma:
        assert ma[key]["rows"] == mb[key]["rows"], key  # in-process missions are bit-identical wherever flown


def _ray_workers_of_this_process() -> list[int]:
    """PIDs of Ray worker processes running a campaign task, descendants of this test process."""
    me, found = os.getpid(), []
    for p in filter(str.isdigit, os.listdir("/proc")):
        try:
            title = Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if not title.startswith(b"ray::_fly_task"):
            continue
        pid = int(p)
        while pid > 1:
            try:
                pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:
                break
            if pid == me:
                found.append(int(p))
                break
    return found


@pytest.mark.timeout(120)
def test_ray_smoke_campaign_matches_local_engine(local_ray, local_engine, tmp_path):
    rep = run_campaign(load_campaign(SMOKE), tmp_path, progress=False, engine="ray")
    assert rep["meta"]["engine"] == "ray" and rep["meta"]["missions_failed"] == 0
    _same_missions(local_engine, tmp_path)
    assert (tmp_path / "results.csv").read_text() == (local_engine / "results.csv").read_text()


@pytest.mark.timeout(120)
def test_killed_ray_worker_loses_and_duplicates_no_mission(local_ray, local_engine, tmp_path):
    killed: list[int] = []

    def kill_one_worker_mid_campaign() -> None:
        deadline = time.time() + 60
        while time.time() < deadline and not killed:
            _, done = read_records(tmp_path / RESULTS_FILE)
            busy = _ray_workers_of_this_process()
            if done and busy:  # one mission landed, others are in flight
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_worker_mid_campaign, daemon=True)
    killer.start()
    rep = run_campaign(load_campaign(SMOKE), tmp_path, progress=False, engine="ray")
    killer.join(5)
    assert killed, "no worker was running a mission after the first one landed"
    assert rep["meta"]["missions_failed"] == 0
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)  # the worker is gone, and Ray flew its mission again on another
    _same_missions(local_engine, tmp_path)


@pytest.mark.timeout(120)
def test_resume_completes_an_interrupted_campaign_with_the_same_table(local_engine, tmp_path):
    # one worker: the missions land one after the other, seconds apart, so the Ctrl-C after the first falls
    # well inside the campaign
    cmd = [sys.executable, "-m", "armor_mav.cli", "campaign", str(SMOKE), "--out", str(tmp_path), "--workers", "1",
           "--quiet"]
    # SIGINT back to its default in the child: a test run started in the background by a shell (``cmd &``)
    # inherits SIGINT ignored, and an ignored Ctrl-C would not interrupt the campaign
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 90
    while time.time() < deadline and not read_records(tmp_path / RESULTS_FILE)[1] and p.poll() is None:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C, as a terminal sends it to the whole process group
    p.communicate(timeout=30)
    done_before = len(read_records(tmp_path / RESULTS_FILE)[1])
    assert p.returncode == 130 and 1 <= done_before < 4, (p.returncode, done_before)
    assert not (tmp_path / "results.csv").exists()
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr
    _same_missions(local_engine, tmp_path)
    assert (tmp_path / "results.csv").read_text() == (local_engine / "results.csv").read_text()
    rebuilt = subprocess.run(cmd + ["--report-only"], capture_output=True, text=True, timeout=60)
    assert rebuilt.returncode == 0 and "rebuilt from the results file" in rebuilt.stdout
    assert json.loads((tmp_path / "results.json").read_text())["results"] == \
        json.loads((local_engine / "results.json").read_text())["results"]
