"""The flow calibration: a per-axis scale and bias learnt from the estimate's velocity."""

from __future__ import annotations

import numpy as np

from armor_mav.flow_calibration import FlowCalibration, FlowCalibrationConfig

DT = 1.0 / 30.0


def _fly(cal: FlowCalibration, seconds: float, scale=(0.94, 1.05), bias=(0.05, -0.08), speed=lambda t: 4.0,
         seed=0) -> None:
    rng = np.random.default_rng(seed)
    for k in range(int(seconds / DT)):
        v = speed(k * DT)
        vb = (v, -0.5 * v)
        flow = tuple(s * x + b + 0.45 * n for s, x, b, n in zip(scale, vb, bias, rng.standard_normal(2)))
        cal.update(flow, vb)


def test_scale_and_bias_are_learnt_at_changing_speeds():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 120.0, speed=lambda t: 2.0 + 2.0 * np.sin(0.3 * t))  # the bias settles over bias_s (20 s)
    assert np.allclose(cal.scale, (0.94, 1.05), atol=0.025)
    assert np.allclose(cal.bias, (0.05, -0.08), atol=0.05)
    v = cal.correct((0.94 * 3.0 + 0.05, 1.05 * -1.5 - 0.08))
    assert np.allclose(v, (3.0, -1.5), atol=0.1)


def test_its_uncertainty_grows_with_speed_and_shrinks_with_flight():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    slow, fast = cal.velocity_std((0.5, 0.0)), cal.velocity_std((5.0, 0.0))
    assert fast > 1.5 * slow  # the scale error is a fraction of the speed
    _fly(cal, 10.0, speed=lambda t: 5.0)
    assert cal.velocity_std((5.0, -2.5)) < 0.3 * fast


def test_a_wild_reading_is_not_learnt_from():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 10.0)
    before = (list(cal.scale), list(cal.bias))
    cal.update((40.0, -40.0), (4.0, -2.0))
    assert (list(cal.scale), list(cal.bias)) == before


def test_the_scale_stays_within_its_limit():
    cal = FlowCalibration(FlowCalibrationConfig(dt=DT))
    _fly(cal, 30.0, scale=(0.5, 1.6), bias=(0.0, 0.0))
    lim = cal.cfg.scale_limit
    assert all(1.0 - lim - 1e-12 <= s <= 1.0 + lim + 1e-12 for s in cal.scale)
