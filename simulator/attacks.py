"""Sensor attacks: validated specifications, bias functions, scenario files.

Every family of DESIGN.md's attack table is an :class:`AttackSpec`. An
:class:`AttackSchedule` holds several and, at any time, gives the bias each sensor
receives (:class:`AttackState`) - the simulator adds those biases to the sensor
readings, never to the truth. Times are seconds relative to the schedule's
reference (episode start, or arming in the SITL).
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from simulator.sensors import RawReadings, SensorReadings

SENSORS = ("gps", "gyro", "accel", "mag", "flow")

# family name -> (sensor, pattern)
FAMILIES: dict[str, tuple[str, str]] = {
    "gps": ("gps", "drift"),
    "gyro": ("gyro", "oscillatory"),
    "accel": ("accel", "oscillatory"),
    "mag": ("mag", "random"),
    "flow": ("flow", "random"),
    "gps-ramp": ("gps", "ramp"),
    "gps-stair": ("gps", "stair"),
}

# The paper's ranges (Table attack-params) and bounds on the shape parameters.
MAGNITUDE_RANGE = {"gps": (1.0, 20.0), "gyro": (1.0, 90.0), "accel": (0.5, 1.0),
                   "mag": (10.0, 90.0), "flow": (0.1, 0.5)}
MAGNITUDE_UNIT = {"gps": "m", "gyro": "deg", "accel": "m/s^2", "mag": "deg", "flow": "m/s"}
MAX_DURATION = {"gps": 60.0, "gyro": 60.0, "accel": 30.0, "mag": 60.0, "flow": 30.0}
PATTERNS = {"gps": ("drift", "ramp", "stair"), "gyro": ("oscillatory",),
            "accel": ("oscillatory",), "mag": ("random",), "flow": ("random",)}
RATE_RANGE = {"drift": (0.2, 5.0), "ramp": (0.01, 1.0)}  # m/s of GPS offset growth
STEP_RANGE = (0.1, 20.0)  # m per stair step (at most the magnitude)
PERIOD_RANGE = (0.5, 20.0)  # s between stair steps
FREQUENCY_RANGE = (0.05, 5.0)  # Hz, oscillatory attacks
HOLD_RANGE = (0.05, 5.0)  # s, how long a random bias is held before it is resampled
GYRO_AXES = ("roll", "pitch", "yaw")
ACCEL_AXES = ("x", "y", "z")


class ScenarioError(ValueError):
    """A scenario or attack specification that is malformed or out of range."""


@dataclass(frozen=True)
class AttackSpec:
    """One attack: which sensor, which bias pattern, how big, when and for how long.

    magnitude is in the sensor's unit (see ``MAGNITUDE_UNIT``): for GPS patterns it is
    the largest offset reached, for oscillations the amplitude, for random biases the
    bound of the uniformly drawn bias.
    """

    sensor: str
    pattern: str
    magnitude: float
    start: float = 0.0
    duration: float = 30.0
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)  # GPS offset direction (NED)
    axis: str = "roll"  # gyro: roll/pitch/yaw; accel: x/y/z (body)
    frequency: float = 0.5  # Hz (oscillatory)
    rate: float = 1.0  # m/s (drift, ramp)
    step: float = 1.0  # m (stair)
    period: float = 5.0  # s (stair)
    hold: float = 1.0  # s (random)
    seed: int = 0  # random patterns draw from this

    def __post_init__(self) -> None:
        validate(self)

    @property
    def end(self) -> float:
        return self.start + self.duration

    @property
    def family(self) -> str:
        for name, (sensor, pattern) in FAMILIES.items():
            if sensor == self.sensor and pattern == self.pattern:
                return name
        raise AssertionError("validated spec has a family")

    def to_dict(self) -> dict:
        d = {"sensor": self.sensor, "pattern": self.pattern, "magnitude": self.magnitude,
             "start": self.start, "duration": self.duration}
        extra = {"drift": ("direction", "rate"), "ramp": ("direction", "rate"),
                 "stair": ("direction", "step", "period"), "oscillatory": ("axis", "frequency"),
                 "random": ("hold", "seed")}[self.pattern]
        for k in extra:
            v = getattr(self, k)
            d[k] = list(v) if isinstance(v, tuple) else v
        return d


def _check_range(name: str, value: float, lo: float, hi: float, unit: str = "") -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ScenarioError(f"{name} {value:g}{unit} is outside [{lo:g}, {hi:g}]{unit}")


def validate(spec: AttackSpec) -> None:
    """Raise :class:`ScenarioError` unless every parameter lies in the paper's ranges."""
    if spec.sensor not in SENSORS:
        raise ScenarioError(f"unknown sensor {spec.sensor!r}; expected one of {', '.join(SENSORS)}")
    if spec.pattern not in PATTERNS[spec.sensor]:
        raise ScenarioError(
            f"pattern {spec.pattern!r} is not defined for {spec.sensor}; "
            f"expected {', '.join(PATTERNS[spec.sensor])}"
        )
    unit = " " + MAGNITUDE_UNIT[spec.sensor]
    _check_range(f"{spec.sensor} magnitude", spec.magnitude, *MAGNITUDE_RANGE[spec.sensor], unit)
    _check_range("start", spec.start, 0.0, 1e6, " s")
    _check_range(f"{spec.sensor} duration", spec.duration, 0.0, MAX_DURATION[spec.sensor], " s")
    if spec.pattern in ("drift", "ramp", "stair"):
        d = spec.direction
        if len(d) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in d):
            raise ScenarioError(f"direction must be three finite numbers, got {d!r}")
        if math.hypot(*d) < 1e-6:
            raise ScenarioError("direction must not be the zero vector")
    if spec.pattern in RATE_RANGE:
        _check_range(f"{spec.pattern} rate", spec.rate, *RATE_RANGE[spec.pattern], " m/s")
    if spec.pattern == "stair":
        _check_range("stair step", spec.step, *STEP_RANGE, " m")
        _check_range("stair period", spec.period, *PERIOD_RANGE, " s")
    if spec.pattern == "oscillatory":
        axes = GYRO_AXES if spec.sensor == "gyro" else ACCEL_AXES
        if spec.axis not in axes:
            raise ScenarioError(f"{spec.sensor} axis {spec.axis!r} not in {', '.join(axes)}")
        _check_range("frequency", spec.frequency, *FREQUENCY_RANGE, " Hz")
    if spec.pattern == "random":
        _check_range("hold", spec.hold, *HOLD_RANGE, " s")


