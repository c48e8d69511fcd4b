"""The geofence against the sensor evidence: a spoofed or forged estimate inside the fence, the vehicle outside."""

from __future__ import annotations

import numpy as np
from sitl_support import Sitl
from test_daemon_sitl import Daemon
from test_daemon_tick import att, config, lp, run

from armor_mav import replay
from armor_mav.controllers import load_controller
from armor_mav.daemon.fence_evidence import EvidenceFence
from armor_mav.daemon.safety import SafetyConfig
from armor_mav.daemon.tick import ControlTick
from armor_mav.observation import build_evidence, observation_from_mavlink

FENCE = SafetyConfig(fence_radius=10.0)


def _evidence(gps_ne=(5.0, 0.0), baro_d=-4.0, flow=(0.0, 0.0)) -> np.ndarray:
    return build_evidence(flow=((*flow, 4.0, 1.0), 0.0), gps=((*gps_ne, -4.0, 0.0, 0.0), 0.1),
                          baro=((baro_d,), 0.0))


def _obs(x: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    m = lp(1000, x, 0.0, -4.0)
    return np.array([x, 0.0, -4.0]), observation_from_mavlink(m, att(1000), np.zeros(3))


def test_raw_gps_outside_while_the_estimate_is_inside_is_a_breach():
    f = EvidenceFence(FENCE)
    pos, obs = _obs(5.0)
    assert f.update(pos, obs, _evidence()) == ""
    assert f.update(pos, obs, _evidence(gps_ne=(-14.0, 0.0))) == "GPS outside geofence"  # a forged position
    assert f.update(pos, obs, _evidence(gps_ne=(11.0, 0.0))) == ""  # within the margin: GPS noise, not a breach
    assert f.update(pos, obs, _evidence(baro_d=-70.0)) == "baro above geofence"
    out_pos, out_obs = _obs(14.0)  # the estimate itself outside: left to the setpoint check (the way back)
    assert f.update(out_pos, out_obs, _evidence(gps_ne=(14.0, 0.0))) == ""


def test_the_flow_dead_reckoning_sees_a_drift_the_estimate_and_gps_follow():
    """Estimate and GPS drift together at 1 m/s (a GPS spoofer in the estimator); the flow says the vehicle moves
    the other way: once the detector fires, the flow position leaves the fence and the next tick holds."""
    tick = ControlTick(load_controller("pid"), config(waypoints=[(5.0, 0.0, -4.0)], safety=FENCE),
                       evidence=lambda t: ev[0])
    tick.request_reset()
    t_ms, truth_x, ev = 1000, 5.0, [None]
    reasons = []
    for k in range(30 * 30):
        t_ms += 33
        drift = 1.0 * k / 30 if k > 60 else 0.0
        truth_x = 5.0 - drift  # the autopilot holds the spoofed estimate at 5 m: the vehicle slides back
        ev[0] = _evidence(gps_ne=(5.0, 0.0), flow=(-1.0 if k > 60 else 0.0, 0.0))
        d, _ = run(tick, lp(t_ms, 5.0, 0.0, -4.0, vx=1.0 if k > 60 else 0.0), att(t_ms, yaw=0.0))
        reasons.append(d.verdict.reason)
        if truth_x < -20:
            break
    first = reasons.index("flow outside geofence")
    assert first > 60  # not before the drift
    assert all(r == "flow outside geofence" for r in reasons[first:])


def test_sitl_gps_spoof_in_the_estimator_trips_the_fence_on_flow_evidence(tmp_path):
    """A real SITL, GPS drift of 20 m into its estimator: the estimate and the setpoints stay at the goal inside a
    10 m fence while the vehicle slides 20 m back out of it. The evidence fence holds once the vehicle is out."""
    scenario = tmp_path / "drift.toml"
    scenario.write_text('name = "drift"\nreference = "arming"\n[[attack]]\nfamily = "gps"\nmagnitude = 20.0\n'
                        'direction = [1.0, 0.0, 0.0]\nrate = 1.0\nstart = 8.0\nduration = 60.0\n')
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--truth-on-companion", "--seed", "3", "--injection",
                "estimator", "--scenario", str(scenario), "--sensors", "white")
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "4", "--goal=6,0,-4", "--fly-for", "40",
                   "--fence-radius", "10")
        rc = d.wait(120)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 0 and "ARMOR hold: flow outside geofence" in out, out
    fl = replay.load(d.mcap())
    held = np.array([r["reason"] == "flow outside geofence" for r in fl.ticks])
    first = int(np.argmax(held))
    assert held.any() and held[first:].all()  # from the breach on, every tick holds
    assert np.hypot(*fl.pos[first, :2]) < 10.0  # the estimate said inside ...
    truth = fl.truth_pos[np.searchsorted(fl.truth_t, fl.t[first])]
    assert 10.0 < np.hypot(*truth[:2]) < 14.0  # ... the vehicle was out, and it was seen within 4 m of the fence
    assert np.hypot(*fl.truth_pos[np.searchsorted(fl.truth_t, fl.t[first] - 3.0), :2]) < 12.0  # not long before
