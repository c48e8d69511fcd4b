"""The simulator's float fast path agrees with its public numpy API and skips nothing that matters."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simulator import Simulation
from simulator.attacks import AttackSchedule, apply_attack, make_attack
from simulator.autopilot import Mode, PositionTarget
from simulator.rotations import (
    as_matrix,
    euler_from_mat9,
    euler_from_matrix,
    mat9,
    mat9_from_euler,
    mat9_step,
    matrix_from_euler,
    rotation_step,
)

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
}


def _attacked_sim(families=("gps", "mag", "flow"), seed=3):
    sim = Simulation("x500", seed=seed)
    sim.reset(airborne_alt=6.0, schedule=AttackSchedule([make_attack(f, **ATTACKS[f]) for f in families]))
    sim.autopilot.set_target(PositionTarget(pos=np.array([4.0, -3.0, -8.0])))
    assert sim.autopilot.set_mode(Mode.OFFBOARD, sim.estimate)[0]
    return sim


def test_public_module_api_flies_the_same_trajectory_as_simulation_step():
    """physics.step -> sensors.sample -> apply_attack -> estimator.update -> autopilot.update by hand
    (numpy objects between modules) against Simulation.step (floats between modules)."""
    fast, slow = _attacked_sim(), _attacked_sim()
    target = np.array([4.0, -3.0, -8.0])
    for i in range(3 * 240):
        if i % 8 == 0:
            for s in (fast, slow):
                s.autopilot.set_target(PositionTarget(pos=target))
        fast.step(1)
        truth = slow.physics.state
        clean = slow.sensors.sample(truth)
        attacked = apply_attack(clean, slow.schedule.evaluate(slow.time))
        est = slow.estimator.update(attacked)
        slow.physics.step(slow.autopilot.update(est))
        slow.time += slow.dt
    assert fast.attack_state.active == ("gps", "mag", "flow")
    for a, b in ((fast.truth.pos, slow.truth.pos), (fast.truth.rot, slow.truth.rot),
                 (fast.estimate.pos, slow.estimate.pos), (fast.estimate.rates, slow.estimate.rates),
                 (fast.autopilot.rotor_cmd, slow.autopilot.rotor_cmd)):
        assert np.allclose(a, b, rtol=0, atol=1e-9), (a, b)
    assert np.linalg.norm(fast.estimate.pos - fast.truth.pos) > 3.0  # the GPS spoof really acted
    fast.close()
    slow.close()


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