def make_attack(family: str, **params) -> AttackSpec:
    """Build a spec from a family name (``gps``, ``gps-ramp``, ``gyro``, ...) and parameters."""
    if family not in FAMILIES:
        raise ScenarioError(f"unknown attack family {family!r}; expected one of {', '.join(FAMILIES)}")
    sensor, pattern = FAMILIES[family]
    if "direction" in params:
        params["direction"] = tuple(float(x) for x in params["direction"])
    return AttackSpec(sensor=sensor, pattern=pattern, **params)


def sample_attack(family: str, rng: np.random.Generator, start_range: tuple[float, float] = (2.0, 10.0),
                  max_duration: float | None = None) -> AttackSpec:
    """Draw a random attack of one family with every parameter inside the paper's ranges."""
    sensor, pattern = FAMILIES[family]
    lo, hi = MAGNITUDE_RANGE[sensor]
    dur_hi = MAX_DURATION[sensor] if max_duration is None else min(max_duration, MAX_DURATION[sensor])
    params: dict = {
        "magnitude": float(rng.uniform(lo, hi)),
        "start": float(rng.uniform(*start_range)),
        "duration": float(rng.uniform(0.5 * dur_hi, dur_hi)),
        "seed": int(rng.integers(0, 2**31 - 1)),
    }
    if sensor == "gps":
        heading = rng.uniform(0, 2 * math.pi)
        params["direction"] = (math.cos(heading), math.sin(heading), 0.0)
        if pattern == "drift":
            params["rate"] = float(rng.uniform(0.5, 3.0))
        elif pattern == "ramp":
            params["rate"] = float(rng.uniform(0.05, 0.5))
        else:
            params["step"] = float(rng.uniform(0.5, 2.0))
            params["period"] = float(rng.uniform(2.0, 8.0))
    elif pattern == "oscillatory":
        axes = GYRO_AXES if sensor == "gyro" else ACCEL_AXES
        params["axis"] = axes[int(rng.integers(0, 3 if sensor == "gyro" else 2))]
        params["frequency"] = float(rng.uniform(0.1, 1.0))
    else:
        params["hold"] = float(rng.uniform(0.5, 2.0))
    return AttackSpec(sensor=sensor, pattern=pattern, **params)


