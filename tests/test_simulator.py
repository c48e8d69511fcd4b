"""Physics, estimator and autopilot behave like a real multicopter."""

import math

import numpy as np
import pytest
from conftest import WHITE, fly_sim_offboard

from simulator import Simulation
from simulator.attacks import AttackSchedule, make_attack
from simulator.autopilot import Mode, PositionTarget
from simulator.rotations import euler_from_matrix


@pytest.mark.parametrize("airframe", ["x500", "cf2x"])
def test_hover_holds_altitude_for_30_s(airframe):
    sim = Simulation(airframe, seed=1, sensor_config=WHITE)
    sim.reset(airborne_alt=5.0)
    alts = []
    fly_sim_offboard(sim, 30.0, record=lambda s: alts.append(-s.truth.pos[2]))
    sim.close()
    assert max(abs(a - 5.0) for a in alts) < 0.2
    assert abs(alts[-1] - 5.0) < 0.1


def test_position_step_settles_with_bounded_overshoot(sim):
    sim.reset(airborne_alt=5.0)
    target = np.array([5.0, 0.0, -5.0])
    sim.autopilot.set_target(PositionTarget(pos=target))
    assert sim.autopilot.set_mode(Mode.OFFBOARD, sim.estimate)[0]
    xs = []
    fly_sim_offboard(sim, 12.0, target, record=lambda s: xs.append(s.truth.pos[0]))
    overshoot = max(xs) - 5.0
    t_settle = next(i for i in range(len(xs)) if all(abs(x - 5.0) < 0.3 for x in xs[i:])) / 240
    assert 0.0 < max(xs) and overshoot < 0.75, f"overshoot {overshoot:.2f} m"
    assert t_settle < 6.0, f"settling time {t_settle:.1f} s"
    assert abs(xs[-1] - 5.0) < 0.15


def test_same_seed_same_trajectory():
    runs = []
    for _ in range(2):
        s = Simulation("x500", seed=42, sensor_config=WHITE)
        s.reset(airborne_alt=5.0, schedule=AttackSchedule([make_attack("mag", magnitude=40.0, start=1.0,
                                                                       duration=5.0, seed=3)]))
        s.autopilot.set_target(PositionTarget(pos=np.array([3.0, 2.0, -6.0])))
        s.autopilot.set_mode(Mode.OFFBOARD, s.estimate)
        fly_sim_offboard(s, 6.0, [3.0, 2.0, -6.0])
        runs.append((s.truth.pos.copy(), s.estimate.pos.copy()))
        s.close()
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    other = Simulation("x500", seed=43, sensor_config=WHITE)
    other.reset(airborne_alt=5.0)
    fly_sim_offboard(other, 1.0)
    assert not np.array_equal(other.estimate.pos, runs[0][1])
    other.close()


def test_vehicle_rests_on_ground_and_impact_is_detected(sim):
    sim.reset()  # on the ground, disarmed
    fly_sim_offboard(sim, 2.0)
    assert sim.truth.on_ground and abs(sim.truth.vel[2]) < 0.05
    assert abs(-sim.truth.pos[2] - sim.physics.rest_height) < 0.02
    sim.reset(airborne_alt=3.0)
    sim.autopilot.disarm(force=True)  # motors off in the air: it falls
    fly_sim_offboard(sim, 2.0)
    assert sim.truth.on_ground
    assert sim.truth.impact_speed > 5.0  # ~sqrt(2 g 3 m) = 7.7 m/s


def test_takeoff_land_disarm_cycle(sim):
    sim.reset()
    ap = sim.autopilot
    assert ap.arm(sim.estimate)[0]
    assert ap.set_mode(Mode.TAKEOFF, sim.estimate)[0]
    fly_sim_offboard(sim, 6.0)
    assert ap.mode == Mode.HOLD and abs(-sim.truth.pos[2] - ap.params.takeoff_alt) < 0.4
    ap.set_mode(Mode.LAND, sim.estimate)
    fly_sim_offboard(sim, 12.0)
    assert sim.truth.on_ground and not ap.armed


def test_offboard_needs_setpoints_and_falls_back_to_hold(sim):
    sim.reset(airborne_alt=5.0)
    ap = sim.autopilot
    fly_sim_offboard(sim, 1.5)
    assert not ap.set_mode(Mode.OFFBOARD, sim.estimate)[0]  # no setpoint for > COM_OF_LOSS_T
    ap.set_target(PositionTarget(pos=np.array([2.0, 0.0, -5.0])))
    assert ap.set_mode(Mode.OFFBOARD, sim.estimate)[0]
    fly_sim_offboard(sim, 2.0)  # setpoints stop: failsafe
    assert ap.mode == Mode.HOLD
    assert any("offboard" in e.lower() for e in ap.events)


