"""Sensor models computed from the true state, each at its own rate with seeded noise.

Readings are clean-plus-noise here; attacks are added afterwards (``attacks.py``), so
the same noise realisation is seen with and without an attack for the same seed.

The simulator's loop works on :class:`RawReadings` (plain floats); the numpy
:class:`SensorReadings` is built from it when someone reads ``SensorSuite.readings``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from simulator.airframe import GRAVITY
from simulator.rotations import ZERO3, Mat9, Vec3


@dataclass(frozen=True)
class SensorConfig:
    """Rates (Hz) and noise standard deviations (SI units)."""

    gps_hz: float = 10.0
    baro_hz: float = 50.0
    mag_hz: float = 50.0
    flow_hz: float = 30.0
    gps_pos_std: tuple[float, float, float] = (0.15, 0.15, 0.3)
    gps_vel_std: float = 0.05
    gyro_std: float = 0.003
    accel_std: float = 0.03
    mag_std: float = 0.005  # heading, rad
    baro_std: float = 0.05
    flow_std: float = 0.03


@dataclass
class SensorReadings:
    """Latest reading of each sensor and whether it is new this physics step."""

    gyro: np.ndarray = field(default_factory=lambda: np.zeros(3))  # body rad/s
    accel: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -GRAVITY]))  # specific force
    gps_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # NED m
    gps_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mag_heading: float = 0.0  # rad
    baro_alt: float = 0.0  # m above home
    flow_vel: np.ndarray = field(default_factory=lambda: np.zeros(2))  # body-frame horizontal m/s
    # orientation error injected by gyroscope tampering (roll, pitch, yaw rad); the
    # estimator's attitude output carries it (see attacks.apply_attack)
    attitude_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rate_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # its time derivative (rad/s)
    new_gps: bool = False
    new_baro: bool = False
    new_mag: bool = False
    new_flow: bool = False


class RawReadings:
    """:class:`SensorReadings` as plain floats and tuples (the hot loop's form)."""

    __slots__ = ("gyro", "accel", "gps_pos", "gps_vel", "mag_heading", "baro_alt", "flow_vel",
                 "attitude_offset", "rate_offset", "new_gps", "new_baro", "new_mag", "new_flow")

    def __init__(self) -> None:
        self.gyro = ZERO3
        self.accel = (0.0, 0.0, -GRAVITY)
        self.gps_pos = ZERO3
        self.gps_vel = ZERO3
        self.mag_heading = 0.0
        self.baro_alt = 0.0
        self.flow_vel = (0.0, 0.0)
        self.attitude_offset = ZERO3
        self.rate_offset = ZERO3
        self.new_gps = self.new_baro = self.new_mag = self.new_flow = False

    def copy(self) -> RawReadings:
        c = RawReadings.__new__(RawReadings)
        c.gyro, c.accel, c.gps_pos, c.gps_vel = self.gyro, self.accel, self.gps_pos, self.gps_vel
        c.mag_heading, c.baro_alt, c.flow_vel = self.mag_heading, self.baro_alt, self.flow_vel
        c.attitude_offset, c.rate_offset = self.attitude_offset, self.rate_offset
        c.new_gps, c.new_baro, c.new_mag, c.new_flow = self.new_gps, self.new_baro, self.new_mag, self.new_flow
        return c

    def write_to(self, r: SensorReadings) -> SensorReadings:
        """Fill ``r`` (new arrays, as a fresh sample would) and return it."""
        r.gyro, r.accel = np.array(self.gyro), np.array(self.accel)
        r.gps_pos, r.gps_vel = np.array(self.gps_pos), np.array(self.gps_vel)
        r.mag_heading, r.baro_alt = self.mag_heading, self.baro_alt
        r.flow_vel = np.array(self.flow_vel)
        r.attitude_offset, r.rate_offset = np.array(self.attitude_offset), np.array(self.rate_offset)
        r.new_gps, r.new_baro, r.new_mag, r.new_flow = self.new_gps, self.new_baro, self.new_mag, self.new_flow
        return r


class _NoiseBank:
    """Draws standard-normal noise in blocks (one RNG call per ``block`` samples, not per sample)."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 256) -> None:
        self.rng, self.width, self.block = rng, width, block
        self._buf = rng.standard_normal((block, width)).tolist()
        self._i = 0

    def next(self) -> list[float]:
        if self._i == self.block:
            self._buf = self.rng.standard_normal((self.block, self.width)).tolist()
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


class SensorSuite:
    """Samples GPS, IMU, magnetometer, barometer and optical flow from the truth."""

    def __init__(self, physics_hz: float, seed: int, config: SensorConfig | None = None) -> None:
        self.cfg = config or SensorConfig()
        self.physics_hz = physics_hz
        # physics steps between two samples of GPS, barometer, magnetometer, flow
        self._periods = tuple(max(1, round(physics_hz / hz))
                              for hz in (self.cfg.gps_hz, self.cfg.baro_hz, self.cfg.mag_hz, self.cfg.flow_hz))
        self.reset(seed)

    def reset(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self._imu = _NoiseBank(rng, 6)
        self._slow = _NoiseBank(rng, 6 + 1 + 1 + 2)
        self._tick = 0
        self.raw = RawReadings()
        self._readings = SensorReadings()
        self._stale = False

    @property
    def readings(self) -> SensorReadings:
        """The latest clean readings (one persistent object, refreshed when read)."""
        if self._stale:
            self.raw.write_to(self._readings)
            self._stale = False
        return self._readings

    def sample(self, pos: Vec3, vel: Vec3, acc: Vec3, rot: Mat9, rates: Vec3, on_ground: bool) -> RawReadings:
        """One physics step's readings from the truth as floats (``QuadPhysics``' fields: NED ``pos``,
        ``vel``, ``acc``, body->NED ``rot`` as a row-major 9-tuple, body ``rates``); updates and
        returns ``raw``."""
        c, r = self.cfg, self.raw
        n0, n1, n2, n3, n4, n5 = self._imu.next()
        gs, acs = c.gyro_std, c.accel_std
        r.gyro = (rates[0] + gs * n0, rates[1] + gs * n1, rates[2] + gs * n2)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        if on_ground:  # resting on the ground the contact force holds it up
            g = -GRAVITY
            r.accel = (r20 * g + acs * n3, r21 * g + acs * n4, r22 * g + acs * n5)
        else:
            fx, fy, fz = acc[0], acc[1], acc[2] - GRAVITY
            r.accel = (r00 * fx + r10 * fy + r20 * fz + acs * n3, r01 * fx + r11 * fy + r21 * fz + acs * n4,
                       r02 * fx + r12 * fy + r22 * fz + acs * n5)
        t = self._tick
        pg, pb, pm, pf = self._periods
        new_gps = r.new_gps = t % pg == 0
        new_baro = r.new_baro = t % pb == 0
        new_mag = r.new_mag = t % pm == 0
        new_flow = r.new_flow = t % pf == 0
        if new_gps or new_baro or new_mag or new_flow:
            m = self._slow.next()
            if new_gps:
                sx, sy, sz = c.gps_pos_std
                vs = c.gps_vel_std
                r.gps_pos = (pos[0] + sx * m[0], pos[1] + sy * m[1], pos[2] + sz * m[2])
                r.gps_vel = (vel[0] + vs * m[3], vel[1] + vs * m[4], vel[2] + vs * m[5])
            if new_mag:
                r.mag_heading = math.atan2(r10, r00) + c.mag_std * m[6]
            if new_baro:
                r.baro_alt = -pos[2] + c.baro_std * m[7]
            if new_flow:
                vx, vy, vz = vel
                r.flow_vel = (r00 * vx + r10 * vy + r20 * vz + c.flow_std * m[8],
                              r01 * vx + r11 * vy + r21 * vz + c.flow_std * m[9])
        self._tick = t + 1
        self._stale = True
        return r
