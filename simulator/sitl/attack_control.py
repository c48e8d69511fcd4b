"""Attacks started over MAVLink: MAV_CMD_INJECT_FAILURE and the ATK_* parameters, and their announcements.

Both only add :class:`~simulator.attacks.AttackSpec` entries to the simulation's schedule (or
end them); the simulator applies them to the sensor readings, never to the truth.
:class:`AttackControl` keeps the bookkeeping of one run: the seed of the next attack, the attack
ATK_ENABLE started, and which attacks have been announced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from simulator.attacks import (
    ACCEL_AXES,
    FAMILIES,
    GYRO_AXES,
    MAGNITUDE_UNIT,
    SENSORS,
    AttackSchedule,
    AttackSpec,
    ScenarioError,
    make_attack,
)
from simulator.sitl.params import ParamTable
from simulator.world import Simulation

# MAVLink FAILURE_UNIT -> simulator sensor
FAILURE_UNITS = {
    mavlink.FAILURE_UNIT_SENSOR_GYRO: "gyro", mavlink.FAILURE_UNIT_SENSOR_ACCEL: "accel",
    mavlink.FAILURE_UNIT_SENSOR_MAG: "mag", mavlink.FAILURE_UNIT_SENSOR_GPS: "gps",
    mavlink.FAILURE_UNIT_SENSOR_OPTICAL_FLOW: "flow",
}
FAILURE_OK = mavlink.FAILURE_TYPE_OK
SPOOFING_TYPES = (mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_STUCK, mavlink.FAILURE_TYPE_WRONG)

# The attack a failure injection starts, per sensor (magnitudes inside the paper's ranges).
DEFAULT_ATTACKS: dict[str, dict] = {
    "gps": {"family": "gps", "magnitude": 10.0, "rate": 1.0, "direction": (1.0, 0.0, 0.0), "duration": 60.0},
    "gyro": {"family": "gyro", "magnitude": 10.0, "axis": "roll", "frequency": 0.5, "duration": 60.0},
    "accel": {"family": "accel", "magnitude": 1.0, "axis": "x", "frequency": 0.5, "duration": 30.0},
    "mag": {"family": "mag", "magnitude": 30.0, "hold": 1.0, "duration": 60.0},
    "flow": {"family": "flow", "magnitude": 0.3, "hold": 1.0, "duration": 30.0},
}

PATTERN_CODES = {1: "drift", 2: "ramp", 3: "stair", 4: "oscillatory", 5: "random"}  # ATK_PATTERN
# the pattern of each sensor's own family ("gps" -> drift, ...)
SENSOR_DEFAULT_PATTERN = {sensor: FAMILIES[sensor][1] for sensor in SENSORS}


def default_attack(sensor: str, start: float, seed: int = 0) -> AttackSpec:
    params = dict(DEFAULT_ATTACKS[sensor])
    family = params.pop("family")
    if family in ("mag", "flow"):
        params["seed"] = seed
    return make_attack(family, start=start, **params)


def spec_from_params(values: dict[str, float], start: float, seed: int = 0) -> AttackSpec:
    """Build the attack the ATK_* parameters describe; raises ScenarioError if it is invalid."""
    sensor = SENSORS[int(values["ATK_SENSOR"])]
    code = int(values["ATK_PATTERN"])
    pattern = SENSOR_DEFAULT_PATTERN[sensor] if code == 0 else PATTERN_CODES[code]
    axis_i = int(values["ATK_AXIS"])
    heading = math.radians(values["ATK_DIR"])
    kw: dict = {
        "sensor": sensor, "pattern": pattern, "magnitude": values["ATK_MAG"], "start": start,
        "duration": values["ATK_DUR"], "frequency": values["ATK_FREQ"], "rate": values["ATK_RATE"],
        "step": values["ATK_STEP"], "period": values["ATK_PERIOD"], "hold": values["ATK_HOLD"], "seed": seed,
        "direction": (math.cos(heading), math.sin(heading), 0.0),
    }
    if sensor == "gyro":
        kw["axis"] = GYRO_AXES[axis_i]
    elif sensor == "accel":
        kw["axis"] = ACCEL_AXES[axis_i]
    return AttackSpec(**kw)


def describe(spec: AttackSpec) -> str:
    return f"{spec.sensor} {spec.pattern} {spec.magnitude:g} {MAGNITUDE_UNIT[spec.sensor]} {spec.duration:g}s"


def failure_supported(unit: int, ftype: int) -> bool:
    """Whether MAV_CMD_INJECT_FAILURE with this unit and type is emulated."""
    return unit in FAILURE_UNITS and (ftype == FAILURE_OK or ftype in SPOOFING_TYPES)


class AttackAnnouncer:
    """Tracks which scheduled attacks are active and reports starts and ends."""

    def __init__(self) -> None:
        self._active: dict[int, AttackSpec] = {}

    def update(self, schedule: AttackSchedule, t: float | None) -> list[tuple[str, AttackSpec]]:
        """[("start"|"end", spec), ...] since the last call; ``t`` on the schedule's clock."""
        now = {} if t is None else {id(s): s for s in schedule.active_at(t)}
        out = [("start", s) for i, s in now.items() if i not in self._active]
        out += [("end", s) for i, s in self._active.items() if i not in now]
        self._active = now
        return out


