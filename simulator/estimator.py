"""On-board state estimator: a complementary filter as a small flight controller runs.

Attitude: gyro integration with accelerometer tilt correction (Mahony-style, using the
GPS-derived linear acceleration) and magnetometer heading correction. Position and
velocity: accelerometer dead-reckoning corrected by GPS (position and velocity, with
innovation gating and a PX4-like reset after a long rejection), barometer (primary
height source, as EKF2 by default) and optical flow (horizontal velocity).

It fuses whatever sensors it is given: attacked readings drag the estimate, a sudden
GPS jump beyond the gate is rejected (until the reset timeout), a slow drift passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from simulator.airframe import GRAVITY
from simulator.rotations import cross, euler_from_matrix, matrix_from_euler, rotation_step, wrap_angle
from simulator.sensors import SensorReadings

GRAVITY_NED = np.array([0.0, 0.0, GRAVITY])


@dataclass(frozen=True)
class EstimatorConfig:
    k_tilt: float = 0.5  # 1/s, accelerometer tilt correction
    k_heading: float = 0.8  # 1/s, magnetometer heading correction
    gps_pos_gain: float = 0.35  # per GPS update (10 Hz)
    gps_vel_from_pos: float = 0.3  # velocity correction from position innovation (1/s per update)
    gps_vel_gain: float = 0.3
    gps_z_gain: float = 0.03  # GPS height is secondary to the barometer
    baro_gain: float = 0.08  # per baro update (50 Hz)
    baro_vel_gain: float = 0.08
    flow_gain: float = 0.08  # per flow update (30 Hz)
    gps_gate: float = 5.0  # m, horizontal innovation beyond which a GPS fix is rejected
    gps_reset_timeout: float = 5.0  # s of continuous rejection before resetting to GPS


@dataclass
class EstimatedState:
    """What the flight controller believes (NED, FRD), as MAVLink telemetry reports it."""

    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gps_rejected: bool = False
    gps_innovation: float = 0.0


class Estimator:
    def __init__(self, dt: float, config: EstimatorConfig | None = None) -> None:
        self.dt = dt
        self.cfg = config or EstimatorConfig()
        self.reset(np.zeros(3), 0.0)

    def reset(self, pos: np.ndarray, yaw: float, vel: np.ndarray | None = None) -> None:
        self._rot = matrix_from_euler(0.0, 0.0, yaw)  # internal, un-spoofed by the attitude channel
        self.pos = np.asarray(pos, dtype=float).copy()
        self.vel = np.zeros(3) if vel is None else np.asarray(vel, dtype=float).copy()
        self._lin_acc = np.zeros(3)
        self._last_gps_vel: np.ndarray | None = None
        self._rejected_since: float | None = None
        self._t = 0.0
        self.state = EstimatedState(self.pos.copy(), self.vel.copy(), self._rot.copy(),
                                    (0.0, 0.0, yaw), np.zeros(3))

    def update(self, r: SensorReadings) -> EstimatedState:
        c, dt = self.cfg, self.dt
        self._t += dt
        # --- attitude: gyro integration + tilt + heading correction ---
        expected_f = self._rot.T @ (self._lin_acc - GRAVITY_NED)
        fn = np.linalg.norm(r.accel)
        en = np.linalg.norm(expected_f)
        corr = np.zeros(3)
        if fn > 1e-3 and en > 1e-3:
            corr = c.k_tilt * cross(r.accel / fn, expected_f / en)
        if r.new_mag:
            yaw = math.atan2(self._rot[1, 0], self._rot[0, 0])
            err = wrap_angle(r.mag_heading - yaw)
            # heading error about world z, expressed in body axes
            corr = corr + c.k_heading * err * self._rot[2, :]
        self._rot = rotation_step(self._rot, r.gyro + corr, dt)
        # the spoofed orientation channel (gyroscope attack) biases the output attitude
        roll, pitch, yaw = euler_from_matrix(self._rot)
        off = r.attitude_offset
        if off[0] or off[1] or off[2]:
            roll, pitch, yaw = roll + off[0], pitch + off[1], wrap_angle(yaw + off[2])
            rot_out = matrix_from_euler(roll, pitch, yaw)
        else:
            rot_out = self._rot
        # --- translation: dead reckoning on the (possibly spoofed) attitude ---
        acc_ned = rot_out @ r.accel + GRAVITY_NED
        self.vel += acc_ned * dt
        self.pos += self.vel * dt
        st = self.state
        if r.new_gps:
            innov = r.gps_pos - self.pos
            h = math.hypot(innov[0], innov[1])
            st.gps_innovation = h
            if h > c.gps_gate:
                if self._rejected_since is None:
                    self._rejected_since = self._t
                st.gps_rejected = True
                if self._t - self._rejected_since >= c.gps_reset_timeout:
                    self.pos[:2] = r.gps_pos[:2]
                    self.vel[:2] = r.gps_vel[:2]
                    self._rejected_since = None
                    st.gps_rejected = False
            else:
                self._rejected_since = None
                st.gps_rejected = False
                self.pos[:2] += c.gps_pos_gain * innov[:2]
                self.vel[:2] += c.gps_vel_from_pos * innov[:2] + c.gps_vel_gain * (r.gps_vel[:2] - self.vel[:2])
                self.pos[2] += c.gps_z_gain * innov[2]
                self.vel[2] += c.gps_z_gain * (r.gps_vel[2] - self.vel[2])
            if self._last_gps_vel is not None:
                la = (r.gps_vel - self._last_gps_vel) * 10.0
                self._lin_acc = 0.7 * self._lin_acc + 0.3 * np.clip(la, -15.0, 15.0)
            self._last_gps_vel = r.gps_vel.copy()
        if r.new_baro:
            dz = -r.baro_alt - self.pos[2]
            self.pos[2] += c.baro_gain * dz
            self.vel[2] += c.baro_vel_gain * dz
        if r.new_flow:
            cy, sy = math.cos(yaw), math.sin(yaw)
            fx, fy = r.flow_vel
            self.vel[0] += c.flow_gain * (cy * fx - sy * fy - self.vel[0])
            self.vel[1] += c.flow_gain * (sy * fx + cy * fy - self.vel[1])
        st.pos = self.pos.copy()
        st.vel = self.vel.copy()
        st.rot = rot_out
        st.euler = (roll, pitch, yaw)
        st.rates = r.gyro + r.rate_offset
        return st
