"""MCAP flight logs: write one file per flight, read it back even when it was cut short.

Every payload is JSON (message encoding ``json``, schema encoding ``jsonschema``) so a log
is greppable and opens in Foxglove without extra plugins. The daemon's own topics (``/armor/*``,
``/sim/ground_truth``) are defined, with their schemas, in :mod:`armor_mav.daemon.records`. Topics:

    /mavlink/rx/<NAME>, /mavlink/tx/<NAME>   every MAVLink message received / sent, decoded
    /armor/tick                              one record per control tick (O_t, action, latent ...)
    /armor/state, /armor/safety, /armor/alert  daemon phase changes, safety holds, attack alerts
    /armor/timesync                          clock offset to the autopilot
    /sim/ground_truth                        simulation truth (NED) when the SITL sends it
    /foxglove/pose, /foxglove/pose_true      foxglove.PoseInFrame in frame ``map`` (ENU)
    /foxglove/setpoint, /foxglove/goal       foxglove.PoseInFrame: the setpoint sent, the current goal
    /foxglove/tf                             foxglove.FrameTransform map -> base_link
    /foxglove/gps                            foxglove.LocationFix
    /foxglove/log                            foxglove.Log (STATUSTEXT both ways, alerts)

The writer flushes a finished chunk to disk about every ``flush_s`` seconds, so a crash
loses at most that much; :func:`read_flight` reads files with no summary (killed writers)
and stops cleanly at a torn tail.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from armor_mav.daemon.records import SCHEMAS as RECORD_SCHEMAS
from armor_mav.daemon.records import Record

# --------------------------------------------------------------------------- schemas
_NUM = {"type": "number"}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: _NUM for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: _NUM for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}

FOXGLOVE_SCHEMAS: dict[str, dict] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT},
    },
    "foxglove.LocationFix": {
        "title": "foxglove.LocationFix", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "latitude": _NUM,
                       "longitude": _NUM, "altitude": _NUM,
                       "position_covariance": {"type": "array", "items": _NUM, "minItems": 9, "maxItems": 9},
                       "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]}},
    },
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": _TIME, "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
                       "message": {"type": "string"}, "name": {"type": "string"},
                       "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}},
    },
}
FOXGLOVE_TOPICS = {
    "/foxglove/pose": "foxglove.PoseInFrame",
    "/foxglove/pose_true": "foxglove.PoseInFrame",
    "/foxglove/setpoint": "foxglove.PoseInFrame",
    "/foxglove/goal": "foxglove.PoseInFrame",
    "/foxglove/tf": "foxglove.FrameTransform",
    "/foxglove/gps": "foxglove.LocationFix",
    "/foxglove/log": "foxglove.Log",
}
# foxglove.Log levels
LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = 1, 2, 3, 4, 5


def _mavlink_schema(msg: Any) -> dict:
    """A JSON schema for one pymavlink message class, from its field list."""
    props: dict[str, dict] = {"mavpackettype": {"type": "string"}}
    types = dict(zip(msg.fieldnames, getattr(msg, "fieldtypes", []), strict=False))
    lengths = dict(zip(getattr(msg, "ordered_fieldnames", []), getattr(msg, "array_lengths", []), strict=False))
    for name in msg.fieldnames:
        t = types.get(name, "")
        if t == "char":
            props[name] = {"type": "string"}
        elif lengths.get(name, 0):
            props[name] = {"type": "array", "items": {"type": ["number", "null"]}}
        else:
            props[name] = {"type": ["number", "null"]}
    props["_src"] = {"type": "array", "items": {"type": "integer"}, "description": "[sysid, compid, seq]"}
    return {"title": f"mavlink.{msg.get_type()}", "type": "object", "properties": props}


def _clean(x: Any) -> Any:
    """JSON-safe copy: non-finite floats become null, bytes become lists, numpy becomes python."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (bytes, bytearray)):
        return list(x)
    if hasattr(x, "tolist"):
        return _clean(x.tolist())
    return x


def dumps(obj: Any) -> bytes:
    """Compact JSON; NaN/inf (not valid JSON) are written as null."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except (ValueError, TypeError):
        return json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False).encode()


def stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def quat_enu_flu(roll: float, pitch: float, yaw: float) -> dict:
    """Quaternion (x, y, z, w) of a body FLU frame in ENU, from NED/FRD Euler angles."""
    r, p, y = roll, -pitch, math.pi / 2 - yaw
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return {"w": cr * cp * cy + sr * sp * sy, "x": sr * cp * cy - cr * sp * sy,
            "y": cr * sp * cy + sr * cp * sy, "z": cr * cp * sy - sr * sp * cy}


def flight_filename(sysid: int, controller: str | None = None, t: float | None = None) -> str:
    """``pid-20261212T160000Z-sys1.mcap``: the controller that flew (``flight`` without one), UTC start time and
    the autopilot's system id."""
    who = re.sub(r"[^A-Za-z0-9_.-]+", "_", controller or "flight").strip("._") or "flight"
    return who + time.strftime("-%Y%m%dT%H%M%SZ", time.gmtime(time.time() if t is None else t)) + f"-sys{sysid}.mcap"


