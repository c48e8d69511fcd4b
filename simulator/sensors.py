"""Sensor models computed from the true state, each at its own rate with seeded noise.

Readings are clean-plus-noise here; attacks are added afterwards (``attacks.py``), so
the same noise realisation is seen with and without an attack for the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simulator.airframe import GRAVITY
from simulator.physics import TrueState
from simulator.rotations import euler_from_matrix

GRAVITY_NED = np.array([0.0, 0.0, GRAVITY])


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


class _NoiseBank:
    """Draws standard-normal noise in blocks (one RNG call per second, not per sample)."""

    def __init__(self, rng: np.random.Generator, width: int, block: int = 256) -> None:
        self.rng, self.width, self.block = rng, width, block
        self._buf = rng.standard_normal((block, width))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i == self.block:
            self._buf = self.rng.standard_normal((self.block, self.width))
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


class SensorSuite:
    """Samples GPS, IMU, magnetometer, barometer and optical flow from the truth."""

    def __init__(self, physics_hz: float, seed: int, config: SensorConfig | None = None) -> None:
        self.cfg = config or SensorConfig()
        self.physics_hz = physics_hz
        self._every = {
            "gps": max(1, round(physics_hz / self.cfg.gps_hz)),
            "baro": max(1, round(physics_hz / self.cfg.baro_hz)),
            "mag": max(1, round(physics_hz / self.cfg.mag_hz)),
            "flow": max(1, round(physics_hz / self.cfg.flow_hz)),
        }
        self.reset(seed)

    def reset(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self._imu = _NoiseBank(rng, 6)
        self._slow = _NoiseBank(rng, 6 + 1 + 1 + 2)
        self._tick = 0
        self.readings = SensorReadings()

    def sample(self, s: TrueState) -> SensorReadings:
        c, r = self.cfg, self.readings
        n = self._imu.next()
        r.gyro = s.rates + c.gyro_std * n[:3]
        r.accel = s.rot.T @ (s.acc - GRAVITY_NED) + c.accel_std * n[3:]
        if s.on_ground:  # resting on the ground the contact force holds it up
            r.accel = s.rot.T @ (-GRAVITY_NED) + c.accel_std * n[3:]
        t = self._tick
        r.new_gps = t % self._every["gps"] == 0
        r.new_baro = t % self._every["baro"] == 0
        r.new_mag = t % self._every["mag"] == 0
        r.new_flow = t % self._every["flow"] == 0
        if r.new_gps or r.new_baro or r.new_mag or r.new_flow:
            m = self._slow.next()
            if r.new_gps:
                r.gps_pos = s.pos + np.asarray(c.gps_pos_std) * m[:3]
                r.gps_vel = s.vel + c.gps_vel_std * m[3:6]
            if r.new_mag:
                r.mag_heading = euler_from_matrix(s.rot)[2] + c.mag_std * m[6]
            if r.new_baro:
                r.baro_alt = -s.pos[2] + c.baro_std * m[7]
            if r.new_flow:
                v_body = s.rot.T @ s.vel
                r.flow_vel = v_body[:2] + c.flow_std * m[8:10]
        self._tick += 1
        return r
