"""Attacks started over MAVLink: MAV_CMD_INJECT_FAILURE and the ATK_* parameters.

Both only add :class:`~simulator.attacks.AttackSpec` entries to the simulation's schedule (or
end them); the simulator applies them to the sensor readings, never to the truth.
"""

from __future__ import annotations

import math

from simulator.attacks import (
    ACCEL_AXES,
    GYRO_AXES,
    SENSORS,
    AttackSchedule,
    AttackSpec,
    ScenarioError,
    make_attack,
)

# MAVLink FAILURE_UNIT -> simulator sensor
FAILURE_UNITS = {0: "gyro", 1: "accel", 2: "mag", 4: "gps", 5: "flow"}
FAILURE_OK, FAILURE_OFF, FAILURE_STUCK, FAILURE_WRONG = 0, 1, 2, 4
SPOOFING_TYPES = (FAILURE_OFF, FAILURE_STUCK, FAILURE_WRONG)

# The attack a failure injection starts, per sensor (magnitudes inside the paper's ranges).
DEFAULT_ATTACKS: dict[str, dict] = {
    "gps": {"family": "gps", "magnitude": 10.0, "rate": 1.0, "direction": (1.0, 0.0, 0.0), "duration": 60.0},
    "gyro": {"family": "gyro", "magnitude": 10.0, "axis": "roll", "frequency": 0.5, "duration": 60.0},
    "accel": {"family": "accel", "magnitude": 1.0, "axis": "x", "frequency": 0.5, "duration": 30.0},
    "mag": {"family": "mag", "magnitude": 30.0, "hold": 1.0, "duration": 60.0},
    "flow": {"family": "flow", "magnitude": 0.3, "hold": 1.0, "duration": 30.0},
}

PATTERN_CODES = {1: "drift", 2: "ramp", 3: "stair", 4: "oscillatory", 5: "random"}
SENSOR_DEFAULT_PATTERN = {"gps": "drift", "gyro": "oscillatory", "accel": "oscillatory", "mag": "random",
                          "flow": "random"}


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
    from simulator.attacks import MAGNITUDE_UNIT

    return f"{spec.sensor} {spec.pattern} {spec.magnitude:g} {MAGNITUDE_UNIT[spec.sensor]} {spec.duration:g}s"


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


__all__ = ["AttackAnnouncer", "ScenarioError", "default_attack", "describe", "spec_from_params"]