def new_flight_path(log_dir: str | Path, sysid: int, controller: str | None = None) -> Path:
    """A path for a new flight in ``log_dir`` that no file has yet (``-1``, ``-2`` ... appended if needed)."""
    name = flight_filename(sysid, controller)
    path, n = Path(log_dir) / name, 1
    while path.exists():
        path = Path(log_dir) / name.replace(".mcap", f"-{n}.mcap")
        n += 1
    return path


def mavlink_topic(direction: str, name: str) -> str:
    """``/mavlink/rx/NAME`` or ``/mavlink/tx/NAME``."""
    return f"/mavlink/{direction}/{name}"


# --------------------------------------------------------------------------- writer
class FlightLog:
    """Writes one flight; call :meth:`close` at the end (a crash still leaves a readable file)."""

    def __init__(self, path: str | Path, metadata: dict[str, Any] | None = None, flush_s: float = 1.0,
                 chunk_size: int = 256 * 1024) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "xb")  # never overwrite a flight
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="armor-mav flightlog")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.flush_s = flush_s
        self._last_flush = time.monotonic()
        self.messages = 0
        self.closed = False
        if metadata:
            self.metadata("flight", metadata)
        self.flush()

    # ----------------------------------------------------------- plumbing
    def _channel(self, topic: str, schema_name: str, schema: dict | None) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        sid = self._schemas.get(schema_name)
        if sid is None:
            data = json.dumps(schema or {"type": "object"}).encode()
            sid = self._w.register_schema(schema_name, "jsonschema", data)
            self._schemas[schema_name] = sid
        cid = self._w.register_channel(topic, "json", sid)
        self._channels[topic] = cid
        return cid

    def write(self, topic: str, payload: dict, t_ns: int | None = None, schema_name: str | None = None,
              schema: dict | None = None) -> None:
        """Log one JSON payload on ``topic`` (schema named after the topic unless given)."""
        if self.closed:
            return
        if schema_name is None:
            if topic in RECORD_SCHEMAS:
                schema_name, known = RECORD_SCHEMAS[topic]
            else:
                schema_name = FOXGLOVE_TOPICS.get(topic) or "armor" + topic.replace("/", ".")
                known = FOXGLOVE_SCHEMAS.get(schema_name)
            schema = schema or known
        cid = self._channel(topic, schema_name, schema)
        t = time.time_ns() if t_ns is None else t_ns
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time=t, data=dumps(payload), publish_time=t, sequence=seq)
        self.messages += 1
        self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Flush if ``flush_s`` has passed since the last flush; True if it did."""
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()
            return True
        return False

    @property
    def size_bytes(self) -> int:
        """Bytes written to the file so far (the open chunk not included)."""
        return self._f.tell()

    def flush(self) -> None:
        """Close the open chunk and push it to the OS (and the disk)."""
        if self.closed:
            return
        self._w.flush()
        try:
            os.fsync(self._f.fileno())
        except OSError:
            pass
        self._last_flush = time.monotonic()

    def metadata(self, name: str, values: dict[str, Any]) -> None:
        """MCAP metadata record; values are stored as strings (JSON for non-strings)."""
        if self.closed:
            return
        self._w.add_metadata(name, {k: v if isinstance(v, str) else dumps(v).decode() for k, v in values.items()})

    def close(self) -> None:
        if self.closed:
            return
        self._w.finish()
        self._f.close()
        self.closed = True

    def abandon(self) -> None:
        """Stop writing after a failed write: close the file as it is (no footer), ignoring further errors.
        The file reads back up to its last whole chunk (:func:`read_flight`, ``armor-mav log recover``)."""
        self.closed = True
        try:
            self._f.close()
        except OSError:
            pass

    # ----------------------------------------------------------- typed helpers
    def record(self, rec: Record, t_ns: int | None = None) -> None:
        """Log one of the daemon's typed records on its topic."""
        self.write(rec.TOPIC, rec.payload(), t_ns)

    def mavlink(self, direction: str, msg: Any, t_ns: int | None = None) -> None:
        """Log a pymavlink message decoded as JSON on /mavlink/{rx,tx}/NAME."""
        name = msg.get_type()
        d = msg.to_dict()
        try:
            d["_src"] = [msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()]
        except (AttributeError, TypeError):
            pass
        topic = mavlink_topic(direction, name)
        schema = None if topic in self._channels else _mavlink_schema(msg) if hasattr(msg, "fieldnames") else None
        self.write(topic, d, t_ns, schema_name=f"mavlink.{name}", schema=schema)

    def bad_data(self, data: bytes, reason: str, t_ns: int | None = None) -> None:
        self.write("/mavlink/rx/BAD_DATA", {"reason": reason, "len": len(data), "hex": bytes(data[:64]).hex()}, t_ns)

    def text(self, message: str, level: int = LOG_INFO, name: str = "armor", t_ns: int | None = None) -> None:
        t = time.time_ns() if t_ns is None else t_ns
        self.write("/foxglove/log", {"timestamp": stamp(t), "level": level, "message": message, "name": name,
                                     "file": "", "line": 0}, t)

    def pose(self, pos_ned, euler, t_ns: int | None = None, truth: bool = False, topic: str | None = None) -> None:
        """A pose in Foxglove's ENU ``map`` frame; the vehicle's estimated pose (the default topic) also
        goes out as the map -> base_link transform."""
        t = time.time_ns() if t_ns is None else t_ns
        n, e, d = (float(v) for v in pos_ned)
        q = quat_enu_flu(*(float(v) for v in euler))
        p = {"x": e, "y": n, "z": -d}
        topic = topic or ("/foxglove/pose_true" if truth else "/foxglove/pose")
        self.write(topic, {"timestamp": stamp(t), "frame_id": "map", "pose": {"position": p, "orientation": q}}, t)
        if topic == "/foxglove/pose":
            self.write("/foxglove/tf", {"timestamp": stamp(t), "parent_frame_id": "map", "child_frame_id": "base_link",
                                        "translation": p, "rotation": q}, t)

    def location(self, lat_deg: float, lon_deg: float, alt_m: float, t_ns: int | None = None) -> None:
        t = time.time_ns() if t_ns is None else t_ns
        self.write("/foxglove/gps", {"timestamp": stamp(t), "frame_id": "gps", "latitude": lat_deg,
                                     "longitude": lon_deg, "altitude": alt_m,
                                     "position_covariance": [0.0] * 9, "position_covariance_type": 0}, t)


