"""Sensor models computed from the true state, each at its own rate with seeded errors.

Readings are clean-plus-error here; attacks are added afterwards (``attacks.py``), so
the same error realisation is seen with and without an attack for the same seed.

The default error model (``SensorConfig``) is meant to be realistic enough that a detection result
means something on a vehicle; its figures and their sources are listed in ``simulator/README.md``:

* GPS position: a first-order Gauss-Markov error of about a metre (horizontal) that wanders over
  tens of seconds, plus a small white noise; GPS velocity: white noise.
* Gyroscope and accelerometer: white noise (from a noise density), a turn-on bias drawn once per
  flight and an in-run bias that wanders (Gauss-Markov with a long correlation time).
* Magnetometer: a local heading disturbance that wanders (Gauss-Markov), plus white noise.
* Optical flow: an angular rate, velocity over the true height, with a per-flight scale error, a
  slowly wandering rate bias and white noise, turned back into a velocity with the range finder's own
  noisy range; and quality drops (quality 0, no flow) at random times.
* Barometer: white noise.

``SensorConfig.white()`` is the earlier white-noise-only model, kept for comparisons.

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
    """Rates (Hz) and error figures (SI units; ``*_tau`` are correlation times in s, a ``*_std`` of a
    wandering error is its steady-state standard deviation). Sources: ``simulator/README.md``."""

    gps_hz: float = 10.0
    baro_hz: float = 50.0
    mag_hz: float = 50.0
    flow_hz: float = 30.0
    # GPS: white noise on each fix, plus the wandering error
    gps_pos_std: tuple[float, float, float] = (0.05, 0.05, 0.1)
    gps_wander_std: tuple[float, float, float] = (1.0, 1.0, 1.5)
    gps_wander_tau: float = 12.0
    gps_vel_std: float = 0.1
    # IMU: white noise per physics step (from a noise density), turn-on and in-run biases
    gyro_std: float = 0.0053
    gyro_turn_on_std: float = 0.0087
    gyro_bias_std: float = 8.7e-4
    gyro_bias_tau: float = 1000.0
    accel_std: float = 0.062
    accel_turn_on_std: float = 0.196
    accel_bias_std: float = 0.073
    accel_bias_tau: float = 300.0
    # magnetometer heading (rad): white noise and a wandering local disturbance
    mag_std: float = 0.005
    mag_disturbance_std: float = 0.035
    mag_disturbance_tau: float = 30.0
    baro_std: float = 0.05
    # optical flow: angular-rate errors (rad/s), the range finder's noise (m), quality drops
    flow_rate_std: float = 0.05
    flow_scale_std: float = 0.03
    flow_bias_std: float = 0.01
    flow_bias_tau: float = 60.0
    flow_min_range: float = 0.3
    range_std: float = 0.02
    flow_dropouts_per_s: float = 0.05
    flow_dropout_s: tuple[float, float] = (0.2, 1.0)
    flow_std: float = 0.0  # white velocity noise (m/s) on top (the white-noise model's only flow error)

    @classmethod
    def white(cls) -> SensorConfig:
        """The earlier model: white noise only, no biases, no wander, no flow dropouts."""
        return cls(gps_pos_std=(0.15, 0.15, 0.3), gps_wander_std=(0.0, 0.0, 0.0), gps_vel_std=0.05,
                   gyro_std=0.003, gyro_turn_on_std=0.0, gyro_bias_std=0.0, accel_std=0.03,
                   accel_turn_on_std=0.0, accel_bias_std=0.0, mag_disturbance_std=0.0, flow_rate_std=0.0,
                   flow_scale_std=0.0, flow_bias_std=0.0, range_std=0.0, flow_dropouts_per_s=0.0, flow_std=0.03)


# The error models by name (``armor-mav sitl --sensors``): the default, and the earlier white-noise-only one.
SENSOR_MODELS = {"realistic": SensorConfig, "white": SensorConfig.white}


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
    flow_range: float = 0.0  # m, the range finder beside the flow sensor
    flow_quality: float = 1.0  # 0 (no flow) to 1
    # orientation error injected by gyroscope tampering (roll, pitch, yaw rad); the
    # estimator's attitude output carries it (see attacks.apply_attack)
    attitude_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rate_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # its time derivative (rad/s)
    new_gps: bool = False
    new_baro: bool = False
    new_mag: bool = False
    new_flow: bool = False


_FIELDS = ("gyro", "accel", "gps_pos", "gps_vel", "mag_heading", "baro_alt", "flow_vel", "flow_range",
           "flow_quality", "attitude_offset", "rate_offset", "new_gps", "new_baro", "new_mag", "new_flow")
_ARRAYS = ("gyro", "accel", "gps_pos", "gps_vel", "flow_vel", "attitude_offset", "rate_offset")


class RawReadings:
    """:class:`SensorReadings` as plain floats and tuples (the hot loop's form)."""

    __slots__ = _FIELDS

    def __init__(self) -> None:
        self.gyro = ZERO3
        self.accel = (0.0, 0.0, -GRAVITY)
        self.gps_pos = ZERO3
        self.gps_vel = ZERO3
        self.mag_heading = 0.0
        self.baro_alt = 0.0
        self.flow_vel = (0.0, 0.0)
        self.flow_range = 0.0
        self.flow_quality = 1.0
        self.attitude_offset = ZERO3
        self.rate_offset = ZERO3
        self.new_gps = self.new_baro = self.new_mag = self.new_flow = False

    def copy(self) -> RawReadings:
        c = RawReadings.__new__(RawReadings)
        for k in _FIELDS:
            setattr(c, k, getattr(self, k))
        return c

    def write_to(self, r: SensorReadings) -> SensorReadings:
        """Fill ``r`` (new arrays, as a fresh sample would) and return it."""
        for k in _FIELDS:
            v = getattr(self, k)
            setattr(r, k, np.array(v) if k in _ARRAYS else v)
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


def markov_step(x: float, std: float, tau: float, dt: float, n: float) -> float:
    """One step of a first-order Gauss-Markov process with steady-state ``std`` and correlation time
    ``tau`` over ``dt``, driven by the standard-normal ``n``."""
    if std == 0.0:
        return 0.0
    a = math.exp(-dt / tau)
    return a * x + std * math.sqrt(1.0 - a * a) * n


def _uniform(n: float) -> float:
    """A uniform draw in (0, 1) from a standard-normal one."""
    return 0.5 * (1.0 + math.erf(n / math.sqrt(2.0)))


class SensorSuite:
    """Samples GPS, IMU, magnetometer, barometer, optical flow and its range finder from the truth."""

    def __init__(self, physics_hz: float, seed: int, config: SensorConfig | None = None) -> None:
        self.cfg = config or SensorConfig()
        self.physics_hz = physics_hz
        # physics steps between two samples of GPS, barometer, magnetometer, flow
        self._periods = tuple(max(1, round(physics_hz / hz))
                              for hz in (self.cfg.gps_hz, self.cfg.baro_hz, self.cfg.mag_hz, self.cfg.flow_hz))
        self.reset(seed)

    def reset(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        c = self.cfg
        self._imu = _NoiseBank(rng, 6)
        self._slow = _NoiseBank(rng, 6 + 1 + 1 + 2)
        self._errors = _NoiseBank(rng, 12)  # wandering errors, or one flow sample's rate, range and dropout draws
        first = rng.standard_normal(6 + 2)
        # per-flight constants: IMU turn-on biases (gyro, accel) and the flow scale error
        self._turn_on = tuple([c.gyro_turn_on_std * float(x) for x in first[:3]]
                              + [c.accel_turn_on_std * float(x) for x in first[3:6]])
        self._flow_scale = (1.0 + c.flow_scale_std * float(first[6]), 1.0 + c.flow_scale_std * float(first[7]))
        self._gps_wander = [0.0, 0.0, 0.0]
        self._imu_bias = [0.0] * 6  # in-run (gyro, accel)
        self._mag_disturbance = 0.0
        self._flow_bias = [0.0, 0.0]
        self._dropout_left = 0.0
        self._bias = self._turn_on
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

    def _wander(self) -> None:
        """Advance the wandering errors by one GPS period (they change slowly; the IMU biases with them)."""
        c, n = self.cfg, self._errors.next()
        dt = self._periods[0] / self.physics_hz
        w = self._gps_wander
        for i in range(3):
            w[i] = markov_step(w[i], c.gps_wander_std[i], c.gps_wander_tau, dt, n[i])
        b = self._imu_bias
        for i in range(3):
            b[i] = markov_step(b[i], c.gyro_bias_std, c.gyro_bias_tau, dt, n[3 + i])
            b[3 + i] = markov_step(b[3 + i], c.accel_bias_std, c.accel_bias_tau, dt, n[6 + i])
        self._bias = tuple(t + x for t, x in zip(self._turn_on, b))
        self._mag_disturbance = markov_step(self._mag_disturbance, c.mag_disturbance_std, c.mag_disturbance_tau,
                                            dt, n[9])
        fb = self._flow_bias
        fb[0] = markov_step(fb[0], c.flow_bias_std, c.flow_bias_tau, dt, n[10])
        fb[1] = markov_step(fb[1], c.flow_bias_std, c.flow_bias_tau, dt, n[11])

    def _flow(self, r: RawReadings, pos: Vec3, vb: tuple[float, float], m: list[float]) -> None:
        """One flow sample: rate = (1 + scale) * v / h + bias + noise, times the range finder's range; no
        flow (quality 0) during a quality drop."""
        c, n = self.cfg, self._errors.next()
        h = max(c.flow_min_range, -pos[2])
        rng = max(0.05, h + c.range_std * n[2])
        r.flow_range = rng
        if self._dropout_left > 0.0:
            self._dropout_left -= 1.0 / c.flow_hz
        elif c.flow_dropouts_per_s > 0.0 and _uniform(n[3]) < c.flow_dropouts_per_s / c.flow_hz:
            lo, hi = c.flow_dropout_s
            self._dropout_left = lo + (hi - lo) * _uniform(n[4])
        if self._dropout_left > 0.0:
            r.flow_vel, r.flow_quality = (0.0, 0.0), 0.0
            return
        fb, sc, rs = self._flow_bias, self._flow_scale, c.flow_rate_std
        wx = sc[0] * vb[0] / h + fb[0] + rs * n[0]
        wy = sc[1] * vb[1] / h + fb[1] + rs * n[1]
        r.flow_vel = (wx * rng + c.flow_std * m[8], wy * rng + c.flow_std * m[9])
        r.flow_quality = 1.0

    def sample(self, pos: Vec3, vel: Vec3, acc: Vec3, rot: Mat9, rates: Vec3, on_ground: bool) -> RawReadings:
        """One physics step's readings from the truth as floats (``QuadPhysics``' fields: NED ``pos``,
        ``vel``, ``acc``, body->NED ``rot`` as a row-major 9-tuple, body ``rates``); updates and
        returns ``raw``."""
        c, r = self.cfg, self.raw
        n0, n1, n2, n3, n4, n5 = self._imu.next()
        gs, acs = c.gyro_std, c.accel_std
        b0, b1, b2, b3, b4, b5 = self._bias
        r.gyro = (rates[0] + b0 + gs * n0, rates[1] + b1 + gs * n1, rates[2] + b2 + gs * n2)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        if on_ground:  # resting on the ground the contact force holds it up
            g = -GRAVITY
            r.accel = (r20 * g + b3 + acs * n3, r21 * g + b4 + acs * n4, r22 * g + b5 + acs * n5)
        else:
            fx, fy, fz = acc[0], acc[1], acc[2] - GRAVITY
            r.accel = (r00 * fx + r10 * fy + r20 * fz + b3 + acs * n3, r01 * fx + r11 * fy + r21 * fz + b4 + acs * n4,
                       r02 * fx + r12 * fy + r22 * fz + b5 + acs * n5)
        t = self._tick
        pg, pb, pm, pf = self._periods
        new_gps = r.new_gps = t % pg == 0
        new_baro = r.new_baro = t % pb == 0
        new_mag = r.new_mag = t % pm == 0
        new_flow = r.new_flow = t % pf == 0
        if new_gps or new_baro or new_mag or new_flow:
            m = self._slow.next()
            if new_gps:
                self._wander()
                sx, sy, sz = c.gps_pos_std
                wx, wy, wz = self._gps_wander
                vs = c.gps_vel_std
                r.gps_pos = (pos[0] + wx + sx * m[0], pos[1] + wy + sy * m[1], pos[2] + wz + sz * m[2])
                r.gps_vel = (vel[0] + vs * m[3], vel[1] + vs * m[4], vel[2] + vs * m[5])
            if new_mag:
                r.mag_heading = math.atan2(r10, r00) + self._mag_disturbance + c.mag_std * m[6]
            if new_baro:
                r.baro_alt = -pos[2] + c.baro_std * m[7]
            if new_flow:
                vx, vy, vz = vel
                vb = (r00 * vx + r10 * vy + r20 * vz, r01 * vx + r11 * vy + r21 * vz)
                self._flow(r, pos, vb, m)
        self._tick = t + 1
        self._stale = True
        return r
