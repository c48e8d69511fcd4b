"""The daemon's own flight-log topics, each defined once: its fields, its JSON schema, its topic name.

The writer (:mod:`armor_mav.flightlog`) registers :meth:`Record.schema` for each topic and logs
:meth:`Record.payload`; replay (:mod:`armor_mav.replay`) reads payloads back with
:meth:`Record.from_payload`. Field names are the log format: renaming one breaks old logs.
Non-finite floats are written as null (JSON has no NaN), so every number field may be null.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar


def _doc(text: str, **kw: Any) -> Any:
    """A dataclass field whose one-line description goes into the JSON schema."""
    return field(metadata={"doc": text}, **kw)


def _json_type(tp: Any) -> dict:
    """JSON schema of one field's type annotation."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        sub = _json_type(inner[0]) if len(inner) == 1 else {}
        t = sub.get("type", [])
        return {**sub, "type": sorted({*([t] if isinstance(t, str) else t), "null"})}
    if origin is list:
        return {"type": "array", "items": _json_type(args[0]) if args else {}}
    if origin is dict or tp is dict:
        return {"type": "object"}
    return {bool: {"type": "boolean"}, int: {"type": "integer"}, float: {"type": ["null", "number"]},
            str: {"type": "string"}}.get(tp, {})


class Record:
    """Base of the typed log records: ``TOPIC`` and the dataclass fields say what is written where."""

    TOPIC: ClassVar[str]
    OPTIONAL: ClassVar[tuple[str, ...]] = ()  # fields left out of the payload when None
    _names: ClassVar[tuple[str, ...]]

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The payload's field names, in order."""
        if "_names" not in cls.__dict__:
            cls._names = tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]
        return cls._names

    def payload(self) -> dict[str, Any]:
        """The JSON-ready dict written to the log."""
        return {k: v for k in self.names() if (v := getattr(self, k)) is not None or k not in self.OPTIONAL}

    @classmethod
    def from_payload(cls, data: dict[str, Any]) -> Record:
        """A record from a logged payload; fields the payload lacks (older or partial logs) read as None."""
        return cls(**{k: data.get(k) for k in cls.names()})

    @classmethod
    def schema_name(cls) -> str:
        return "armor" + cls.TOPIC.replace("/", ".")

    @classmethod
    def schema(cls) -> dict[str, Any]:
        """The topic's JSON schema, from the field types and their descriptions."""
        hints = typing.get_type_hints(cls)
        props, required = {}, []
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            props[f.name] = {**_json_type(hints[f.name]), "description": f.metadata.get("doc", "")}
            if f.name not in cls.OPTIONAL:
                required.append(f.name)
        return {"title": cls.schema_name(), "type": "object", "properties": props, "required": required}


@dataclass
class TickRecord(Record):
    """One control tick: what the controller saw and did, and what went to the autopilot."""

    TOPIC: ClassVar[str] = "/armor/tick"
    # controller info logged as extra top-level keys (see plain_info); any other key is allowed too
    INFO_SCHEMA: ClassVar[dict[str, dict]] = {
        "mu": {"type": "array", "items": {"type": ["null", "number"]}, "description": "latent mean"},
        "sigma": {"type": "array", "items": {"type": ["null", "number"]}, "description": "latent std deviations"},
        "recon": {"type": "array", "items": {"type": ["null", "number"]}, "description": "student reconstruction"},
        "attack_probs": {"type": "array", "items": {"type": ["null", "number"]},
                         "description": "attack probabilities in ATTACK_CLASSES order"},
        "risk": {"type": ["null", "number"], "description": "HRP safety critic's risk"},
        "recovering": {"type": "boolean", "description": "HRP holding on the autopilot"},
        "offset": {"type": "array", "items": {"type": ["null", "number"]},
                   "description": "pid-ekf's estimated GPS offset, local NED (m)"},
        "cusum": {"type": ["null", "number"], "description": "pid-ekf's CUSUM of the velocity residual (m)"},
        # not controller info, but logged beside it (a key older logs lack): the daemon's E_t
        "evidence": {"type": "array", "items": {"type": ["null", "number"]},
                     "description": "E_t, the sensor evidence, in observation.EVIDENCE_FIELDS order"},
    }

    tick: int = _doc("1-based count of control ticks")
    t_boot: float = _doc("autopilot time of the LOCAL_POSITION_NED (s)")
    wp: int = _doc("index of the current waypoint")
    goal: list[float] = _doc("current goal, local NED (m)")
    pos: list[float] = _doc("estimated position, local NED (m)")
    obs: list[float] = _doc("O_t, the controller's whole input")
    reset: bool = _doc("the controller was reset before this tick")
    action: list[float] = _doc("the controller's action a_t")
    setpoint: list[float] = _doc("the setpoint the action asks for, local NED (m)")
    sent: list[float] = _doc("the setpoint sent after the safety layer, local NED (m)")
    ok: bool = _doc("the safety layer accepted the setpoint")
    reason: str = _doc("why it did not (empty when ok)")
    compute_us: float = _doc("controller compute time (us)")
    latency_us: float = _doc("telemetry read -> setpoint sent (us)")
    alerts_active: list[str] = _doc("attack alerts active after this tick")
    info: dict[str, Any] = _doc("controller info, written as top-level keys", default_factory=dict)

    def payload(self) -> dict[str, Any]:
        d = {"tick": self.tick, "t_boot": self.t_boot, "wp": self.wp, "goal": self.goal, "pos": self.pos,
             "obs": self.obs, "reset": self.reset, "action": self.action, "setpoint": self.setpoint,
             "sent": self.sent, "ok": self.ok, "reason": self.reason, "compute_us": self.compute_us,
             "latency_us": self.latency_us, "alerts_active": self.alerts_active}
        d.update(self.info)
        return d

    @classmethod
    def from_payload(cls, data: dict[str, Any]) -> TickRecord:
        names = cls.names()
        return cls(**{k: data.get(k) for k in names if k != "info"},
                   info={k: v for k, v in data.items() if k not in names})

    @classmethod
    def schema(cls) -> dict[str, Any]:
        s = super().schema()
        del s["properties"]["info"]
        s["required"].remove("info")
        s["properties"].update(cls.INFO_SCHEMA)
        s["additionalProperties"] = True
        return s


