"""The flow calibration: a per-axis scale and bias and a heading misalignment learnt from the estimate's velocity."""

from __future__ import annotations

import numpy as np

from armor_mav.flow_calibration import FlowCalibration, FlowCalibrationConfig

DT = 1.0 / 30.0


def _flow(v, scale, bias, theta, noise) -> tuple[float, float]:
    """What the flow reads at body velocity ``v``: turned by ``theta``, then scaled and biased per axis."""
    c, s = np.cos(theta), np.sin(theta)
    turned = (c * v[0] - s * v[1], s * v[0] + c * v[1])
    return tuple(k * x + b + n for k, x, b, n in zip(scale, turned, bias, noise))


def _fly(cal: FlowCalibration, seconds: float, scale=(0.94, 1.05), bias=(0.05, -0.08), theta=0.0,
         speed=lambda t: 4.0, heading=lambda t: -0.46, seed=0) -> None:
    """``heading``: the direction of flight in the body frame (rad; by default one fixed direction)."""
    rng = np.random.default_rng(seed)
    for k in range(int(seconds / DT)):
        v, h = speed(k * DT), heading(k * DT)
        vb = (v * np.cos(h), v * np.sin(h))
        cal.update(_flow(vb, scale, bias, theta, 0.45 * rng.standard_normal(2)), vb)


def test_scale_and_bias_are_learnt_at_changing_speeds_and_headings():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 120.0, speed=lambda t: 2.0 + 2.0 * np.sin(0.3 * t),
         heading=lambda t: 0.4 * t)  # the bias settles over bias_s (20 s)
    assert np.allclose(cal.scale, (0.94, 1.05), atol=0.025)
    assert np.allclose(cal.bias, (0.05, -0.08), atol=0.05)
    assert abs(cal.theta) < 0.02
    v = cal.correct((0.94 * 3.0 + 0.05, 1.05 * -1.5 - 0.08))
    assert np.allclose(v, (3.0, -1.5), atol=0.1)


def test_in_one_direction_the_flow_is_corrected_though_scale_and_angle_read_alike():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 120.0, speed=lambda t: 2.0 + 2.0 * np.sin(0.3 * t))
    vb = 3.0 * np.cos(-0.46), 3.0 * np.sin(-0.46)
    assert np.allclose(cal.correct(_flow(vb, (0.94, 1.05), (0.05, -0.08), 0.0, (0.0, 0.0))), vb, atol=0.1)


def test_a_heading_misalignment_is_learnt_at_cruise_and_carries_over_to_a_new_direction():
    """6 degrees between the flow's axes and the estimate's (its heading error) at 5 m/s: 0.5 m/s across the track,
    which a per-axis scale and bias can take out in one direction of flight only."""
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 60.0, scale=(1.0, 1.0), bias=(0.0, 0.0), theta=0.1, speed=lambda t: 5.0,
         heading=lambda t: 0.5 if t < 30.0 else -0.3)
    assert abs(cal.theta - 0.1) < 0.02
    vb = 5.0 * np.cos(1.2), 5.0 * np.sin(1.2)  # a direction it has not flown
    v = cal.correct(_flow(vb, (1.0, 1.0), (0.0, 0.0), 0.1, (0.0, 0.0)))
    # 0.74 m/s without the angle (the bias learnt in the first direction); what is left is scale and bias that
    # learnt part of the angle before it was known, and unlearn it slowly
    assert float(np.hypot(*np.subtract(v, vb))) < 0.35


def test_the_misalignment_is_learnt_slowly_and_not_at_hover():
    """What a spoof could hide in it: below theta_speed nothing, and at cruise no faster than theta_s."""
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 30.0, scale=(1.0, 1.0), bias=(0.0, 0.0), theta=0.1, speed=lambda t: 1.0)
    assert cal.theta == 0.0
    _fly(cal, 2.0, scale=(1.0, 1.0), bias=(0.0, 0.0), theta=0.1, speed=lambda t: 5.0)
    assert 0.0 < cal.theta < 0.1 * (1.0 - np.exp(-2.0 / cal.cfg.theta_s)) + 0.01


def test_its_uncertainty_grows_with_speed_and_shrinks_with_flight():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    slow, fast = cal.velocity_std((0.5, 0.0)), cal.velocity_std((5.0, 0.0))
    assert fast > 1.5 * slow  # the scale error is a fraction of the speed
    _fly(cal, 10.0, speed=lambda t: 5.0)
    assert cal.velocity_std((5.0, -2.5)) < 0.3 * fast


def test_a_wild_reading_is_not_learnt_from():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 10.0)
    before = (list(cal.scale), list(cal.bias), cal.theta)
    cal.update((40.0, -40.0), (4.0, -2.0))
    assert (list(cal.scale), list(cal.bias), cal.theta) == before


def test_the_scale_stays_within_its_limit():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 30.0, scale=(0.5, 1.6), bias=(0.0, 0.0))
    lim = cal.cfg.scale_limit
    assert all(1.0 - lim - 1e-12 <= s <= 1.0 + lim + 1e-12 for s in cal.scale)
