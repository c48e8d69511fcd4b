"""Sensor attacks at run time: the schedule, the biases it gives, scenario files.

An :class:`AttackSchedule` holds several :class:`AttackSpec` (the attack table,
``simulator.attack_table``) and, at any time, gives the bias each sensor receives
(:class:`RawAttack`, as plain floats; :class:`AttackState` is its numpy form).
:func:`apply_attack` adds those biases to the sensor readings, never to the truth.
Times are seconds relative to the schedule's reference (episode start, or arming in
the SITL). Where attacks act: docs/design.md, "Where attacks act".
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from simulator.attack_table import (
    ACCEL_AXES,
    EVALUATION_ONLY,
    FAMILIES,
    GYRO_AXES,
    MAGNITUDE_RANGE,
    MAGNITUDE_UNIT,
    MAX_DURATION,
    PATTERNS,
    SENSORS,
    AttackSpec,
    ScenarioError,
    make_attack,
    sample_attack,
    validate,
)
from simulator.sensors import RawReadings

__all__ = [
    "ACCEL_AXES", "EVALUATION_ONLY", "FAMILIES", "GYRO_AXES", "MAGNITUDE_RANGE", "MAGNITUDE_UNIT", "MAX_DURATION",
    "PATTERNS",
    "SENSORS", "AttackSchedule", "AttackSpec", "AttackState", "RawAttack", "ScenarioError", "apply_attack",
    "load_scenario", "make_attack", "sample_attack", "schedule_from_dict", "validate",
]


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


_DRIFT, _RAMP, _DRIFT_FLOW, _STAIR, _GYRO, _ACCEL, _MAG, _FLOW = range(8)  # evaluate's pattern codes (GPS first)


def _add_at(v: tuple[float, float, float], i: int, x: float) -> tuple[float, float, float]:
    return (v[0] + x, v[1], v[2]) if i == 0 else ((v[0], v[1] + x, v[2]) if i == 1 else (v[0], v[1], v[2] + x))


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

    def evaluate(self, t: float) -> RawAttack:
        """The combined biases at time ``t`` (``active`` is empty while no attack is active)."""
        st = None
        names: list[str] = []
        flow_follows = False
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
                    if code == _DRIFT_FLOW:  # the flow moves with the spoof (body axes taken as NED: yaw 0)
                        st.flow = (st.flow[0] + s.rate * ux, st.flow[1] + s.rate * uy)
                flow_follows = flow_follows or code == _DRIFT_FLOW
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
        if st is None:
            return RawAttack()
        if flow_follows and "flow" not in names:
            names.append("flow")
        st.active = tuple(names)
        st.elapsed = t - first
        st.remaining = last - t
        return st

    def _compiled(self) -> list[tuple]:
        """Per-spec constants for :meth:`evaluate`, ordered by sensor (rebuilt when ``specs`` changes)."""
        specs = self.specs
        if specs != self._plan_specs:  # (list == checks identity first: cheap)
            plan = []
            for s in specs:
                if s.sensor == "gps":
                    dx, dy, dz = s.direction
                    n = math.sqrt(dx * dx + dy * dy + dz * dz)
                    code = {"drift": _DRIFT, "ramp": _RAMP, "drift-flow": _DRIFT_FLOW, "stair": _STAIR}[s.pattern]
                    k = (dx / n, dy / n, dz / n)
                elif s.sensor == "gyro":  # gyro and mag magnitudes are in degrees (MAGNITUDE_UNIT)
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


def apply_attack(clean: RawReadings, st: RawAttack) -> RawReadings:
    """The readings the estimator receives: ``clean`` plus the biases of ``st``.

    ``clean`` itself when nothing is active, otherwise a copy (``clean`` is not changed)."""
    if not st.active:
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

    A top-level ``ranges = "extended"`` lets every attack use the extended research magnitudes
    (``simulator.attack_table.RANGES``); without it the paper's table applies.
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
    allowed_top = {"reference", "attack", "name", "description", "ranges"}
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
        if "ranges" in data:
            a.setdefault("ranges", data["ranges"])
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
