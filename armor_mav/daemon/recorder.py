"""What the daemon writes to its flight log: one place between the daemon's parts and :class:`FlightLog`.

Every method does nothing until :meth:`FlightRecorder.open` (logging is off with ``--log-dir ''``).
Logging never ends a flight: the first OSError (disk full, permission, I/O error) stops logging for
good, is reported once through ``on_failure``, and is kept in :attr:`FlightRecorder.failure`.
With ``max_bytes``, a log that reaches that size is closed properly and the flight continues in
``NAME-part2.mcap``, ``NAME-part3.mcap`` ... (each part carries the flight's metadata).

With the flight's config naming a ``tlog`` (``connect --tlog FILE``), every MAVLink frame received and sent
(the guard thread's holds excepted: they are not logged anywhere) also goes to that file in the standard
telemetry-log format ground stations and MAVProxy read: an 8-byte big-endian UNIX time in microseconds,
then the raw frame (:class:`TlogWriter`).
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon.records import GroundTruthRecord, Record
from armor_mav.daemon.tick import Decision, TickOutcome
from armor_mav.flightlog import LOG_INFO, LOG_WARNING, FlightLog, new_flight_path

MAX_BAD_DATA_LOGGED = 1000
TLOG_FLUSH_S = 1.0  # the tlog is pushed to the OS this often
GOAL_POSE_EVERY = 30  # ticks between goal poses
_LEVEL_ZERO = (0.0, 0.0, 0.0)


class TlogWriter:
    """A MAVLink telemetry log: each frame preceded by its time, 8 bytes big-endian UNIX microseconds."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f = open(self.path, "xb")  # never overwrite a log
        self._lock = threading.Lock()
        self.frames = 0

    def write(self, frame: bytes, t_ns: int) -> None:
        with self._lock:
            self._f.write(struct.pack(">Q", t_ns // 1000) + frame)
            self.frames += 1

    def flush(self) -> None:
        with self._lock:
            self._f.flush()

    def close(self) -> None:
        with self._lock:
            self._f.close()


class FlightRecorder:
    def __init__(self, say: Callable[[str], None], max_bytes: int | None = None) -> None:
        self.log: FlightLog | None = None
        self._say = say
        self._bad_logged = 0
        self.max_bytes = max_bytes
        self.paths: list[Path] = []  # every file of this flight, in order
        self.failure: str | None = None  # why logging stopped, once it has
        self.on_failure: Callable[[], None] | None = None  # called once, when logging stops
        self._metadata: dict[str, Any] = {}
        self.tlog: TlogWriter | None = None
        self._tlog_flushed = 0.0

    def open(self, log_dir: str | Path, sysid: int, metadata: dict[str, Any]) -> FlightLog | None:
        """Start the flight's log; None (and logging stopped) if it cannot be created."""
        self._metadata = metadata
        tlog = (metadata.get("config") or {}).get("tlog")
        if tlog and self.tlog is None:
            try:
                self.tlog = TlogWriter(tlog)
            except OSError as e:
                self._say(f"tlog not written: {tlog}: {e.strerror or e}")
        try:
            self.log = FlightLog(new_flight_path(log_dir, sysid, metadata.get("controller")), metadata)
        except OSError as e:
            self._fail(e, Path(log_dir))
            return None
        self.paths.append(self.log.path)
        return self.log

    def _fail(self, e: OSError, where: Path | None = None) -> None:
        """Stop logging for good after an OSError; tell ``on_failure`` once."""
        log, self.log = self.log, None
        if self.failure is not None:
            return
        where = log.path if log is not None else where
        self.failure = f"{where}: {e.strerror or e}" if where else str(e.strerror or e)
        self._say(f"logging stopped: {self.failure}")
        if log is not None:
            log.abandon()
        if self.on_failure is not None:
            self.on_failure()

    def _rotate(self) -> None:
        """Close the full log (footer, summary) and go on in the next part."""
        log = self.log
        assert log is not None
        part = len(self.paths) + 1
        first = self.paths[0]
        nxt = first.with_name(f"{first.stem}-part{part}{first.suffix}")
        size = log.size_bytes
        log.metadata("continued", {"next": nxt.name, "part": part - 1})
        log.close()
        self.log = FlightLog(nxt, {**self._metadata, "part": part, "previous": log.path.name}, log.flush_s)
        self.paths.append(nxt)
        self._say(f"log reached {size / 1e6:.1f} MB: continuing in {nxt}")

    def _tlog(self, msg: Any, t_ns: int) -> None:
        """One frame to the tlog; an OSError stops the tlog (not the flight log)."""
        buf = msg.get_msgbuf() if self.tlog is not None and hasattr(msg, "get_msgbuf") else None
        if not buf:
            return
        try:
            self.tlog.write(bytes(buf), t_ns)
        except (OSError, ValueError) as e:
            self._say(f"tlog stopped: {self.tlog.path}: {e}")
            self.tlog = None

    def maybe_flush(self) -> None:
        if self.tlog is not None and time.monotonic() - self._tlog_flushed >= TLOG_FLUSH_S:
            self._tlog_flushed = time.monotonic()
            try:
                self.tlog.flush()
            except (OSError, ValueError):
                pass
        if self.log:
            try:
                self.log.maybe_flush()
                if self.max_bytes and self.log.size_bytes >= self.max_bytes:
                    self._rotate()
            except OSError as e:
                self._fail(e)

    def record(self, rec: Record) -> None:
        if self.log:
            try:
                self.log.record(rec)
            except OSError as e:
                self._fail(e)

    def sent(self, msg: Any) -> None:
        self._tlog(msg, time.time_ns())
        if self.log:
            try:
                self.log.mavlink("tx", msg)
            except OSError as e:
                self._fail(e)

    def text(self, text: str, level: int) -> None:
        """A line of our own on /foxglove/log."""
        if self.log:
            try:
                self.log.text(text, level)
            except OSError as e:
                self._fail(e)

    def received(self, msgs: list[Any]) -> None:
        """Log received messages, each stamped with the time its bytes were read, not the time it is logged."""
        wall, perf = time.time_ns(), time.perf_counter()
        if self.tlog is not None:
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    self._tlog(m, wall - int((perf - getattr(m, "_armor_rx", perf)) * 1e9))
        if not self.log:
            return
        for m in msgs:
            if m.get_type() != "BAD_DATA" and self.log:
                try:
                    self.log.mavlink("rx", m, wall - int((perf - getattr(m, "_armor_rx", perf)) * 1e9))
                except OSError as e:
                    self._fail(e)
                except Exception as e:
                    self._say(f"log error ignored: {e}")

    def bad_data(self, m: Any) -> None:
        if self.log and self._bad_logged < MAX_BAD_DATA_LOGGED:
            self._bad_logged += 1
            data = getattr(m, "data", b"")
            try:
                self.log.bad_data(bytes(data) if not isinstance(data, bytes) else data, str(getattr(m, "reason", "")))
            except OSError as e:
                self._fail(e)

    def truth(self, rec: GroundTruthRecord) -> None:
        if self.log:
            try:
                self.log.record(rec)
                self.log.pose(rec.pos, rec.euler, truth=True)
            except OSError as e:
                self._fail(e)

    def location(self, m: Any) -> None:
        """GLOBAL_POSITION_INT as a Foxglove location fix."""
        if self.log:
            try:
                self.log.location(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3)
            except OSError as e:
                self._fail(e)

    def autopilot_text(self, text: str, severity: int) -> None:
        if self.log:
            try:
                self.log.text(text, LOG_WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else LOG_INFO,
                              name="autopilot")
            except OSError as e:
                self._fail(e)

    def tick(self, d: Decision, out: TickOutcome, att: Any) -> None:
        """A tick's safety and alert records, its tick record, and the Foxglove poses."""
        log = self.log
        if not log:
            return
        try:
            for rec in out.records:
                log.record(rec)
            log.record(out.record)
            if att is not None:
                log.pose(d.pos, (att.roll, att.pitch, att.yaw))
            log.pose(d.verdict.setpoint, _LEVEL_ZERO, topic="/foxglove/setpoint")
            if d.reset or out.record.tick % GOAL_POSE_EVERY == 0:
                log.pose(d.goal, _LEVEL_ZERO, topic="/foxglove/goal")
        except OSError as e:
            self._fail(e)

    def close(self, result: dict[str, Any]) -> None:
        if self.tlog is not None:
            try:
                self.tlog.close()
            except OSError as e:
                self._say(f"tlog not closed cleanly: {e}")
            self.tlog = None
        if self.log:
            try:
                self.log.metadata("result", result)
                self.log.close()
            except OSError as e:
                self._fail(e)
