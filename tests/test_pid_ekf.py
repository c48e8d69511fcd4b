"""pid-ekf, the classical baseline: CUSUM on the flow/estimate velocity residual and a held position offset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from armor_mav import observation as oc
from armor_mav.classical import SpoofDetector, flow_velocity_ned
from armor_mav.controllers import load_controller, reference_observations
from armor_mav.daemon.alerts import AttackDetector
from armor_mav.daemon.controller_adapter import plain_info
from armor_mav.daemon.tick import ControlTick
from simulator.rotations import as_matrix, mat9_from_euler
from tests.test_daemon_tick import att, config, lp
from training.evaluate import evaluate

DT = 1.0 / oc.CONTROL_HZ


def _evidence(flow_body_xy) -> np.ndarray:
    return oc.build_evidence(flow=((*flow_body_xy, 5.0, 1.0), 0.0))


def _flight(spoof, seconds=30.0, vel=(1.0, 0.5), noise=0.03, seed=0, flow_error=lambda t: (0.0, 0.0), fix=None):
    """A level vehicle flying at ``vel`` (NED) with yaw 0.3; the estimate is truth + ``spoof(t)`` (m, and its
    rate in the velocity, as an EKF following a drifting GPS), the flow sees the truth plus ``flow_error(t)``
    (m/s, body frame). With ``fix``, E_t also has a 10 Hz GPS fix at truth + ``fix(t)`` (m), in a frame 100 m
    from O_t's. Yields (t, offset, det)."""
    rng = np.random.default_rng(seed)
    det = SpoofDetector()
    yaw = 0.3
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.zeros(2)
    v = np.array(vel)
    out = []
    for k in range(int(seconds / DT)):
        t = k * DT
        off, rate = spoof(t)
        p = p + v * DT
        pe, ve = p + off, v + rate
        obs = oc.build_observation((*pe, -5.0), (*ve, 0.0), (0.0, 0.0, yaw), (0.0, 0.0, 0.0), (20.0, 10.0, -5.0))
        n0, n1 = noise * rng.standard_normal(2)
        e0, e1 = flow_error(t)
        body = (c * v[0] + s * v[1] + n0 + e0, -s * v[0] + c * v[1] + n1 + e1)
        evidence = _evidence(body)
        if fix is not None:
            if k % 3 == 0:  # a new fix
                gps = p + np.asarray(fix(t), float) + np.array([100.0, -40.0]) + 0.05 * rng.standard_normal(2)
            evidence = oc.build_evidence(flow=((*body, 5.0, 1.0), 0.0), gps=((*gps, -5.0, *v), 0.0))
        got = det.step(obs, evidence)
        out.append((t, got.copy(), det.alarm))
    return out


def test_flow_velocity_ned_inverts_the_body_projection():
    roll, pitch, yaw = 0.1, -0.2, 2.0
    r = as_matrix(mat9_from_euler(roll, pitch, yaw))  # body -> NED, as the simulator's estimator
    v = np.array([1.5, -2.0, 0.7])
    body = r.T @ v
    assert np.allclose(flow_velocity_ned((body[0], body[1]), (roll, pitch, yaw), v[2]), v[:2], atol=1e-9)


def test_no_alarm_and_zero_offset_without_spoofing():
    for seed in range(3):
        trace = _flight(lambda t: (np.zeros(2), np.zeros(2)), seed=seed)
        assert not any(alarm for _, _, alarm in trace)
        assert all(np.all(off == 0.0) for _, off, _ in trace)


def _scale_error(vel, error: float):
    """A flow that reads ``error`` (a fraction) more than the body velocity of NED ``vel`` at yaw 0.3."""
    yaw = 0.3
    c, s = math.cos(yaw), math.sin(yaw)
    body = (c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1])
    return lambda t: (error * body[0], error * body[1])


def test_a_flow_scale_error_at_cruise_speed_is_learnt_not_alarmed():
    """8 % of scale error at 4.2 m/s: 0.34 m/s of residual from the first step, learnt as the flow's scale while its
    uncertainty widens the slack, so no alarm; a drift afterwards is still caught within a second and a half."""
    vel = (3.0, -3.0)
    clean = _flight(lambda t: (np.zeros(2), np.zeros(2)), vel=vel, flow_error=_scale_error(vel, -0.08))
    assert not any(alarm for _, _, alarm in clean)
    rate = np.array([0.6, -0.8])
    spoofed = _flight(lambda t: (rate * max(0.0, t - 15.0), rate * (t >= 15.0)), vel=vel,
                      flow_error=_scale_error(vel, -0.08))
    first = next(t for t, _, alarm in spoofed if alarm)
    assert 15.0 < first < 16.5


