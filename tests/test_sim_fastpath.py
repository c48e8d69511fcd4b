"""The simulator's float loop agrees with readable numpy references (``reference_sim.py``) and skips
nothing that matters."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reference_sim import apply_attack_numpy, attack_state, raw_attack, raw_readings, rotation_step, step_by_hand

from simulator import Simulation
from simulator.attacks import FAMILIES, SENSORS, AttackSchedule, apply_attack, make_attack, sample_attack
from simulator.autopilot import Mode, PositionTarget
from simulator.rotations import (
    as_matrix,
    euler_from_mat9,
    euler_from_matrix,
    mat9,
    mat9_from_euler,
    mat9_step,
    matrix_from_euler,
)
from simulator.sensors import SensorReadings

ROOT = Path(__file__).resolve().parents[1]


def test_scalar_rotations_match_numpy_versions():
    rng = np.random.default_rng(0)
    for _ in range(200):
        e = rng.uniform(-1.5, 1.5, 3)
        r = matrix_from_euler(*e)
        assert np.allclose(as_matrix(mat9_from_euler(*e)), r, atol=1e-15)
        assert np.allclose(euler_from_mat9(mat9(r)), euler_from_matrix(r), atol=1e-12)
        w = rng.normal(0.0, 3.0, 3)
        stepped = as_matrix(mat9_step(mat9(r), *w, 1 / 240))
        assert np.allclose(stepped, rotation_step(r, w, 1 / 240), atol=1e-14)
        assert np.allclose(stepped @ stepped.T, np.eye(3), atol=1e-12)


ATTACKS = {
    "gps": dict(magnitude=6.0, direction=(1, 1, 0), rate=2.0, start=0.5, duration=20.0),
    "mag": dict(magnitude=40.0, start=0.3, duration=20.0, seed=4),
    "flow": dict(magnitude=0.4, start=0.2, duration=20.0, hold=0.3, seed=5),
    "gyro": dict(magnitude=15.0, axis="pitch", frequency=0.7, start=0.4, duration=20.0),
    "accel": dict(magnitude=0.8, axis="y", frequency=0.9, start=0.6, duration=20.0),
}


def _attacked_sim(families=("gps", "mag", "flow"), seed=3):
    sim = Simulation("x500", seed=seed)
    sim.reset(airborne_alt=6.0, schedule=AttackSchedule([make_attack(f, **ATTACKS[f]) for f in families]))
    sim.autopilot.set_target(PositionTarget(pos=np.array([4.0, -3.0, -8.0])))
    assert sim.autopilot.set_mode(Mode.OFFBOARD, sim.estimate)[0]
    return sim


@pytest.mark.parametrize("families", [("gps", "mag", "flow"), ("gyro", "accel")])
def test_modules_driven_by_hand_fly_the_same_trajectory_as_simulation_step(families):
    """sensors.sample -> reference attack state and apply -> estimator.update -> autopilot.update ->
    physics.step by hand (numpy objects between modules) against Simulation.step (floats throughout)."""
    fast, slow = _attacked_sim(families), _attacked_sim(families)
    target = np.array([4.0, -3.0, -8.0])
    for i in range(3 * 240):
        if i % 8 == 0:
            for s in (fast, slow):
                s.autopilot.set_target(PositionTarget(pos=target))
        fast.step(1)
        step_by_hand(slow)
    assert fast.attack_state.active == families
    for a, b in ((fast.truth.pos, slow.truth.pos), (fast.truth.rot, slow.truth.rot),
                 (fast.estimate.pos, slow.estimate.pos), (fast.estimate.rates, slow.estimate.rates),
                 (fast.autopilot.rotor_cmd, slow.autopilot.rotor_cmd)):
        assert np.allclose(a, b, rtol=0, atol=1e-9), (a, b)
    if "gps" in families:
        assert np.linalg.norm(fast.estimate.pos - fast.truth.pos) > 3.0  # the GPS spoof really acted
    else:  # the gyro spoof really acted: the reported pitch is off the true pitch by the bias
        bias = fast.attack_state.gyro_att[1]
        assert abs(bias) > 0.1
        assert abs(fast.estimate.euler[1] - euler_from_matrix(fast.truth.rot)[1] - bias) < 0.4 * abs(bias)
    fast.close()
    slow.close()


def _sampled_specs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    names = list(FAMILIES)
    for _ in range(n):
        picks = rng.choice(len(names), size=int(rng.integers(1, 3)), replace=False)
        yield [sample_attack(names[i], rng, start_range=(0.0, 5.0)) for i in picks]


def test_attack_schedule_matches_the_readable_reference():
    """AttackSchedule.evaluate (precompiled, float tuples) against a spec-by-spec numpy evaluation."""
    seen = set()
    for specs in _sampled_specs(60):
        sch = AttackSchedule(specs)
        for t in np.linspace(0.0, max(s.end for s in specs) + 1.0, 97):
            got, want = sch.evaluate(float(t)).to_state(), attack_state(specs, float(t))
            assert got.active == want.active
            seen.update(got.active)
            for name in ("gps_pos", "gps_vel", "gyro_att", "gyro_rate", "accel", "mag", "flow", "elapsed",
                         "remaining"):
                assert np.allclose(getattr(got, name), getattr(want, name), rtol=0, atol=1e-12), (name, t)
    assert seen == set(SENSORS)


def test_apply_attack_matches_the_numpy_reference():
    rng = np.random.default_rng(1)
    for specs in _sampled_specs(40, seed=2):
        clean = SensorReadings(gyro=rng.normal(size=3), accel=rng.normal(size=3), gps_pos=rng.normal(size=3),
                               gps_vel=rng.normal(size=3), mag_heading=float(rng.normal()),
                               baro_alt=float(rng.normal()), flow_vel=rng.normal(size=2), new_gps=True)
        st = attack_state(specs, specs[0].start + 0.5)
        got = apply_attack(raw_readings(clean), raw_attack(st)).write_to(SensorReadings())
        want = apply_attack_numpy(clean, st)
        for name in ("gyro", "accel", "gps_pos", "gps_vel", "mag_heading", "baro_alt", "flow_vel",
                     "attitude_offset", "rate_offset", "new_gps", "new_mag"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name
    quiet = raw_readings(clean)
    assert apply_attack(quiet, raw_attack(attack_state(specs, -1.0))) is quiet  # nothing active: untouched


@pytest.mark.parametrize("family", ["gps", "mag", "flow"])
def test_gated_attack_evaluation_changes_nothing(family):
    """step(8) evaluates a GPS/mag/flow bias only on that sensor's new samples; step(1) every step."""
    batched, single = _attacked_sim((family,)), _attacked_sim((family,))
    target = np.array([4.0, -3.0, -8.0])
    for _ in range(60):
        for s in (batched, single):
            s.autopilot.set_target(PositionTarget(pos=target))
        batched.step(8)
        for _ in range(8):
            single.step(1)
        assert np.array_equal(batched.estimate.pos, single.estimate.pos)
        assert np.array_equal(batched.estimate.euler, single.estimate.euler)
        for name in ("gps_pos", "gps_vel", "mag_heading", "flow_vel"):
            assert np.array_equal(getattr(batched.readings, name), getattr(single.readings, name))
    assert np.array_equal(batched.truth.pos, single.truth.pos)
    assert batched.attack_state.active == (family,)
    batched.close()
    single.close()


