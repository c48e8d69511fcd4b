"""On-board state estimator: a complementary filter as a small flight controller runs.

Attitude: gyro integration with accelerometer tilt correction (Mahony-style, using the
GPS-derived linear acceleration) and magnetometer heading correction. Position and
velocity: accelerometer dead-reckoning corrected by GPS (position and velocity, with
innovation gating and a PX4-like reset after a long rejection), barometer (primary
height source, as EKF2 by default) and optical flow (horizontal velocity).

It fuses whatever sensors it is given: attacked readings drag the estimate, a sudden
GPS jump beyond the gate is rejected (until the reset timeout), a slow drift passes.
GPS, barometer, magnetometer and flow fields are read only on steps flagged ``new_*``
(``Simulation.step`` relies on this to skip evaluating their attacks in between).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from simulator.airframe import GRAVITY
from simulator.rotations import ZERO3, Mat9, Vec3, as_matrix, euler_from_mat9, mat9_from_euler, mat9_step, wrap_angle
from simulator.sensors import RawReadings, SensorConfig


@dataclass(frozen=True)
class EstimatorConfig:
    k_tilt: float = 0.5  # 1/s, accelerometer tilt correction
    k_heading: float = 0.8  # 1/s, magnetometer heading correction, applied only on the physics step of a new
    # magnetometer sample: on average k_heading * mag_hz / physics_hz (about 0.16/s at 48 of 240 Hz), so a gyro bias
    # of 0.01 rad/s holds the heading about 3.5 degrees off
    gps_pos_gain: float = 0.35  # per GPS update (at SensorConfig.gps_hz)
    gps_vel_from_pos: float = 0.3  # velocity correction from position innovation (1/s per update)
    gps_vel_gain: float = 0.3
    gps_z_gain: float = 0.03  # GPS height is secondary to the barometer
    baro_gain: float = 0.08  # per baro update (at SensorConfig.baro_hz)
    baro_vel_gain: float = 0.08
    flow_gain: float = 0.08  # per flow update (at SensorConfig.flow_hz)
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
    """The filter. Its loop runs on plain floats (:meth:`update`); ``state`` is the numpy
    :class:`EstimatedState` (one persistent object, refreshed by :meth:`publish`).

    ``gps_hz`` is the rate of GPS fixes, from which the linear acceleration is differentiated."""

    def __init__(self, dt: float, config: EstimatorConfig | None = None,
                 gps_hz: float = SensorConfig.gps_hz) -> None:
        self.dt = dt
        self.cfg = config or EstimatorConfig()
        self.gps_hz = gps_hz
        self.reset(np.zeros(3), 0.0)

    def reset(self, pos: np.ndarray, yaw: float, vel: np.ndarray | None = None) -> None:
        self._r: Mat9 = mat9_from_euler(0.0, 0.0, yaw)  # internal, un-spoofed by the attitude channel
        self._p: Vec3 = tuple(float(x) for x in np.asarray(pos, dtype=float))
        self._v: Vec3 = ZERO3 if vel is None else tuple(float(x) for x in np.asarray(vel, dtype=float))
        self._lin_acc: Vec3 = ZERO3
        self._last_gps_vel: Vec3 | None = None
        self._rejected_since: float | None = None
        self._t = 0.0
        # outputs of the last update (plain floats)
        self.out_pos: Vec3 = self._p
        self.out_vel: Vec3 = self._v
        self.out_rot: Mat9 = self._r
        self.out_euler: Vec3 = (0.0, 0.0, yaw)
        self.out_rates: Vec3 = ZERO3
        self.gps_rejected = False
        self.gps_innovation = 0.0
        self.state = EstimatedState(np.array(self._p), np.array(self._v), as_matrix(self._r),
                                    (0.0, 0.0, yaw), np.zeros(3))

    def publish(self) -> EstimatedState:
        """Write the last update's outputs into ``state`` (new arrays) and return it."""
        st = self.state
        st.pos = np.array(self.out_pos)
        st.vel = np.array(self.out_vel)
        st.rot = as_matrix(self.out_rot)
        st.euler = self.out_euler
        st.rates = np.array(self.out_rates)
        st.gps_rejected = self.gps_rejected
        st.gps_innovation = self.gps_innovation
        return st

    def update(self, r: RawReadings) -> None:
        """One filter step on plain-float readings; results in the ``out_*`` fields (:meth:`publish`
        copies them into ``state``)."""
        c, dt = self.cfg, self.dt
        self._t += dt
        # --- attitude: gyro integration + tilt + heading correction ---
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._r
        lx, ly, lz = self._lin_acc
        lz -= GRAVITY
        ex = r00 * lx + r10 * ly + r20 * lz  # expected specific force, body frame
        ey = r01 * lx + r11 * ly + r21 * lz
        ez = r02 * lx + r12 * ly + r22 * lz
        ax, ay, az = r.accel
        fn = math.sqrt(ax * ax + ay * ay + az * az)
        en = math.sqrt(ex * ex + ey * ey + ez * ez)
        cx = cy = cz = 0.0
        if fn > 1e-3 and en > 1e-3:
            k = c.k_tilt / (fn * en)  # k_tilt * cross(accel / |accel|, expected / |expected|)
            cx, cy, cz = k * (ay * ez - az * ey), k * (az * ex - ax * ez), k * (ax * ey - ay * ex)
        if r.new_mag:
            err = wrap_angle(r.mag_heading - math.atan2(r10, r00))
            # heading error about world z, expressed in body axes
            k = c.k_heading * err
            cx, cy, cz = cx + k * r20, cy + k * r21, cz + k * r22
        gx, gy, gz = r.gyro
        rot = self._r = mat9_step(self._r, gx + cx, gy + cy, gz + cz, dt)
        # the spoofed orientation channel (gyroscope attack) biases the output attitude
        roll, pitch, yaw = euler_from_mat9(rot)
        o0, o1, o2 = r.attitude_offset
        if o0 or o1 or o2:
            roll, pitch, yaw = roll + o0, pitch + o1, wrap_angle(yaw + o2)
            rot = mat9_from_euler(roll, pitch, yaw)
        # --- translation: dead reckoning on the (possibly spoofed) attitude ---
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        px, py, pz = self._p
        vx, vy, vz = self._v
        vx += (r00 * ax + r01 * ay + r02 * az) * dt
        vy += (r10 * ax + r11 * ay + r12 * az) * dt
        vz += (r20 * ax + r21 * ay + r22 * az + GRAVITY) * dt
        px += vx * dt
        py += vy * dt
        pz += vz * dt
        if r.new_gps:
            gp, gv, gps_hz = r.gps_pos, r.gps_vel, self.gps_hz
            ix, iy, iz = gp[0] - px, gp[1] - py, gp[2] - pz
            h = math.hypot(ix, iy)
            self.gps_innovation = h
            if h > c.gps_gate:
                if self._rejected_since is None:
                    self._rejected_since = self._t
                self.gps_rejected = True
                if self._t - self._rejected_since >= c.gps_reset_timeout:
                    px, py = gp[0], gp[1]
                    vx, vy = gv[0], gv[1]
                    self._rejected_since = None
                    self.gps_rejected = False
            else:
                self._rejected_since = None
                self.gps_rejected = False
                kp, kv, kg, kz = c.gps_pos_gain, c.gps_vel_from_pos, c.gps_vel_gain, c.gps_z_gain
                px += kp * ix
                py += kp * iy
                vx += kv * ix + kg * (gv[0] - vx)
                vy += kv * iy + kg * (gv[1] - vy)
                pz += kz * iz
                vz += kz * (gv[2] - vz)
            last = self._last_gps_vel
            if last is not None:
                la = self._lin_acc
                self._lin_acc = tuple(0.7 * la[i] + 0.3 * min(max((gv[i] - last[i]) * gps_hz, -15.0), 15.0)
                                      for i in range(3))
            self._last_gps_vel = gv
        if r.new_baro:
            dz = -r.baro_alt - pz
            pz += c.baro_gain * dz
            vz += c.baro_vel_gain * dz
        if r.new_flow and r.flow_quality > 0.0:
            cyaw, syaw = math.cos(yaw), math.sin(yaw)
            fx, fy = r.flow_vel
            g = c.flow_gain
            vx += g * (cyaw * fx - syaw * fy - vx)
            vy += g * (syaw * fx + cyaw * fy - vy)
        self._p = self.out_pos = (px, py, pz)
        self._v = self.out_vel = (vx, vy, vz)
        self.out_rot = rot
        self.out_euler = (roll, pitch, yaw)
        q0, q1, q2 = r.rate_offset
        self.out_rates = (gx + q0, gy + q1, gz + q2)