@dataclass(frozen=True)
class AttackEvent:
    """An attack started or ended; ``text`` is its STATUSTEXT (WARNING)."""

    kind: str  # "start" or "end"
    spec: AttackSpec
    ended_param_attack: bool = False  # the ATK_ENABLE attack ended: ATK_ENABLE now reads 0 again

    @property
    def text(self) -> str:
        if self.kind == "start":
            return f"ATTACK START {describe(self.spec)}"
        return f"ATTACK END {self.spec.sensor} {self.spec.pattern}"


class AttackControl:
    """The attack bookkeeping of one SITL run, over its simulation's schedule and its ATK_* parameters."""

    def __init__(self, sim: Simulation, params: ParamTable, seed: int) -> None:
        self._sim = sim
        self._params = params
        self.seed = seed * 1000 + 1  # incremented before each attack this module starts
        self.param_attack: AttackSpec | None = None  # the spec ATK_ENABLE started
        self.quiet: set[int] = set()  # ids of specs not announced (ArduPilot's SIM_* glitch, set many times a second)
        self._announcer = AttackAnnouncer()

    def now(self) -> float:
        """Now on the schedule's clock (0 until it starts, e.g. before arming with reference "arming")."""
        t = self._sim.attack_time()
        return 0.0 if t is None else max(0.0, t)

    def inject_failure(self, unit: int, ftype: int) -> AttackSpec | None:
        """MAV_CMD_INJECT_FAILURE (see :func:`failure_supported`): end the sensor's attacks, then start the
        default spoof unless ``ftype`` is OK. Returns the attack started."""
        sensor = FAILURE_UNITS[unit]
        now = self.now()
        self._sim.schedule.stop(sensor, now)
        if ftype == FAILURE_OK:
            return None
        self.seed += 1
        spec = default_attack(sensor, now, self.seed)
        self._sim.schedule.add(spec)
        return spec

    def set_enable(self, value: float) -> str | None:
        """ATK_ENABLE changed to ``value``: 1 starts the attack the ATK_* parameters describe (replacing the
        previous one), 0 stops it. None on success, else why it was refused."""
        sched = self._sim.schedule
        now = self.now()
        if value == 1:
            self.seed += 1
            try:
                spec = spec_from_params(self._params.values, now, self.seed)
            except ScenarioError as e:
                return f"ATK_ENABLE refused: {e}"
            if self.param_attack is not None:
                sched.stop(self.param_attack.sensor, now)
            sched.add(spec)
            self.param_attack = spec
        elif self.param_attack is not None:
            sched.stop(self.param_attack.sensor, now)
        return None

    def events(self) -> list[AttackEvent]:
        """Attack starts and ends since the last call. When the ATK_ENABLE attack ends, ATK_ENABLE is set
        back to 0 here and the event says so (the caller reports the parameter)."""
        out = []
        for kind, spec in self._announcer.update(self._sim.schedule, self._sim.attack_time()):
            if id(spec) in self.quiet:
                continue
            ended = kind == "end" and spec is self.param_attack
            if ended:
                self.param_attack = None
                self._params.put("ATK_ENABLE", 0.0)
            out.append(AttackEvent(kind, spec, ended))
        return out


__all__ = ["AttackAnnouncer", "AttackControl", "AttackEvent", "ScenarioError", "default_attack", "describe",
           "failure_supported", "spec_from_params"]