def _turning_flight(heading_error, turn_at=20.0, spoof_rate=(0.0, 0.0), spoof_from=1e9, seconds=45.0, seed=0):
    """A level vehicle at 5 m/s that turns by 0.8 rad at ``turn_at`` (a carrot rounding a corner); the estimate's
    yaw is ``heading_error(t)`` (rad) off the truth the flow sees (a disturbed magnetometer); from ``spoof_from``
    the estimate drifts at ``spoof_rate`` (m/s). Yields (t, alarm)."""
    rng = np.random.default_rng(seed)
    det = SpoofDetector()
    yaw = 0.3
    c, s = math.cos(yaw), math.sin(yaw)
    p, off = np.zeros(2), np.zeros(2)
    out = []
    for k in range(int(seconds / DT)):
        t = k * DT
        h = 0.5 if t < turn_at else -0.3
        v = 5.0 * np.array([math.cos(h), math.sin(h)])
        rate = np.asarray(spoof_rate, float) * (t >= spoof_from)
        p, off = p + v * DT, off + rate * DT
        obs = oc.build_observation((*(p + off), -5.0), (*(v + rate), 0.0), (0.0, 0.0, yaw + heading_error(t)),
                                   (0.0, 0.0, 0.0), (20.0, 10.0, -5.0))
        n0, n1 = 0.3 * rng.standard_normal(2)
        body = (c * v[0] + s * v[1] + n0, -s * v[0] + c * v[1] + n1)
        det.step(obs, _evidence(body))
        out.append((t, det.alarm))
    return out


def _heading_error(t: float) -> float:
    return 0.1 * min(1.0, t / 15.0)  # 6 degrees, grown as the estimate's heading wanders off


def test_a_heading_error_learnt_on_a_long_leg_raises_no_alarm_at_the_turn_and_a_drift_is_still_caught():
    """6 degrees between the estimate's heading and the flow's axes leave 0.5 m/s across the track at 5 m/s; the
    per-axis scale and bias take it out along one direction only. Learnt as an angle over a 40 s leg, the turn
    raises no alarm (the filter without the angle alarmed here); a drift after the turn is still caught."""
    assert not any(alarm for _, alarm in _turning_flight(_heading_error, turn_at=40.0, seconds=60.0))
    spoofed = _turning_flight(_heading_error, turn_at=40.0, spoof_rate=(0.6, -0.8), spoof_from=50.0, seconds=60.0)
    first = next(t for t, alarm in spoofed if alarm)
    assert 50.0 < first < 51.5


@pytest.mark.xfail(strict=True, reason="a known limitation: the angle is learnt over 20 s (a fast learner took slow "
                   "spoofs for it, RESULTS.md), so a turn soon after the heading error has grown still alarms")
def test_a_heading_error_raises_no_alarm_at_an_early_turn():
    assert not any(alarm for _, alarm in _turning_flight(_heading_error, turn_at=20.0))


def test_a_drift_is_detected_and_its_offset_recovered_then_released():
    rate = np.array([0.6, -0.8])  # 1 m/s from t = 5 s, for 8 s; held until t = 20 s, then gone

    def spoof(t):
        if t < 5.0:
            return np.zeros(2), np.zeros(2)
        if t < 13.0:
            return rate * (t - 5.0), rate
        return (rate * 8.0, np.zeros(2)) if t < 20.0 else (np.zeros(2), np.zeros(2))

    trace = _flight(spoof, seconds=30.0)
    first = next(t for t, _, alarm in trace if alarm)
    assert 5.0 < first < 6.5
    at_12 = next(off for t, off, _ in trace if t >= 12.0)
    assert np.linalg.norm(at_12 - spoof(12.0)[0]) < 0.5  # 7 m of spoof recovered to half a metre
    held = next(off for t, off, _ in trace if t >= 19.0)
    assert np.linalg.norm(held - rate * 8.0) < 0.5  # held while the offset stays
    assert not trace[-1][2] and np.all(trace[-1][1] == 0.0)  # released after the spoof ended