@dataclass
class StateRecord(Record):
    """A phase change of the daemon."""

    TOPIC: ClassVar[str] = "/armor/state"
    phase: str = _doc("the new phase (discover, setup, takeoff, prestream, active, handback, done, yielded)")
    reason: str = _doc("why, in words (may be empty)")
    mode: str = _doc("the autopilot's flight mode at the time")
    armed: bool = _doc("the vehicle was armed")
    waypoint: int = _doc("index of the current waypoint")


@dataclass
class SafetyRecord(Record):
    """A safety hold: the safety layer refused a setpoint, or the guard thread covered a late controller."""

    TOPIC: ClassVar[str] = "/armor/safety"
    OPTIONAL: ClassVar[tuple[str, ...]] = ("hold", "holds")
    reason: str = _doc("why the vehicle was held")
    hold: list[float] | None = _doc("the hold setpoint sent instead, local NED (m)", default=None)
    holds: int | None = _doc("hold setpoints the guard thread sent since its last report", default=None)


@dataclass
class AlertRecord(Record):
    """An attack alert raised or cleared."""

    TOPIC: ClassVar[str] = "/armor/alert"
    t: float = _doc("seconds since the detector's first tick")
    t_boot: float = _doc("autopilot time (s)")
    kind: str = _doc("attack class (ATTACK_CLASSES) or 'uncertainty'")
    event: str = _doc("'suspected' or 'cleared'")
    p: float = _doc("probability (or sigma ratio for 'uncertainty')")
    sigma_ratio: float | None = _doc("mean latent sigma over its start-of-flight median")
    text: str = _doc("the STATUSTEXT sent")


@dataclass
class TimesyncRecord(Record):
    """A TIMESYNC round trip with the autopilot."""

    TOPIC: ClassVar[str] = "/armor/timesync"
    rtt_ms: float = _doc("round-trip time (ms)")
    offset_ms: float = _doc("autopilot clock minus ours (ms)")


@dataclass
class GroundTruthRecord(Record):
    """Simulation truth the SITL sends the companion (HIL_STATE_QUATERNION or SIM_STATE), decoded to NED."""

    TOPIC: ClassVar[str] = "/sim/ground_truth"
    source: str = _doc("the MAVLink message it came from")
    pos: list[float] = _doc("true position, local NED (m)")
    vel: list[float] = _doc("true velocity, NED (m/s)")
    euler: list[float] = _doc("true roll, pitch, yaw (rad)")
    lat: float = _doc("latitude (deg)")
    lon: float = _doc("longitude (deg)")
    alt: float = _doc("altitude AMSL (m)")


RECORDS: tuple[type[Record], ...] = (TickRecord, StateRecord, SafetyRecord, AlertRecord, TimesyncRecord,
                                     GroundTruthRecord)
BY_TOPIC: dict[str, type[Record]] = {r.TOPIC: r for r in RECORDS}
# topic -> (schema name, JSON schema)
SCHEMAS: dict[str, tuple[str, dict]] = {r.TOPIC: (r.schema_name(), r.schema()) for r in RECORDS}