@dataclass
class AttackState:
    """Biases every sensor receives at one instant, plus the privileged summary."""

    gps_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # NED m
    gps_vel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # consistent velocity spoof
    gyro_att: np.ndarray = field(default_factory=lambda: np.zeros(3))  # roll, pitch, yaw (rad)
    gyro_rate: np.ndarray = field(default_factory=lambda: np.zeros(3))  # d/dt of gyro_att
    accel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # body m/s^2
    mag: float = 0.0  # heading bias (rad)
    flow: np.ndarray = field(default_factory=lambda: np.zeros(2))  # body m/s
    active: tuple[str, ...] = ()
    elapsed: float = 0.0  # s since the earliest active attack began
    remaining: float = 0.0  # s until the last active attack ends

    @property
    def any(self) -> bool:
        return bool(self.active)


class RawAttack:
    """:class:`AttackState` as plain float tuples (the simulator loop's form).

    The class attributes are the defaults, so ``RawAttack()`` costs no ``__init__``."""

    gps_pos = gps_vel = gyro_att = gyro_rate = accel = (0.0, 0.0, 0.0)
    mag = 0.0
    flow = (0.0, 0.0)
    active: tuple[str, ...] = ()
    elapsed = remaining = 0.0

    def to_state(self) -> AttackState:
        return AttackState(np.array(self.gps_pos), np.array(self.gps_vel), np.array(self.gyro_att),
                           np.array(self.gyro_rate), np.array(self.accel), self.mag, np.array(self.flow),
                           self.active, self.elapsed, self.remaining)


_DRIFT, _RAMP, _STAIR, _GYRO, _ACCEL, _MAG, _FLOW = range(7)  # evaluate_fast's pattern codes


def _add_at(v: tuple[float, float, float], i: int, x: float) -> tuple[float, float, float]:
    return (v[0] + x, v[1], v[2]) if i == 0 else ((v[0], v[1] + x, v[2]) if i == 1 else (v[0], v[1], v[2] + x))