def _drift_then(after, held_until=20.0):
    """1 m/s of drift from t = 5 s for 8 s, held to ``held_until``; from then on ``after`` (m) is the spoofed
    offset."""
    rate = np.array([0.6, -0.8])

    def spoof(t):
        if t < 5.0:
            return np.zeros(2), np.zeros(2)
        if t < 13.0:
            return rate * (t - 5.0), rate
        return (rate * 8.0, np.zeros(2)) if t < held_until else (np.asarray(after, float), np.zeros(2))

    return spoof


SPOOF_DIRECTION = np.array([0.6, -0.8])  # _drift_then's drift, 1 m/s


def _flow_error_along_the_spoof(speed: float, from_t: float):
    """A flow error of ``speed`` m/s along the spoof's direction from ``from_t`` s, in the body frame of yaw 0.3."""
    yaw = 0.3

    def flow_error(t):
        if t < from_t:
            return 0.0, 0.0
        n, e = speed * SPOOF_DIRECTION
        return math.cos(yaw) * n + math.sin(yaw) * e, -math.sin(yaw) * n + math.cos(yaw) * e

    return flow_error


def test_the_estimate_snapping_back_releases_the_offset_at_once():
    """The estimator going back to the true fix after the spoof (one step, most of the offset undone) clears the
    alarm in that step: a held offset would fly the vehicle away from the goal after the attack."""
    trace = _flight(_drift_then((0.3, -0.2)), seconds=24.0)
    assert next(alarm for t, _, alarm in trace if t >= 19.9)
    after = [(off, alarm) for t, off, alarm in trace if t >= 20.0 + 1.5 * DT]
    assert all(not alarm and np.all(off == 0.0) for off, alarm in after)


def test_the_estimate_snapping_back_releases_even_a_decayed_offset():
    """The flow's bias wanders while the offset is held, so the held offset decays to under half the spoof; the
    estimator's snap back (against the alarm's largest offset, and most of it) still releases the alarm."""
    spoof = _drift_then((0.0, 0.0), held_until=30.0)
    trace = _flight(spoof, seconds=32.0, flow_error=_flow_error_along_the_spoof(0.3, 13.0))
    held = next((off, alarm) for t, off, alarm in trace if t >= 29.9)
    assert held[1] and np.linalg.norm(held[0]) < 0.5 * 8.0  # still alarmed, the held offset has decayed
    after = [(off, alarm) for t, off, alarm in trace if t >= 30.0 + 1.5 * DT]  # the 2 s after the snap back
    assert all(not alarm and np.all(off == 0.0) for off, alarm in after)


def _pulled_back(tau_s: float, held_until=20.0):
    """_drift_then's 8 m of spoof, then from ``held_until`` an offset that goes back to zero with time constant
    ``tau_s``, the estimate's velocity with it."""
    drift = _drift_then((0.0, 0.0), held_until=held_until)

    def spoof(t):
        if t < held_until:
            return drift(t)
        off = SPOOF_DIRECTION * 8.0 * math.exp(-(t - held_until) / tau_s)
        return off, -off / tau_s

    return spoof


def test_an_offset_walked_back_slowly_is_still_followed():
    """A spoof walked back over many seconds is no estimator reset: the alarm holds and the offset follows it."""
    trace = _flight(_pulled_back(12.0), seconds=30.0)
    t_end, off, alarm = trace[-1]
    assert alarm and np.linalg.norm(off - SPOOF_DIRECTION * 8.0 * math.exp(-(t_end - 20.0) / 12.0)) < 1.0


def _glide_back(tau_s: float, held_until=20.0):
    """_drift_then's 8 m of spoof; from ``held_until`` the estimator goes back to the true fix, its position with
    time constant ``tau_s``, its velocity barely (a filter correcting its position from the innovation)."""
    drift = _drift_then((0.0, 0.0), held_until=held_until)

    def spoof(t):
        if t < held_until:
            return drift(t)
        return SPOOF_DIRECTION * 8.0 * math.exp(-(t - held_until) / tau_s), np.zeros(2)

    return spoof


