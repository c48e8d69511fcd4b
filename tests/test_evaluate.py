"""``armor-mav evaluate``: seeded, paired missions; metrics in the documented JSON; bad input refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from armor_mav.controllers import load_controller
from training.evaluate import evaluate, mission_schedule, wilson


def _cli(*args, timeout=300):
    return subprocess.run([str(Path(sys.executable).parent / "armor-mav"), "evaluate", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_json_output_and_gps_drift(tmp_path):
    out = tmp_path / "r.json"
    r = _cli("--controller", "pid", "--attack", "gps", "--missions", "2", "--episode-s", "25", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert "success (5 m)" in r.stdout and "state drift" in r.stdout and " m" in r.stdout
    d = json.loads(out.read_text())
    for k in ("controller", "attack", "missions", "success_5m", "success_0p5m", "crash", "drift_mean", "drift_std",
              "drift_unit"):
        assert k in d
    assert d["controller"] == "pid" and d["attack"] == "gps" and d["missions"] == 2 and d["drift_unit"] == "m"
    assert all(0.0 <= d[k] <= 1.0 for k in ("success_5m", "success_0p5m", "crash"))
    # the plain autopilot believes the spoofed position, so the true track departs from the clean mission's
    assert d["drift_mean"] > 0.5


def test_missions_are_the_same_for_every_controller():
    a = mission_schedule("gyro", 3, 1).specs[0]
    b = mission_schedule("gyro", 3, 1).specs[0]
    assert a == b and mission_schedule("gyro", 3, 2).specs[0] != a


def test_no_attack_has_no_drift_and_pid_reaches_goal():
    r = evaluate("pid", "none", 2, seed=5, episode_s=25.0, progress=False)
    assert r["success_5m"] == 1.0 and r["crash"] == 0.0
    assert r["drift_mean"] is None and r["drift_unit"] is None


def test_shipped_armor_flies_nominal_mission_to_goal():
    r = evaluate("armor", "none", 2, seed=0, episode_s=40.0, progress=False, controller=load_controller("armor"))
    assert r["crash"] == 0.0 and r["success_5m"] == 1.0, r


def test_wilson_interval():
    lo, hi = wilson(10, 20)
    assert lo < 0.5 < hi and np.isclose(lo + hi, 1.0)
    assert wilson(0, 20)[0] == 0.0 and wilson(20, 20)[1] == 1.0


def test_bad_input_is_one_line_error():
    for args in (["--controller", "pid", "--attack", "lidar", "--missions", "1"],
                 ["--controller", "pid", "--attack", "gps", "--missions", "0"]):
        r = _cli(*args)
        assert r.returncode == 2
        lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
        assert len(lines) == 1 and lines[0].startswith("armor-mav: error:"), r.stderr


def test_reference_flight_is_reproducible():
    """Drift pairing is only meaningful if the same seeded mission repeats exactly without attack."""
    from armor_mav.controllers import PidController
    from simulator.attacks import AttackSchedule
    from training.common import make_env
    from training.evaluate import fly_env_mission

    env = make_env({"attack": "none", "injection": "observation", "setpoint_base": "control", "episode_s": 5.0})
    env.reset(seed=0)
    try:
        a = fly_env_mission(PidController(), env, 11, AttackSchedule([]))
        fly_env_mission(PidController(), env, 12, mission_schedule("gps", 0, 0))
        b = fly_env_mission(PidController(), env, 11, AttackSchedule([]))
    finally:
        env.close()
    np.testing.assert_array_equal(a.trace, b.trace)


def test_until_attack_end_judges_success_under_attack():
    """pid believes spoofed GPS: judged when the attack stops, a > 5 m offset is a failure; after recovery
    (the full 80 s mission) the same mission succeeds."""
    under = evaluate("pid", "gps", 3, seed=0, progress=False, until_attack_end=True)
    full = evaluate("pid", "gps", 3, seed=0, progress=False)
    big = [i for i, m in enumerate(under["per_mission"]) if m["magnitude"] > 6.0]
    assert big, under["per_mission"]
    for i in big:
        assert not under["per_mission"][i]["success_5m"]
        assert full["per_mission"][i]["success_5m"]