def test_state_objects_follow_the_step():
    """Lazily built numpy views are fresh after each step and stable until the next."""
    sim = Simulation("x500", seed=2)
    sim.reset(airborne_alt=5.0)
    t0, e = sim.truth, sim.estimate
    p0 = e.pos.copy()
    assert sim.truth is t0  # cached until the next step
    sim.autopilot.set_target(PositionTarget(pos=np.array([3.0, 0.0, -5.0])))
    sim.autopilot.set_mode(Mode.OFFBOARD, sim.estimate)
    sim.step(240)
    assert sim.truth is not t0 and sim.truth.pos[0] > t0.pos[0] + 0.5
    assert sim.estimate is e and not np.array_equal(e.pos, p0)  # one estimate object, refreshed
    assert sim.autopilot.rotor_cmd.shape == (4,) and np.all(sim.autopilot.rotor_cmd > 0)
    assert math.isclose(sim.time, 1.0) and sim.steps == 240
    sim.close()


@pytest.mark.parametrize("bad", ["--seconds=0", "--policies=fast", "--attacks=lidar"])
def test_benchmark_refuses_bad_arguments(bad):
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "env_speed.py"), bad],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "error" in r.stderr


def test_benchmark_prints_rates_and_ratio():
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "env_speed.py"), "--seconds", "0.3",
                        "--repeats", "1", "--attacks", "gps", "--policies", "random"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    row = next(line.split() for line in r.stdout.splitlines() if line.split()[:2] == ["gps", "random"])
    rate, ratio = float(row[2]), float(row[4])
    assert rate > 100 and 0 < ratio < 1  # the whole env is slower than bare PyBullet stepping
    assert "QUOTED" in r.stdout and "slowest setting" in r.stdout
