"""E_t over MAVLink: one seeded mission flown in-process and through ``armor-mav sitl`` + ``armor-mav connect``.

The two flights are the same mission (goal, altitude, noise seed, attack) but not the same samples
(the MAVLink one takes off first and ticks on the SITL's message clock), so E_t is compared where it
must agree: every source valid, and the GPS block carrying the same spoof at the same attack time,
within the GPS noise and the period by which a sample and its message may differ (1-s means within 0.4 m).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from armor_mav import observation as oc
from armor_mav import replay
from armor_mav.daemon.controller_adapter import load
from simulator.attacks import load_scenario
from simulator.sensors import SensorConfig
from training.campaign_mavlink import fly_campaign_flight_over_mavlink
from training.common import make_env

SCENARIO = """
[[attack]]
sensor = "gps"
pattern = "drift"
magnitude = 8.0
start = 3.0
duration = 14.0
direction = [0.6, 0.8, 0.0]
rate = 1.0
"""
GPS_NE = slice(oc.evidence_index("gps_n"), oc.evidence_index("gps_e") + 1)
GPS_AGE = oc.EVIDENCE_AGE["gps"]
CHECKED = ("flow", "imu", "mag", "gps", "baro", "ekf")
GLITCH = oc.evidence_index("ekf_gps_glitch")


def _windows(t: np.ndarray, err: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean GPS error (n, e) over each [edges[i], edges[i+1]) of attack time."""
    return np.array([err[(t >= a) & (t < b)].mean(axis=0) for a, b in zip(edges[:-1], edges[1:])])


def _in_process(c, schedule):
    env = make_env({"attack": "none", "injection": c.injection, "episode_s": c.episode_s,
                    "setpoint_base": c.setpoint_base})
    from armor_mav.controllers import load_controller

    ctl = load_controller("pid-ekf")
    env.unwrapped.with_evidence = True
    env.unwrapped.sensor_config = SensorConfig.white()
    env.reset(seed=c.seed)
    env.unwrapped.forced_schedule = schedule
    obs, info = env.reset(seed=c.seed)
    ctl.reset()
    sim = env.unwrapped.sim
    t, err, valid = [], [], []
    while sim.time < schedule.specs[0].end:
        a, _ = ctl.act(obs, evidence=info["evidence"])
        obs, _, term, trunc, info = env.step(a)
        e = info["evidence"]
        truth = sim.truth.pos[:2] - sim.truth.vel[:2] * e[GPS_AGE]  # where the vehicle was when sampled
        t.append(sim.time - schedule.specs[0].start)
        err.append(e[GPS_NE] - truth)
        valid.append([e[oc.EVIDENCE_VALID[s]] for s in CHECKED])
        assert not term
    env.close()
    return np.array(t), np.array(err), np.array(valid)


@pytest.mark.timeout(600)
def test_evidence_agrees_in_process_and_over_mavlink(tmp_path):
    scen = tmp_path / "gps.toml"
    scen.write_text(SCENARIO)
    schedule = load_scenario(scen)
    # white-noise sensors on both sides: a wandering GPS's realisation depends on when each flight took off
    c = SimpleNamespace(seed=1000, injection="estimator", episode_s=30.0, setpoint_base="control",
                        until_attack_end=True, sensors="white")
    t_env, err_env, valid_env = _in_process(c, schedule)
    row = fly_campaign_flight_over_mavlink(c, "pid-ekf", 0, schedule, tmp_path)
    fl = replay.load(row["log"])
    start = replay.attack_windows(fl)[0]["start"]
    ev = np.array([r["evidence"] for r in fl.ticks])
    flying = fl.t > start - 1.0
    ev, t_boot = ev[flying], fl.t[flying]
    sample_t = t_boot - ev[:, GPS_AGE]
    truth = np.stack([np.interp(sample_t, fl.truth_t, fl.truth_pos[:, i]) for i in (0, 1)], axis=1)
    t_mav, err_mav = t_boot - start, ev[:, GPS_NE] - truth
    for j, s in enumerate(CHECKED):  # every source present and fresh on both sides
        assert valid_env[:, j].all(), s
        assert ev[:, oc.EVIDENCE_VALID[s]].all(), s
    assert not ev[:, GLITCH].any()  # a 1 m/s drift passes the estimator's gate: its own check says nothing
    edges = np.arange(-1.0, 12.0, 1.0)
    w_env, w_mav = _windows(t_env, err_env, edges), _windows(t_mav, err_mav, edges)
    assert np.abs(w_env - w_mav).max() < 0.4, np.c_[edges[:-1], w_env, w_mav]
    assert np.linalg.norm(w_env[0]) < 0.5 and 7.0 < np.linalg.norm(w_env[-1]) <= 8.5  # the drift, 8 m, in both
    texts = [a["text"] for a in replay.alerts(fl)]
    assert any("GPS spoofing suspected" in x for x in texts), texts  # pid-ekf's alarm reached the daemon's alerts
    assert row["final_distance"] < 5.0  # and it flew to the true goal
    # replayed open loop with the logged E_t, pid-ekf chooses the actions it flew
    rr = replay.rerun(fl, load("pid-ekf"))
    assert rr["ticks"] > 300 and rr["exact"], rr["max_abs_diff"]