def test_gps_drift_moves_estimate_and_pid_moves_truth_by_minus_b(sim):
    b = np.array([8.0, 0.0, 0.0])
    sched = AttackSchedule([make_attack("gps", magnitude=8.0, direction=(1, 0, 0), rate=2.0, start=2.0,
                                        duration=40.0)])
    sim.reset(airborne_alt=5.0, schedule=sched)
    hold = sim.truth.pos.copy()
    sim.autopilot.set_target(PositionTarget(pos=hold))
    sim.autopilot.set_mode(Mode.OFFBOARD, sim.estimate)
    fly_sim_offboard(sim, 20.0, hold)
    est_err = sim.estimate.pos - sim.truth.pos
    assert np.allclose(est_err[:2], b[:2], atol=0.6), est_err
    assert np.allclose(sim.estimate.pos[:2], hold[:2], atol=0.5)  # the autopilot believes it holds
    assert np.allclose(sim.truth.pos[:2] - hold[:2], -b[:2], atol=0.7)


def test_sudden_gps_jump_is_gated_then_reset(sim):
    # one 15 m stair step: far beyond the 5 m innovation gate
    sched = AttackSchedule([make_attack("gps-stair", magnitude=15.0, direction=(0, 1, 0), step=15.0,
                                        period=20.0, start=1.0, duration=30.0)])
    sim.reset(airborne_alt=5.0, schedule=sched)
    fly_sim_offboard(sim, 3.0)
    assert sim.estimate.gps_rejected
    assert np.linalg.norm(sim.estimate.pos - sim.truth.pos) < 1.0  # the jump was gated
    fly_sim_offboard(sim, 5.0)  # past the reset timeout the estimator takes the GPS again
    assert not sim.estimate.gps_rejected
    assert abs((sim.estimate.pos - sim.truth.pos)[1] - 15.0) < 1.5


def test_slow_gps_drift_is_accepted(sim):
    sched = AttackSchedule([make_attack("gps-ramp", magnitude=10.0, direction=(0, 1, 0), rate=0.5, start=1.0,
                                        duration=30.0)])
    sim.reset(airborne_alt=5.0, schedule=sched)
    fly_sim_offboard(sim, 15.0)
    assert not sim.estimate.gps_rejected
    assert abs((sim.estimate.pos - sim.truth.pos)[1] - 7.0) < 1.0  # 14 s x 0.5 m/s, never gated


@pytest.mark.parametrize("injection", ["observation", "estimator"])
def test_gyro_attack_offsets_attitude_estimate_by_amplitude(injection):
    amp = 20.0
    sim = Simulation("x500", seed=5, injection=injection, sensor_config=WHITE)
    sched = AttackSchedule([make_attack("gyro", magnitude=amp, axis="roll", frequency=0.25, start=1.0,
                                        duration=8.0)])
    sim.reset(airborne_alt=10.0, schedule=sched)
    diffs, true_roll = [], []

    def rec(s):
        if 1.0 < s.time < 9.0:
            roll = euler_from_matrix(s.truth.rot)[0]
            diffs.append(s.estimate.euler[0] - roll)
            true_roll.append(roll)

    fly_sim_offboard(sim, 9.0, record=rec)
    sim.close()
    peak = math.degrees(max(abs(d) for d in diffs))
    tilt = math.degrees(max(abs(r) for r in true_roll))
    if injection == "observation":  # the vehicle stays level, only the telemetry is offset
        assert abs(peak - amp) < 1.5, peak
        assert tilt < 3.0
    else:  # the autopilot flies on the spoofed attitude and really tilts against it
        assert amp - 1.5 < peak < 1.5 * amp, peak
        assert tilt > 0.7 * amp


def test_observation_injection_keeps_autopilot_on_clean_estimate():
    sim = Simulation("x500", seed=3, injection="observation", sensor_config=WHITE)
    sched = AttackSchedule([make_attack("gps", magnitude=6.0, direction=(0, 1, 0), rate=2.0, start=1.0,
                                        duration=30.0)])
    sim.reset(airborne_alt=5.0, schedule=sched)
    fly_sim_offboard(sim, 8.0)
    assert abs((sim.estimate.pos - sim.truth.pos)[1] - 6.0) < 0.6  # telemetry is spoofed
    assert np.linalg.norm(sim.control_estimate.pos - sim.truth.pos) < 0.5  # the autopilot is not
    assert np.linalg.norm(sim.truth.pos[:2]) < 0.5
    sim.close()
