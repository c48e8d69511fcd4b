"""Campaigns: in-process and through real SITL + daemon processes, tables, refusal of bad files."""

import json
import subprocess
import sys

import numpy as np
import pytest

from simulator.attacks import ScenarioError
from training.campaign import load_campaign, run_campaign

SMALL = """
name = "t"
missions = 2
seed = 500
sensors = "white"      # in-process and MAVLink flights take off at different times: the same noise only if white
injection = "observation"
episode_s = 15.0
controllers = ["pid", "baseline-rl"]
attacks = ["none"]
[[attack]]
name = "gps-8m"
family = "gps"
magnitude = 8.0
direction = [0.0, 1.0, 0.0]
rate = 2.0
start = 2.0
duration = 12.0
"""


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("campaign") / "small.toml"
    p.write_text(SMALL)
    return p


@pytest.fixture(scope="module")
def in_process(campaign_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc")
    return run_campaign(load_campaign(campaign_file), out, workers=2, progress=False), out


def _check_outputs(report, out):
    assert (out / "results.csv").read_text().count("\n") == 1 + 4  # header + 2 controllers x 2 attacks
    md = (out / "results.md").read_text()
    assert "| attack | pid: success 5 m" in md and "| gps-8m |" in md and "| none |" in md
    data = json.loads((out / "results.json").read_text())
    assert {(r["controller"], r["attack"]) for r in data["results"]} == {
        (c, a) for c in ("pid", "baseline-rl") for a in ("none", "gps-8m")}
    for r in data["results"]:
        assert r["missions"] == 2 and 0.0 <= r["success_5m"] <= 1.0
        lo, hi = r["success_5m_ci95"]
        assert 0.0 <= lo <= r["success_5m"] <= hi <= 1.0


def test_in_process_campaign_table(in_process):
    report, out = in_process
    _check_outputs(report, out)
    by = {(r["controller"], r["attack"]): r for r in report["results"]}
    assert by[("pid", "none")]["success_5m"] == 1.0  # the plain autopilot reaches its goal without attack
    # the pid trusts the spoofed GPS: its final true position is about 8 m off the attack-free one
    drift = by[("pid", "gps-8m")]["drift_mean"]
    assert by[("pid", "gps-8m")]["drift_unit"] == "m" and 2.0 < drift < 9.0


@pytest.mark.timeout(900)
def test_mavlink_campaign_agrees_with_in_process(campaign_file, in_process, tmp_path):
    report, _ = in_process
    out = tmp_path / "mav"
    mav = run_campaign(load_campaign(campaign_file), out, workers=2, mavlink=True, progress=False)
    _check_outputs(mav, out)
    assert list((out / "flights").rglob("*.mcap"))  # every flight kept its log
    a = {(r["controller"], r["attack"]): r for r in report["results"]}
    b = {(r["controller"], r["attack"]): r for r in mav["results"]}
    for key in a:
        assert a[key]["success_5m"] == b[key]["success_5m"], key
        assert a[key]["crash"] == b[key]["crash"], key
        for pa, pb in zip(a[key]["final_positions"], b[key]["final_positions"]):
            assert np.linalg.norm(np.subtract(pa, pb)) < 1.0, (key, pa, pb)


@pytest.mark.parametrize("bad,needle", [
    (SMALL.replace('"baseline-rl"', '"autopilot9000"'), "unknown controller 'autopilot9000'"),
    (SMALL.replace("magnitude = 8.0", "magnitude = 80.0"), "outside [1, 20] m"),
    (SMALL.replace('attacks = ["none"]', 'attacks = ["none", "sonar"]'), "unknown attack"),
    (SMALL + "\nbogus = 1\n", "unknown key"),
    ("name = [", "not valid TOML"),
])
def test_bad_campaign_files_are_refused_before_flying(tmp_path, bad, needle):
    p = tmp_path / "bad.toml"
    p.write_text(bad)
    with pytest.raises(ScenarioError) as e:
        load_campaign(p)
    assert needle in str(e.value)
    r = subprocess.run([sys.executable, "-m", "armor_mav.cli", "campaign", str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_a_failed_mission_is_recorded_and_resume_flies_it(campaign_file, in_process, tmp_path, monkeypatch):
    import training.campaign as tc
    from training.campaign_results import RESULTS_FILE, ResultsError, read_records

    fly = tc.fly_campaign_mission_in_process

    def crash_on_mission_1(c, controller, k, keep_traces=False):
        if k == 1 and controller == "pid":
            raise RuntimeError("simulator crashed")
        return fly(c, controller, k, keep_traces=keep_traces)

    monkeypatch.setattr(tc, "fly_campaign_mission_in_process", crash_on_mission_1)
    rep = run_campaign(load_campaign(campaign_file), tmp_path, workers=1, progress=False)
    assert rep["meta"]["missions_failed"] == 1
    assert "- pid mission 1: RuntimeError: simulator crashed" in (tmp_path / "results.md").read_text()
    with pytest.raises(ResultsError, match="--resume"):
        run_campaign(load_campaign(campaign_file), tmp_path, workers=1, progress=False)
    monkeypatch.setattr(tc, "fly_campaign_mission_in_process", fly)
    rep = run_campaign(load_campaign(campaign_file), tmp_path, workers=1, progress=False, resume=True)
    assert rep["meta"]["missions_failed"] == 0 and len(read_records(tmp_path / RESULTS_FILE)[1]) == 5
    assert (tmp_path / "results.csv").read_text() == (in_process[1] / "results.csv").read_text()
    other = campaign_file.parent / "other.toml"
    other.write_text(SMALL.replace("seed = 500", "seed = 501"))
    with pytest.raises(ResultsError, match="another campaign"):
        run_campaign(load_campaign(other), tmp_path, workers=1, progress=False, resume=True)


@pytest.mark.parametrize("args,needle", [
    (["--engine", "ray", "--address", "not an address"], "bad --address 'not an address'"),
    (["--engine", "ray", "--address", "127.0.0.1:1"], "no Ray cluster answers at --address 127.0.0.1:1"),
    (["--address", "127.0.0.1:6379"], "--address needs --engine ray"),
    (["--report-only"], "no results file"),
])
def test_bad_engine_options_are_one_line_errors(campaign_file, tmp_path, args, needle):
    if "--engine" in args:
        pytest.importorskip("ray")
    r = subprocess.run([sys.executable, "-m", "armor_mav.cli", "campaign", str(campaign_file), "--out",
                        str(tmp_path / "o"), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and needle in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_engine_ray_without_ray_says_how_to_install(campaign_file, tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from armor_mav.cli import main; "
            f"sys.exit(main(['campaign', {str(campaign_file)!r}, '--engine', 'ray', '--out', {str(tmp_path)!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == "armor-mav: error: ray is not installed: pip install 'armor-mav[ray]'"