# --------------------------------------------------------------------------- reader
@dataclass
class LoggedMessage:
    topic: str
    log_time: int  # ns
    data: dict


@dataclass
class FlightData:
    """What :func:`read_flight` recovered from one file."""

    path: Path
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: list[LoggedMessage] = field(default_factory=list)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    complete: bool = False  # True when the file ended with a footer (writer closed it)
    error: str | None = None  # why reading stopped early, for a torn file

    def topics(self) -> set[str]:
        return {m.topic for m in self.messages}

    def on(self, topic: str) -> list[LoggedMessage]:
        return [m for m in self.messages if m.topic == topic]


def _meta_value(v: str) -> Any:
    try:
        return json.loads(v)
    except ValueError:
        return v


def iter_records(path: str | Path) -> Iterator[Any]:
    """MCAP records in file order, read linearly (works without summary or footer)."""
    with open(path, "rb") as f:
        yield from StreamReader(f, record_size_limit=256 * 2**20).records


def read_flight(path: str | Path, topics: set[str] | None = None) -> FlightData:
    """Read a flight log; a file cut short by a crash yields everything up to the last whole chunk.

    With ``topics``, only messages on those topics are decoded and kept (long flights stay small).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such flight log: {path}")
    fd = FlightData(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        for rec in iter_records(path):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                if rec.schema_id in schemas:
                    fd.schemas[rec.topic] = schemas[rec.schema_id].name
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None or (topics is not None and ch.topic not in topics):
                    continue
                try:
                    data = json.loads(rec.data)
                except ValueError:
                    continue
                fd.messages.append(LoggedMessage(ch.topic, rec.log_time, data))
            elif isinstance(rec, Metadata):
                fd.metadata[rec.name] = {k: _meta_value(v) for k, v in rec.metadata.items()}
        fd.complete = True
    except (McapError, struct.error, EOFError, ValueError, OSError) as e:
        fd.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
    if not fd.messages and not fd.metadata and fd.error:
        raise ValueError(f"{path} is not a readable MCAP flight log ({fd.error})")
    fd.messages.sort(key=lambda m: m.log_time)
    return fd
