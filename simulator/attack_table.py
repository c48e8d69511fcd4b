"""The attack table: which attack families exist, their parameters, their ranges.

Every family of the attack table (docs/design.md, "The attack table") is an
:class:`AttackSpec`; :func:`validate` refuses a value outside the paper's ranges and
:func:`sample_attack` draws one inside them. ``simulator.attacks`` re-exports these names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# family name -> (sensor, pattern); a family named after its sensor is that sensor's default pattern
FAMILIES: dict[str, tuple[str, str]] = {
    "gps": ("gps", "drift"),
    "gyro": ("gyro", "oscillatory"),
    "accel": ("accel", "oscillatory"),
    "mag": ("mag", "random"),
    "flow": ("flow", "random"),
    "gps-ramp": ("gps", "ramp"),
    "gps-stair": ("gps", "stair"),
    # a GPS drift whose spoofer also moves the optical flow consistently (the flow reports the spoof's velocity
    # while the offset grows): what a careful attacker does against a flow cross-check; evaluation only
    "gps-flow": ("gps", "drift-flow"),
}
# families flown only when asked for (not drawn by default in training)
EVALUATION_ONLY = ("gps-flow",)
# the attacked sensors, in the order of their first family
SENSORS: tuple[str, ...] = tuple(dict.fromkeys(sensor for sensor, _ in FAMILIES.values()))
# sensor -> the patterns it can be attacked with, in family order
PATTERNS: dict[str, tuple[str, ...]] = {
    s: tuple(pattern for sensor, pattern in FAMILIES.values() if sensor == s) for s in SENSORS
}

# The paper's ranges (Table attack-params) and bounds on the shape parameters.
MAGNITUDE_RANGE = {"gps": (1.0, 20.0), "gyro": (1.0, 90.0), "accel": (0.5, 1.0),
                   "mag": (10.0, 90.0), "flow": (0.1, 0.5)}
# An opt-in research range (``ranges = "extended"`` in a scenario or campaign file): GPS offsets to 100 m.
EXTENDED_MAGNITUDE_RANGE = {**MAGNITUDE_RANGE, "gps": (1.0, 100.0)}
RANGES = {"paper": MAGNITUDE_RANGE, "extended": EXTENDED_MAGNITUDE_RANGE}
MAGNITUDE_UNIT = {"gps": "m", "gyro": "deg", "accel": "m/s^2", "mag": "deg", "flow": "m/s"}
MAX_DURATION = {"gps": 60.0, "gyro": 60.0, "accel": 30.0, "mag": 60.0, "flow": 30.0}
RATE_RANGE = {"drift": (0.2, 5.0), "ramp": (0.01, 1.0), "drift-flow": (0.2, 5.0)}  # m/s of GPS offset growth
STEP_RANGE = (0.1, 20.0)  # m per stair step (at most the magnitude)
PERIOD_RANGE = (0.5, 20.0)  # s between stair steps
FREQUENCY_RANGE = (0.05, 5.0)  # Hz, oscillatory attacks
HOLD_RANGE = (0.05, 5.0)  # s, how long a random bias is held before it is resampled
GYRO_AXES = ("roll", "pitch", "yaw")
ACCEL_AXES = ("x", "y", "z")
# the parameters each pattern uses besides sensor, pattern, magnitude, start and duration
PATTERN_PARAMS = {"drift": ("direction", "rate"), "ramp": ("direction", "rate"), "drift-flow": ("direction", "rate"),
                  "stair": ("direction", "step", "period"), "oscillatory": ("axis", "frequency"),
                  "random": ("hold", "seed")}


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
    ranges: str = "paper"  # which magnitude table validates it (``RANGES``): the paper's, or "extended"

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
        for k in PATTERN_PARAMS[self.pattern]:
            v = getattr(self, k)
            d[k] = list(v) if isinstance(v, tuple) else v
        if self.ranges != "paper":
            d["ranges"] = self.ranges
        return d


def _check_range(name: str, value: float, lo: float, hi: float, unit: str = "") -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ScenarioError(f"{name} {value:g}{unit} is outside [{lo:g}, {hi:g}]{unit}")


def validate(spec: AttackSpec) -> None:
    """Raise :class:`ScenarioError` unless every parameter lies in the paper's ranges (or the spec's
    declared ``ranges`` table)."""
    if spec.sensor not in SENSORS:
        raise ScenarioError(f"unknown sensor {spec.sensor!r}; expected one of {', '.join(SENSORS)}")
    if spec.pattern not in PATTERNS[spec.sensor]:
        raise ScenarioError(
            f"pattern {spec.pattern!r} is not defined for {spec.sensor}; "
            f"expected {', '.join(PATTERNS[spec.sensor])}"
        )
    if spec.ranges not in RANGES:
        raise ScenarioError(f"ranges must be one of {', '.join(RANGES)}, got {spec.ranges!r}")
    unit = " " + MAGNITUDE_UNIT[spec.sensor]
    hint = "" if spec.ranges == "extended" or spec.sensor != "gps" else ' (declare ranges = "extended" to go further)'
    try:
        _check_range(f"{spec.sensor} magnitude", spec.magnitude, *RANGES[spec.ranges][spec.sensor], unit)
    except ScenarioError as e:
        raise ScenarioError(f"{e}{hint}") from None
    _check_range("start", spec.start, 0.0, 1e6, " s")
    _check_range(f"{spec.sensor} duration", spec.duration, 0.0, MAX_DURATION[spec.sensor], " s")
    params = PATTERN_PARAMS[spec.pattern]
    if "direction" in params:
        d = spec.direction
        if len(d) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in d):
            raise ScenarioError(f"direction must be three finite numbers, got {d!r}")
        if math.hypot(*d) < 1e-6:
            raise ScenarioError("direction must not be the zero vector")
    if spec.pattern in RATE_RANGE:
        _check_range(f"{spec.pattern} rate", spec.rate, *RATE_RANGE[spec.pattern], " m/s")
    if "step" in params:
        _check_range("stair step", spec.step, *STEP_RANGE, " m")
        _check_range("stair period", spec.period, *PERIOD_RANGE, " s")
    if "axis" in params:
        axes = GYRO_AXES if spec.sensor == "gyro" else ACCEL_AXES
        if spec.axis not in axes:
            raise ScenarioError(f"{spec.sensor} axis {spec.axis!r} not in {', '.join(axes)}")
        _check_range("frequency", spec.frequency, *FREQUENCY_RANGE, " Hz")
    if "hold" in params:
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
                  max_duration: float | None = None, ranges: str = "paper") -> AttackSpec:
    """Draw a random attack of one family with every parameter inside the paper's ranges (the magnitude
    inside ``RANGES[ranges]``)."""
    sensor, pattern = FAMILIES[family]
    lo, hi = RANGES[ranges][sensor]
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
        if pattern in ("drift", "drift-flow"):
            params["rate"] = float(rng.uniform(0.5, 3.0))
        elif pattern == "ramp":
            params["rate"] = float(rng.uniform(0.05, 0.5))
        else:
            params["step"] = float(rng.uniform(0.5, 2.0))
            params["period"] = float(rng.uniform(2.0, 8.0))
    elif pattern == "oscillatory":
        # gyro: any of roll, pitch, yaw; accel: x or y only
        axes = GYRO_AXES if sensor == "gyro" else ACCEL_AXES[:2]
        params["axis"] = axes[int(rng.integers(0, len(axes)))]
        params["frequency"] = float(rng.uniform(0.1, 1.0))
    else:
        params["hold"] = float(rng.uniform(0.5, 2.0))
    return AttackSpec(sensor=sensor, pattern=pattern, ranges=ranges, **params)
