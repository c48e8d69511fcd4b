"""Bad input through the real command line: one line on stderr starting ``armor-mav: error:``, no traceback."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from sitl_support import REPO

from armor_mav.daemon.records import TickRecord
from armor_mav.flightlog import FlightLog
from armor_mav.launcher import LaunchError, SitlProcess

SCENARIO = REPO / "simulator" / "scenarios" / "gps_drift.toml"


def cli(*args: str, timeout: float = 120) -> tuple[subprocess.CompletedProcess, float]:
    t = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "armor_mav.cli", *args], capture_output=True, text=True, cwd=REPO,
                       timeout=timeout)
    return p, time.monotonic() - t


def assert_one_line_error(p: subprocess.CompletedProcess, *words: str) -> None:
    assert p.returncode != 0, p.stdout
    assert "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armor-mav: error:"), p.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture
def bad_scenario(tmp_path):
    path = tmp_path / "huge.toml"
    path.write_text(SCENARIO.read_text().replace("magnitude = 15.0", "magnitude = 1e9"))
    assert path.read_text() != SCENARIO.read_text()
    return path


def test_demo_unknown_controller_is_refused_before_flying(tmp_path):
    out = tmp_path / "demo"
    p, _ = cli("demo", "--controllers", "pid,doesnotexist", "--out", str(out), "--fly-for", "1")
    assert_one_line_error(p, "unknown controller 'doesnotexist'")
    assert p.returncode == 2
    assert "flying" not in p.stdout and not out.exists()  # nothing flew, not even pid


def test_demo_scenario_out_of_range_is_one_line_at_once(tmp_path, bad_scenario):
    out = tmp_path / "demo"
    p, took = cli("demo", "--scenario", str(bad_scenario), "--controllers", "pid", "--out", str(out),
                  "--fly-for", "1")
    assert_one_line_error(p, "huge.toml", "magnitude", "outside")
    assert took < 20 and not out.exists()


def test_the_sitls_own_error_reaches_the_launcher(bad_scenario):
    t = time.monotonic()
    with pytest.raises(LaunchError) as e:
        SitlProcess(lockstep=True, scenario=bad_scenario, quiet=True).start()
    assert "magnitude" in str(e.value) and "outside" in str(e.value)
    assert time.monotonic() - t < 15


def _log(path, ticks: list[dict]) -> None:
    log = FlightLog(path, {"controller": "pid"})
    for k, t in enumerate(ticks):
        log.write(TickRecord.TOPIC, t, t_ns=1_000_000_000 + k * 33_000_000)
    log.close()


def test_replay_rerun_of_a_log_with_no_ticks(tmp_path):
    path = tmp_path / "empty.mcap"
    _log(path, [])
    p, _ = cli("replay", str(path), "--controller", "flown")
    assert_one_line_error(p, "no control ticks")
    plain, _ = cli("replay", str(path))  # the summary alone still works
    assert plain.returncode == 0 and "ticks 0" in plain.stdout


def test_replay_of_ticks_without_t_boot(tmp_path):
    path = tmp_path / "old.mcap"
    tick = {"tick": 1, "pos": [0, 0, -5], "goal": [0, 0, -5], "obs": [0.0] * 12, "action": [0, 0, 0]}
    _log(path, [tick, {**tick, "tick": 2}])
    p, _ = cli("replay", str(path))
    assert_one_line_error(p, "t_boot", "old.mcap")


@pytest.mark.parametrize("args, words", [
    (("--missions", "0"), ("--missions",)),
    (("--goal-distance", "5"), ("--goal-distance", "MIN,MAX")),
    (("--goal-distance", "20,5"), ("--goal-distance",)),
    (("--carrot", "-1"), ("--carrot",)),
    (("--fly-on",), ("--until-attack-end",)),
])
def test_evaluate_refuses_bad_options_in_one_line(args, words):
    """Also as ``python -m armor_mav.cli``, where a sub-command's UserError must still be the one main() catches."""
    p, _ = cli("evaluate", "--controller", "pid", "--attack", "gps", *args)
    assert p.returncode == 2
    assert_one_line_error(p, *words)
