"""What the daemon writes to its flight log: one place between the daemon's parts and :class:`FlightLog`.

Every method does nothing until :meth:`FlightRecorder.open` (logging is off with ``--log-dir ''``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon.records import GroundTruthRecord, Record
from armor_mav.daemon.tick import Decision, TickOutcome
from armor_mav.flightlog import LOG_INFO, LOG_WARNING, FlightLog, new_flight_path

MAX_BAD_DATA_LOGGED = 1000
GOAL_POSE_EVERY = 30  # ticks between goal poses
_LEVEL_ZERO = (0.0, 0.0, 0.0)


class FlightRecorder:
    def __init__(self, say: Callable[[str], None]) -> None:
        self.log: FlightLog | None = None
        self._say = say
        self._bad_logged = 0

    def open(self, log_dir: str | Path, sysid: int, metadata: dict[str, Any]) -> FlightLog:
        self.log = FlightLog(new_flight_path(log_dir, sysid), metadata)
        return self.log

    def maybe_flush(self) -> None:
        if self.log:
            self.log.maybe_flush()

    def record(self, rec: Record) -> None:
        if self.log:
            self.log.record(rec)

    def sent(self, msg: Any) -> None:
        if self.log:
            self.log.mavlink("tx", msg)

    def text(self, text: str, level: int) -> None:
        """A line of our own on /foxglove/log."""
        if self.log:
            self.log.text(text, level)

    def received(self, msgs: list[Any]) -> None:
        """Log received messages, each stamped with the time its bytes were read, not the time it is logged."""
        if not self.log:
            return
        wall, perf = time.time_ns(), time.perf_counter()
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                try:
                    self.log.mavlink("rx", m, wall - int((perf - getattr(m, "_armor_rx", perf)) * 1e9))
                except Exception as e:
                    self._say(f"log error ignored: {e}")

    def bad_data(self, m: Any) -> None:
        if self.log and self._bad_logged < MAX_BAD_DATA_LOGGED:
            self._bad_logged += 1
            data = getattr(m, "data", b"")
            self.log.bad_data(bytes(data) if not isinstance(data, bytes) else data, str(getattr(m, "reason", "")))

    def truth(self, rec: GroundTruthRecord) -> None:
        if self.log:
            self.log.record(rec)
            self.log.pose(rec.pos, rec.euler, truth=True)

    def location(self, m: Any) -> None:
        """GLOBAL_POSITION_INT as a Foxglove location fix."""
        if self.log:
            self.log.location(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3)

    def autopilot_text(self, text: str, severity: int) -> None:
        if self.log:
            self.log.text(text, LOG_WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else LOG_INFO, name="autopilot")

    def tick(self, d: Decision, out: TickOutcome, att: Any) -> None:
        """A tick's safety and alert records, its tick record, and the Foxglove poses."""
        log = self.log
        if not log:
            return
        for rec in out.records:
            log.record(rec)
        log.record(out.record)
        if att is not None:
            log.pose(d.pos, (att.roll, att.pitch, att.yaw))
        log.pose(d.verdict.setpoint, _LEVEL_ZERO, topic="/foxglove/setpoint")
        if d.reset or out.record.tick % GOAL_POSE_EVERY == 0:
            log.pose(d.goal, _LEVEL_ZERO, topic="/foxglove/goal")

    def close(self, result: dict[str, Any]) -> None:
        if self.log:
            self.log.metadata("result", result)
            self.log.close()
