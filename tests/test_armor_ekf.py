"""armor-ekf: ARMOR's networks flying the position the classical offset filter believes true."""

from __future__ import annotations

import numpy as np
import pytest

from armor_mav import observation as oc
from armor_mav.controllers import load_controller, reference_observations
from armor_mav.evidence import evidence_features
from armor_mav.inference import NumpyStudent
from armor_mav.weight_files import WEIGHTS_DIR
from training.evaluate import evaluate

pytestmark = pytest.mark.skipif(not (WEIGHTS_DIR / "armor.npz").is_file(), reason="no shipped ARMOR weights")
_NE = slice(oc.BIAS_POS_SLICE.start, oc.BIAS_POS_SLICE.start + 2)


def _students():
    ctl = load_controller("armor", fmt="pt")  # its student as the torch module, to build fresh numpy copies
    return NumpyStudent(ctl.student), NumpyStudent(ctl.student), NumpyStudent(ctl.student)


def test_the_filter_alarm_decides_what_x_hat_the_teacher_reads():
    """No filter: the student's X_hat. Filter quiet: the same with the horizontal offset at zero. Alarm: all zero.
    The three students are fed the same steps, so their LSTM states and running sums stay identical."""
    alone, quiet, alarm = _students()
    for obs in reference_observations():
        a, q, w = alone.step(obs), quiet.step(obs, filter_alarm=False), alarm.step(obs, filter_alarm=True)
        expect = a["priv"].copy()
        expect[_NE] = 0.0
        assert np.array_equal(q["priv"], expect)
        assert not np.any(w["priv"]) and np.array_equal(w["attack"], a["attack"])
        assert np.array_equal(alone.offset, alarm.offset) and np.array_equal(alone.h, alarm.h)


def test_without_evidence_the_filter_suspects_nothing():
    ctl = load_controller("armor-ekf")
    assert ctl.needs_evidence
    for obs in reference_observations():
        _, info = ctl.act(obs)
        assert info["offset"] == [0.0, 0.0, 0.0] and info["attack_probs"]["gps"] < 0.6


def test_estimator_injection_gps_drift_recovered_where_the_student_alone_is_not():
    """Seeded in-process missions, the autopilot's own estimator spoofed: armor-ekf recovers most of the drift
    the student alone follows."""
    armor = evaluate("armor", "gps", 4, seed=1000, injection="estimator", progress=False, until_attack_end=True)
    ekf = evaluate("armor-ekf", "gps", 4, seed=1000, injection="estimator", progress=False, until_attack_end=True)
    assert ekf["success_5m"] == 1.0 and ekf["success_5m"] > armor["success_5m"], (ekf, armor)
    assert ekf["drift_mean"] < 0.6 * armor["drift_mean"], (ekf["drift_mean"], armor["drift_mean"])


def test_when_the_filter_lets_go_of_the_offset_the_student_starts_afresh():
    """What the student made of a spoof is stale once the filter stops holding the offset: from that step on,
    armor-ekf's student is a fresh one fed the same steps (its LSTM state and running sum from zero)."""
    ctl = load_controller("armor-ekf")
    hover = oc.build_observation((3.0, -2.0, -5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.4), (0.0, 0.0, 0.0), (0.0, 0.0, -5.0))
    moving = oc.build_observation((3.0, -2.0, -5.0), (1.0, 0.5, 0.0), (0.05, 0.0, 0.4), (0.0, 0.0, 0.0),
                                  (0.0, 0.0, -5.0))
    for _ in range(30):  # some history in the student's state
        ctl.act(moving)
    ctl.offset_filter.alarm = True  # as if a spoof had been detected; without E_t it clears once calm for clear_s
    steps = 0
    while ctl.offset_filter.holds_offset:
        last = ctl.last_action.copy()
        ctl.act(hover)
        steps += 1
        assert steps < 200
    fresh = NumpyStudent(load_controller("armor", fmt="pt").student)
    fresh.step(hover, last, evidence_features(hover, None) if fresh.evidence else None, filter_alarm=False)
    assert np.array_equal(ctl._student.h, fresh.h) and np.array_equal(ctl._student.offset, fresh.offset)
