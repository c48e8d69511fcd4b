"""Replay on a log written through FlightLog: attack windows vs alerts, errors, re-run, plot."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from armor_mav import replay, replay_plot
from armor_mav.controllers import load_controller
from armor_mav.flightlog import FlightLog
from armor_mav.observation import build_observation

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
WARNING = mavlink.MAV_SEVERITY_WARNING
GOAL = np.array([10.0, 0.0, -5.0])


def _packed(m):
    m.pack(MAV)
    return m


def _write_flight(path, perturb_tick: int | None = None) -> None:
    """60 s at 30 Hz flying north with pid; the SITL announces a GPS attack 20-40 s, an alert fires at 21.5 s."""
    ctrl = load_controller("pid")
    ctrl.reset()
    log = FlightLog(path, {"controller": "pid"})
    t0 = 1_000_000_000_000
    pos = np.array([0.0, 0.0, -5.0])
    for k in range(1800):
        t_boot = 10.0 + k / 30.0
        t_ns = t0 + int(k * 1e9 / 30)
        lp = _packed(MAV.local_position_ned_encode(int(t_boot * 1000), *pos, 0.0, 0.0, 0.0))
        log.mavlink("rx", lp, t_ns)
        obs = build_observation(pos, (0, 0, 0), (0, 0, 0), (0, 0, 0), GOAL)
        a, _ = ctrl.act(obs)
        if k == perturb_tick:
            a = a + 1e-6
        log.write("/armor/tick", {"tick": k, "t_boot": t_boot, "goal": GOAL.tolist(), "pos": pos.tolist(),
                                  "obs": obs.tolist(), "action": a.tolist(), "reset": k == 0, "ok": True,
                                  "latency_us": 500.0, "attack_probs": [0.9, 0.05, 0, 0, 0, 0],
                                  "sigma": [0.1] * 20}, t_ns)
        log.write("/sim/ground_truth", {"pos": (pos + [0.0, 0.3, 0.0]).tolist()}, t_ns)
        if k == 300:
            log.mavlink("rx", _packed(MAV.statustext_encode(WARNING, b"ATTACK START gps drift 10 m 20s")), t_ns)
        if k == 345:
            log.write("/armor/alert", {"t_boot": t_boot, "kind": "gps", "event": "suspected", "p": 0.93,
                                       "text": "ARMOR: GPS spoofing suspected (p=0.93)"}, t_ns)
        if k == 900:
            log.mavlink("rx", _packed(MAV.statustext_encode(WARNING, b"ATTACK END gps drift")), t_ns)
        pos = pos + np.clip(GOAL - pos, -0.05, 0.05)
    log.close()


def test_summary_rerun_and_plot(tmp_path):
    _write_flight(tmp_path / "f.mcap")
    fl = replay.load(tmp_path / "f.mcap")
    s = replay.summarize(fl)
    assert s["controller"] == "pid" and s["ticks"] == 1800
    assert abs(s["duration_s"] - 1799 / 30) < 1e-6
    assert abs(s["path_length_m"] - 10.0) < 0.3
    assert s["final_error_est_m"] < 1e-6 and abs(s["final_error_true_m"] - 0.3) < 1e-6
    assert s["attacks_announced"] == 1 and s["attacks_detected"] == 1
    w = s["attacks"][0]
    assert w["sensor"] == "gps" and abs(w["start"] - 20.0) < 0.05 and abs(w["end"] - 40.0) < 0.05
    assert abs(w["detection_delay_s"] - 1.5) < 0.05
    assert "1 announced, 1 detected" in replay.format_summary(s)

    r = replay.rerun(fl, load_controller("pid"))
    assert r["exact"] and r["ticks"] == 1800 and r["max_abs_diff"] == 0.0
    png = replay_plot.plot(fl, tmp_path / "f.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_rerun_notices_a_different_action(tmp_path):
    _write_flight(tmp_path / "g.mcap", perturb_tick=700)
    r = replay.rerun(replay.load(tmp_path / "g.mcap"), load_controller("pid"))
    assert not r["exact"] and r["mismatched_ticks"] == 1 and 0 < r["max_abs_diff"] < 1e-5


def test_replay_cli(tmp_path, capsys):
    from armor_mav.cli import main

    _write_flight(tmp_path / "h.mcap")
    assert main(["replay", str(tmp_path / "h.mcap"), "--controller", "flown", "--plot", str(tmp_path / "h.png")]) == 0
    out = capsys.readouterr().out
    assert "reproduces the logged actions exactly" in out and "detected after 1.5 s" in out
    assert (tmp_path / "h.png").stat().st_size > 10_000