def test_the_fix_going_back_ends_the_alarm_and_the_glide_back_is_flown_on_the_fix():
    """The GPS fix back on the truth in one update while the estimate glides after it: from that fix the alarm is
    off and the offset is the estimate's remaining error (so the vehicle stays where it is), then zero."""
    glide = _glide_back(2.0)
    fix = _drift_then((0.0, 0.0))  # the fix: the spoof until 20 s, then the truth

    trace = _flight(glide, seconds=34.0, fix=lambda t: fix(t)[0])
    assert next(alarm for t, _, alarm in trace if t >= 19.9)
    after = [(t, off, alarm) for t, off, alarm in trace if t >= 20.0 + 2 * DT]
    assert not any(alarm for _, _, alarm in after)
    gliding = [(t, off) for t, off, _ in after if t < 24.0]
    assert max(np.linalg.norm(off - glide(t)[0]) for t, off in gliding) < 0.5  # of up to 8 m
    assert all(np.all(off == 0.0) for t, off, _ in after if t >= 26.0)  # caught up: the filter starts afresh


def test_a_fix_walked_back_with_the_estimate_is_no_return():
    """A spoof walked back slowly moves fix and estimate together: no fix step, the alarm holds and follows."""
    walk = _pulled_back(12.0)
    trace = _flight(walk, seconds=30.0, fix=lambda t: walk(t)[0])
    t_end, off, alarm = trace[-1]
    assert alarm and np.linalg.norm(off - walk(t_end)[0]) < 1.0


def test_a_spoofed_step_further_away_keeps_the_alarm_and_follows():
    """A one-step jump that makes the offset larger (a spoofer's stair step) is no reset: the offset follows it."""
    trace = _flight(_drift_then((9.6, -12.8)), seconds=24.0)
    last_off, last_alarm = trace[-1][1], trace[-1][2]
    assert last_alarm and np.linalg.norm(last_off - np.array([9.6, -12.8])) < 1.0  # of 16 m


def test_a_fix_that_drags_only_the_position_is_caught_by_the_ramp_test():
    """A spoofed fix that moves the estimate's position at 0.9 m/s but not its velocity (an autopilot's GPS-glitch
    parameter ramped by an attack tool): the velocity CUSUM sees nothing, the ramp test raises the alarm, and most
    of the offset is recovered."""
    rate = np.array([0.64, 0.64])

    def spoof(t):
        off = rate * min(max(t - 5.0, 0.0), 15.0)
        return off, np.zeros(2)  # the position moves, the reported velocity does not

    trace = _flight(spoof, seconds=25.0)
    first = next(t for t, _, alarm in trace if alarm)
    assert 5.0 < first < 15.0
    end_off = trace[-1][1]
    assert trace[-1][2] and np.linalg.norm(end_off - spoof(25.0)[0]) < 0.3 * np.linalg.norm(spoof(25.0)[0])


def test_without_evidence_it_is_pid_bit_for_bit():
    pid, ekf = load_controller("pid"), load_controller("pid-ekf")
    for obs in reference_observations():
        a, _ = pid.act(obs)
        b, info = ekf.act(obs)
        assert np.array_equal(a, b)
        assert info["attack_probs"]["gps"] < 0.6


def test_estimator_injection_gps_drift_recovered_and_alerted():
    pid = evaluate("pid", "gps", 3, seed=1000, injection="estimator", progress=False, until_attack_end=True)
    ekf = evaluate("pid-ekf", "gps", 3, seed=1000, injection="estimator", progress=False, until_attack_end=True)
    assert pid["drift_mean"] > 3.0  # the plain autopilot follows the spoof
    # pid-ekf recovers most of it (what is left: the flow's dead-reckoning error and the GPS wander)
    assert ekf["success_5m"] == 1.0 and ekf["drift_mean"] < 0.5 * pid["drift_mean"]


@pytest.mark.parametrize("rate", [30.0, 20.0])
def test_daemon_tick_passes_evidence_and_raises_the_gps_alert(rate):
    ctrl = load_controller("pid-ekf")
    seen = []

    clean = int(2 * rate)  # 2 s of flow that agrees, then the flow says 0.5 m/s north: half of it is spoof

    def evidence(t_s):
        seen.append(t_s)
        return _evidence((1.0 if len(seen) <= clean else 0.5, 0.0))

    tick = ControlTick(ctrl, config(waypoints=[(10.0, 0.0, -5.0)], rate_hz=rate), evidence=evidence)
    tick.request_reset()
    texts = []
    n = clean + int(4 * rate)
    for k in range(n):  # the estimate moves at 1 m/s north throughout
        t_ms = 1000 + int(k * 1000 / rate)
        d = tick.decide(lp(t_ms, x=k / rate, vx=1.0), att(t_ms, yaw=0.0))
        out = tick.conclude(d, 100.0)
        texts += [t for t, _ in out.texts]
    assert len(seen) == n and out.record.info["evidence"] == d.evidence.tolist()
    assert any("GPS spoofing suspected" in t for t in texts), texts
    assert abs(out.record.info["offset"][0] - 0.5 * (n - clean) / rate) < 0.3  # integrated over the real step