def bias_value(spec: AttackSpec, tau: float) -> float:
    """The scalar bias of ``spec`` at ``tau`` seconds into the attack (sensor units)."""
    m = spec.magnitude
    if spec.pattern == "drift":
        return min(spec.rate * tau, m)
    if spec.pattern == "ramp":
        return min(spec.rate * tau, m)
    if spec.pattern == "stair":
        return min(spec.step * (1 + math.floor(tau / spec.period)), m)
    if spec.pattern == "oscillatory":
        return m * math.sin(2 * math.pi * spec.frequency * tau)
    # random: piecewise-constant, uniform in [-m, m], redrawn every `hold` seconds
    k = int(tau // spec.hold)
    return m * float(np.random.default_rng([spec.seed, k]).uniform(-1.0, 1.0))


class AttackSchedule:
    """A list of attacks; :meth:`evaluate` gives the combined biases at a time."""

    def __init__(self, specs: list[AttackSpec] | tuple[AttackSpec, ...] = (), reference: str = "start") -> None:
        if reference not in ("start", "arming"):
            raise ScenarioError(f"time reference must be 'start' or 'arming', got {reference!r}")
        self.specs: list[AttackSpec] = list(specs)
        self.reference = reference
        self._rand_cache: dict[tuple[int, int], tuple[float, float]] = {}
        self._plan: list[tuple] = []
        self._plan_specs: list[AttackSpec] = []
        self._plan_sensors: frozenset[str] = frozenset()

    def add(self, spec: AttackSpec) -> None:
        self.specs.append(spec)

    def stop(self, sensor: str, now: float) -> None:
        """End every attack on ``sensor`` at time ``now`` (used by MAVLink failure injection)."""
        kept = []
        for s in self.specs:
            if s.sensor == sensor and s.end > now:
                if s.start < now:
                    kept.append(replace(s, duration=max(0.0, now - s.start)))
            else:
                kept.append(s)
        self.specs = kept

    def active_at(self, t: float) -> list[AttackSpec]:
        return [s for s in self.specs if s.start <= t < s.end]

    def evaluate(self, t: float) -> AttackState:
        raw = self.evaluate_fast(t)
        return AttackState() if raw is None else raw.to_state()

    def evaluate_fast(self, t: float) -> RawAttack | None:
        """:meth:`evaluate` as plain floats; None while no attack is active."""
        st = None
        names: list[str] = []
        first = last = 0.0
        plan = self._plan if self.specs == self._plan_specs else self._compiled()
        for start, end, sensor, code, s, k in plan:
            if not start <= t < end:
                continue
            if st is None:
                st, first, last = RawAttack(), start, end
            else:
                first, last = min(first, start), max(last, end)
            if not names or names[-1] != sensor:
                names.append(sensor)
            tau = t - start
            if code <= _STAIR:  # GPS offset along the unit direction k
                if code == _STAIR:
                    b = min(s.step * (1 + math.floor(tau / s.period)), s.magnitude)
                else:
                    b = min(s.rate * tau, s.magnitude)
                ux, uy, uz = k
                gx, gy, gz = st.gps_pos
                st.gps_pos = (gx + b * ux, gy + b * uy, gz + b * uz)
                if code != _STAIR and b < s.magnitude:
                    vx, vy, vz = st.gps_vel
                    st.gps_vel = (vx + s.rate * ux, vy + s.rate * uy, vz + s.rate * uz)
            elif code == _GYRO:
                i, w, a = k
                st.gyro_att = _add_at(st.gyro_att, i, a * math.sin(w * tau))
                st.gyro_rate = _add_at(st.gyro_rate, i, a * w * math.cos(w * tau))
            elif code == _ACCEL:
                i, w, a = k
                st.accel = _add_at(st.accel, i, a * math.sin(w * tau))
            elif code == _MAG:
                st.mag += math.radians(self._random(s, tau))
            else:
                fx, fy = self._random_pair(s, int(tau // s.hold))
                st.flow = (st.flow[0] + fx, st.flow[1] + fy)
        if st is not None:
            st.active = tuple(names)
            st.elapsed = t - first
            st.remaining = last - t
        return st

    def _compiled(self) -> list[tuple]:
        """Per-spec constants for :meth:`evaluate_fast`, ordered by sensor (rebuilt when ``specs`` changes)."""
        specs = self.specs
        if specs != self._plan_specs:  # (list == checks identity first: cheap)
            plan = []
            for s in specs:
                if s.sensor == "gps":
                    dx, dy, dz = s.direction
                    n = math.sqrt(dx * dx + dy * dy + dz * dz)
                    code = {"drift": _DRIFT, "ramp": _RAMP, "stair": _STAIR}[s.pattern]
                    k = (dx / n, dy / n, dz / n)
                elif s.sensor == "gyro":
                    code, k = _GYRO, (GYRO_AXES.index(s.axis), 2 * math.pi * s.frequency, math.radians(s.magnitude))
                elif s.sensor == "accel":
                    code, k = _ACCEL, (ACCEL_AXES.index(s.axis), 2 * math.pi * s.frequency, s.magnitude)
                else:
                    code, k = (_MAG if s.sensor == "mag" else _FLOW), None
                plan.append((s.start, s.start + s.duration, s.sensor, code, s, k))
            plan.sort(key=lambda e: SENSORS.index(e[2]))  # stable: same-sensor specs keep their order
            self._plan, self._plan_specs = plan, list(specs)
            self._plan_sensors = frozenset(e[2] for e in plan)
        return self._plan

    def sensors(self) -> frozenset[str]:
        """The sensors any of the specs attacks, at any time."""
        self._compiled()
        return self._plan_sensors

    def _random(self, s: AttackSpec, tau: float) -> float:
        return self._random_pair(s, int(tau // s.hold))[0]

    def _random_pair(self, s: AttackSpec, k: int) -> tuple[float, float]:
        key = (s.seed, k)
        if key not in self._rand_cache:
            u = np.random.default_rng([s.seed, k]).uniform(-1.0, 1.0, 2)
            self._rand_cache[key] = (s.magnitude * float(u[0]), s.magnitude * float(u[1]))
        return self._rand_cache[key]


def apply_attack(clean: SensorReadings, st: AttackState) -> SensorReadings:
    """Return the readings the estimator receives: ``clean`` plus the attack biases."""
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


def apply_attack_fast(clean: RawReadings, st: RawAttack | None) -> RawReadings:
    """:func:`apply_attack` on plain-float readings; ``clean`` itself when nothing is active."""
    if st is None or not st.active:
        return clean
    r = clean.copy()
    active = st.active
    if "gps" in active:
        (a, b, c), (x, y, z) = clean.gps_pos, st.gps_pos
        r.gps_pos = (a + x, b + y, c + z)
        (a, b, c), (x, y, z) = clean.gps_vel, st.gps_vel
        r.gps_vel = (a + x, b + y, c + z)
    if "gyro" in active:
        r.attitude_offset = st.gyro_att
        r.rate_offset = st.gyro_rate
    if "accel" in active:
        (a, b, c), (x, y, z) = clean.accel, st.accel
        r.accel = (a + x, b + y, c + z)
    if "mag" in active:
        r.mag_heading = clean.mag_heading + st.mag
    if "flow" in active:
        r.flow_vel = (clean.flow_vel[0] + st.flow[0], clean.flow_vel[1] + st.flow[1])
    return r


def load_scenario(path: str | Path) -> AttackSchedule:
    """Read a TOML scenario file::

        reference = "start"          # or "arming": times relative to arming (SITL)
        [[attack]]
        family = "gps"               # or sensor = "gps" + pattern = "drift"
        magnitude = 10.0
        start = 5.0
        duration = 30.0
        direction = [1.0, 0.0, 0.0]
        rate = 1.0
    """
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file {str(path)!r} does not exist")
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario file {path.name} is not valid TOML: {e}") from None
    return schedule_from_dict(data, source=path.name)


def schedule_from_dict(data: dict, source: str = "scenario") -> AttackSchedule:
    allowed_top = {"reference", "attack", "name", "description"}
    unknown = set(data) - allowed_top
    if unknown:
        raise ScenarioError(f"{source}: unknown top-level key(s) {', '.join(sorted(unknown))}")
    attacks = data.get("attack", [])
    if not isinstance(attacks, list) or not attacks:
        raise ScenarioError(f"{source}: needs at least one [[attack]] table")
    fields_ok = set(AttackSpec.__dataclass_fields__) | {"family"}
    specs = []
    for i, a in enumerate(attacks):
        if not isinstance(a, dict):
            raise ScenarioError(f"{source}: attack #{i + 1} is not a table")
        bad = set(a) - fields_ok
        if bad:
            raise ScenarioError(f"{source}: attack #{i + 1} has unknown key(s) {', '.join(sorted(bad))}")
        a = dict(a)
        try:
            if "family" in a:
                specs.append(make_attack(a.pop("family"), **a))
            else:
                if "sensor" not in a or "pattern" not in a or "magnitude" not in a:
                    raise ScenarioError("needs family, or sensor + pattern, and magnitude")
                if "direction" in a:
                    a["direction"] = tuple(float(x) for x in a["direction"])
                specs.append(AttackSpec(**a))
        except ScenarioError as e:
            raise ScenarioError(f"{source}: attack #{i + 1}: {e}") from None
        except (TypeError, ValueError) as e:
            raise ScenarioError(f"{source}: attack #{i + 1}: {e}") from None
    return AttackSchedule(specs, reference=data.get("reference", "start"))
