"""Readable numpy references for the simulator's float loop, kept as test oracles.

The package keeps one implementation of each step, on plain floats and tuples. These are
the same steps written plainly on numpy objects, or driven by hand one module at a time;
``test_sim_fastpath.py`` compares the two.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from simulator.attacks import ACCEL_AXES, GYRO_AXES, SENSORS, AttackSpec, AttackState, RawAttack
from simulator.estimator import EstimatedState
from simulator.rotations import mat9
from simulator.sensors import RawReadings, SensorReadings
from simulator.world import Simulation

# ------------------------------------------------------------------ attacks


def bias_value(spec: AttackSpec, tau: float) -> float:
    """The scalar bias of a GPS or oscillatory ``spec`` at ``tau`` seconds into the attack (sensor units)."""
    m = spec.magnitude
    if spec.pattern in ("drift", "ramp", "drift-flow"):
        return min(spec.rate * tau, m)
    if spec.pattern == "stair":
        return min(spec.step * (1 + math.floor(tau / spec.period)), m)
    if spec.pattern == "oscillatory":
        return m * math.sin(2 * math.pi * spec.frequency * tau)
    raise ValueError(f"{spec.pattern} is drawn by random_bias")


def random_bias(spec: AttackSpec, tau: float) -> np.ndarray:
    """A random pattern's two biases at ``tau``: uniform in [-m, m], redrawn every ``hold`` seconds."""
    k = int(tau // spec.hold)
    return spec.magnitude * np.random.default_rng([spec.seed, k]).uniform(-1.0, 1.0, 2)


def attack_state(specs: list[AttackSpec], t: float) -> AttackState:
    """The combined biases of ``specs`` at time ``t``, one spec at a time."""
    st = AttackState()
    active = [s for s in specs if s.start <= t < s.end]
    for s in active:
        tau = t - s.start
        if s.sensor == "gps":
            u = np.asarray(s.direction, dtype=float) / np.linalg.norm(s.direction)
            b = bias_value(s, tau)
            st.gps_pos = st.gps_pos + b * u
            if s.pattern != "stair" and b < s.magnitude:  # while the offset grows, the velocity agrees
                st.gps_vel = st.gps_vel + s.rate * u
                if s.pattern == "drift-flow":  # ... and so does the flow (body axes as NED)
                    st.flow = st.flow + s.rate * u[:2]
        elif s.sensor == "gyro":  # degrees, as an attitude bias with its derivative on the rates
            i, w = GYRO_AXES.index(s.axis), 2 * math.pi * s.frequency
            st.gyro_att[i] += math.radians(bias_value(s, tau))
            st.gyro_rate[i] += math.radians(s.magnitude) * w * math.cos(w * tau)
        elif s.sensor == "accel":
            st.accel[ACCEL_AXES.index(s.axis)] += bias_value(s, tau)
        elif s.sensor == "mag":  # degrees of heading
            st.mag += math.radians(random_bias(s, tau)[0])
        else:
            st.flow = st.flow + random_bias(s, tau)
    if active:
        attacked = {s.sensor for s in active} | ({"flow"} if any(s.pattern == "drift-flow" for s in active) else set())
        st.active = tuple(name for name in SENSORS if name in attacked)
        st.elapsed = t - min(s.start for s in active)
        st.remaining = max(s.end for s in active) - t
    return st


def apply_attack_numpy(clean: SensorReadings, st: AttackState) -> SensorReadings:
    """The readings the estimator receives: ``clean`` plus the attack biases."""
    if not st.active:
        return clean
    r = copy.copy(clean)
    if "gps" in st.active:
        r.gps_pos = clean.gps_pos + st.gps_pos
        r.gps_vel = clean.gps_vel + st.gps_vel
    if "gyro" in st.active:
        r.attitude_offset = st.gyro_att.copy()
        r.rate_offset = st.gyro_rate.copy()
    if "accel" in st.active:
        r.accel = clean.accel + st.accel
    if "mag" in st.active:
        r.mag_heading = clean.mag_heading + st.mag
    if "flow" in st.active:
        r.flow_vel = clean.flow_vel + st.flow
    return r


# ------------------------------------------------------------------ float <-> numpy


def raw_readings(r: SensorReadings) -> RawReadings:
    """:class:`SensorReadings` in the estimator's float form."""
    raw = RawReadings()
    for k in ("gyro", "accel", "gps_pos", "gps_vel", "flow_vel", "attitude_offset", "rate_offset"):
        setattr(raw, k, tuple(np.asarray(getattr(r, k), dtype=float).tolist()))
    raw.mag_heading, raw.baro_alt = float(r.mag_heading), float(r.baro_alt)
    raw.new_gps, raw.new_baro, raw.new_mag, raw.new_flow = r.new_gps, r.new_baro, r.new_mag, r.new_flow
    return raw


def raw_attack(st: AttackState) -> RawAttack:
    """:class:`AttackState` in the float form :func:`~simulator.attacks.apply_attack` reads."""
    raw = RawAttack()
    for k in ("gps_pos", "gps_vel", "gyro_att", "gyro_rate", "accel", "flow"):
        setattr(raw, k, tuple(np.asarray(getattr(st, k), dtype=float).tolist()))
    raw.mag, raw.active, raw.elapsed, raw.remaining = float(st.mag), st.active, st.elapsed, st.remaining
    return raw


class EstimateFloats:
    """An :class:`EstimatedState` in the float form the autopilot reads."""

    def __init__(self, est: EstimatedState) -> None:
        self.out_pos = tuple(est.pos.tolist())
        self.out_vel = tuple(est.vel.tolist())
        self.out_rot = mat9(est.rot)
        self.out_euler = tuple(float(a) for a in est.euler)
        self.out_rates = tuple(est.rates.tolist())
        self._est = est

    def publish(self) -> EstimatedState:
        return self._est


def step_by_hand(sim: Simulation) -> None:
    """One physics step of ``sim`` through each module's API in turn, with numpy objects between them
    and the attack biases from :func:`attack_state` and :func:`apply_attack_numpy`."""
    truth = sim.physics.state
    floats = (tuple(v.tolist()) for v in (truth.pos, truth.vel, truth.acc, truth.rot.ravel(), truth.rates))
    clean = sim.sensors.sample(*floats, truth.on_ground).write_to(SensorReadings())
    attacked = apply_attack_numpy(clean, attack_state(sim.schedule.specs, sim.time))
    sim.estimator.update(raw_readings(attacked))
    sim.autopilot.update(EstimateFloats(sim.estimator.publish()))
    sim.physics.step(sim.autopilot.rotor_cmd.tolist())
    sim.time += sim.dt


# ------------------------------------------------------------------ rotations


def rotation_step(r: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """Integrate body rates over dt (Rodrigues), keeping R orthonormal."""
    wx, wy, wz = omega * dt
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    if angle < 1e-12:
        return r
    k = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]]) / angle
    dr = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)
    return r @ dr