def test_attack_detector_reads_pid_ekf_info():
    det = AttackDetector()
    probs = dict.fromkeys(oc.ATTACK_CLASSES, 0.0)
    probs["gps"] = 1.0
    alerts = []
    for k in range(60):
        alerts += det.update(k / 30.0, plain_info({"attack_probs": probs})["attack_probs"])
    assert [a.kind for a in alerts] == ["gps"]


def test_a_small_flow_error_while_the_offset_is_held_leaves_it_as_it_is():
    """The flow's bias wanders at hover: a residual the CUSUM calls noise (0.1 m/s along the spoof, 15 s) does not
    dead-reckon the held offset away."""
    spoof = _drift_then((0.0, 0.0), held_until=40.0)
    trace = _flight(spoof, seconds=30.0, flow_error=_flow_error_along_the_spoof(0.1, 15.0))
    held = next((off, alarm) for t, off, alarm in trace if t >= 29.9)
    assert held[1] and np.linalg.norm(held[0] - SPOOF_DIRECTION * 8.0) < 0.5


def test_a_noisy_flow_at_height_does_not_walk_the_held_offset_away():
    """At height the flow's noise is large (0.5 m/s a sample): its excursions over the slack must not dead-reckon
    the flow's small bias (0.1 m/s along the spoof, under the slack) into the held offset over a long hold."""
    spoof = _drift_then((0.0, 0.0), held_until=60.0)
    errors = []
    for seed in range(3):
        trace = _flight(spoof, seconds=50.0, noise=0.5, seed=seed, flow_error=_flow_error_along_the_spoof(0.1, 15.0))
        off, alarm = trace[-1][1], trace[-1][2]
        assert alarm
        errors.append(float(np.linalg.norm(off - SPOOF_DIRECTION * 8.0)))
    assert np.mean(errors) < 1.0, errors  # of 3.5 m of bias over the 35 s hold


def test_the_fix_going_back_ends_an_alarm_whose_offset_dead_reckoning_has_made_wrong():
    """A 1.5 m spoof, then 3 m of flow error dead-reckoned into the held offset at 60 degrees to it: the offset
    held (4 m) is mostly the flow's error. The spoof's end (the fix back by 1.5 m, against it) still ends the alarm:
    only what the offset holds beyond what the GPS's wander and the dead reckoning may explain must be undone."""
    u = SPOOF_DIRECTION
    c60, s60 = 0.5, math.sqrt(3.0) / 2.0
    v = np.array([c60 * u[0] - s60 * u[1], s60 * u[0] + c60 * u[1]])  # u turned by 60 degrees

    def spoof(t):
        if t < 5.0:
            return np.zeros(2), np.zeros(2)
        if t < 6.5:
            return u * (t - 5.0), u
        if t < 30.0:
            return u * 1.5, np.zeros(2)
        return u * 1.5 * math.exp(-(t - 30.0) / 2.0), np.zeros(2)  # the estimator gliding back to the fix

    yaw = 0.3

    def flow_error(t):  # the flow reads 0.3 m/s against v for 10 s: p_flow falls behind by 3 m, the offset gains 3 v
        if not 12.0 <= t < 22.0:
            return 0.0, 0.0
        n, e = -0.3 * v
        return math.cos(yaw) * n + math.sin(yaw) * e, -math.sin(yaw) * n + math.cos(yaw) * e

    def fix(t):  # the spoofed fix, back on the truth at 30 s
        return u * 1.5 if 5.0 <= t < 30.0 else np.zeros(2)

    trace = _flight(spoof, seconds=40.0, flow_error=flow_error, fix=fix)
    held = next(off for t, off, _ in trace if t >= 29.9)
    assert np.linalg.norm(held - (1.5 * u + 3.0 * v)) < 0.7  # what the filter holds: mostly the flow's error
    assert not any(alarm for t, _, alarm in trace if t >= 30.2)
    assert all(np.all(off == 0.0) for t, off, _ in trace if t >= 38.0)
