"""MAVLink TIMESYNC: answer the autopilot's requests, measure the clock offset from its answers to ours."""

from __future__ import annotations

import time
from typing import Any

from armor_mav.daemon.connection import COMP_ID
from armor_mav.daemon.records import TimesyncRecord


class TimeSync:
    def __init__(self) -> None:
        self._t0_ns = time.monotonic_ns()
        self._sent = -1  # ts1 of our last request
        self.last: TimesyncRecord | None = None

    def clock_ns(self) -> int:
        return time.monotonic_ns() - self._t0_ns

    def request(self) -> tuple[int, int]:
        """(tc1, ts1) of a new request."""
        self._sent = self.clock_ns()
        return 0, self._sent

    def reply(self, m: Any, our_sysid: int) -> tuple[int, int] | None:
        """(tc1, ts1) answering ``m`` when it is a request addressed to us (or to everyone), else None."""
        to_us = getattr(m, "target_system", 0) in (0, our_sysid) and getattr(m, "target_component", 0) in (0, COMP_ID)
        if m.tc1 == 0 and to_us:
            return self.clock_ns(), m.ts1
        return None

    def measure(self, m: Any) -> TimesyncRecord | None:
        """The round trip and offset when ``m`` answers our last request, else None."""
        if m.tc1 == 0 or m.ts1 != self._sent:
            return None
        now = self.clock_ns()
        self.last = TimesyncRecord(rtt_ms=(now - m.ts1) / 1e6, offset_ms=(m.tc1 - (m.ts1 + now) // 2) / 1e6)
        return self.last
