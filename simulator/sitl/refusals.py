"""Input the SITL refused: counted by kind and link, and announced at most once a wall second per reason.

Kinds (``KINDS``), in the order the summary lists them:

- ``oversized``: a datagram over ``input_limits.MAX_DATAGRAM_IN`` bytes, dropped unread;
- ``malformed``: a datagram holding bytes that are not whole, valid MAVLink frames (junk, a truncated
  frame, a bad CRC); any whole frames in it are still handled;
- ``unknown``: a frame with a message id this MAVLink dialect does not define (in a datagram that is
  not malformed);
- ``setpoint``: an offboard setpoint refused (non-finite or out-of-bounds field, or a form PX4 drops);
- ``command``: a COMMAND_LONG / COMMAND_INT denied for its parameters;
- ``param``: a PARAM_SET refused (unknown name, non-finite, out of range, read-only, invalid attack);
- ``error``: a message whose handling raised (answered FAILED where it has an answer): a SITL bug;
- ``unsigned`` / ``bad_signature`` (only while MAVLink 2 signing is on, :mod:`simulator.sitl.signing`):
  a frame without a signature (other than HEARTBEAT, RADIO_STATUS), or with one that is wrong or a
  replay; listed in the summary once signing is on.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

KINDS = ("oversized", "malformed", "unknown", "setpoint", "command", "param", "error")
LINK_KINDS = KINDS[:3]  # counted by the links themselves, before any handler sees the message
SIGNING_KINDS = ("unsigned", "bad_signature")
REPORT_INTERVAL = 1.0  # wall s between two STATUSTEXTs for the same reason


class Refusals:
    """Counters of refused input, totals by kind and per link, and the STATUSTEXT rate limit."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.totals: Counter[str] = Counter(dict.fromkeys(KINDS + SIGNING_KINDS, 0))
        self.signing = False  # set once a link signs: the summary then lists SIGNING_KINDS too
        self.per_link: dict[str, Counter[str]] = {}
        self._clock = clock
        self._last_report: dict[str, float] = {}

    def add(self, kind: str, link: str, n: int = 1) -> None:
        """Count ``n`` refusals of ``kind`` on the link named ``link``."""
        if kind not in self.totals:
            raise ValueError(f"unknown refusal kind {kind!r}")
        self.totals[kind] += n
        self.per_link.setdefault(link, Counter())[kind] += n

    def report_due(self, reason: str) -> bool:
        """True for the first refusal with this ``reason`` label and then at most once a wall second.

        ``reason`` is a fixed label (not the message text), so a flood of varying values cannot
        produce a flood of STATUSTEXTs.
        """
        now = self._clock()
        last = self._last_report.get(reason)
        if last is not None and now - last < REPORT_INTERVAL:
            return False
        self._last_report[reason] = now
        return True

    def total(self) -> int:
        return sum(self.totals.values())

    def link_total(self, link: str, kinds: tuple[str, ...] = KINDS) -> int:
        counts = self.per_link.get(link, Counter())
        return sum(counts[k] for k in kinds)

    def summary(self) -> str:
        """``refused input: 0 oversized, 3 malformed, ...`` (every kind, in ``KINDS`` order, then
        ``SIGNING_KINDS`` if signing is or was on)."""
        kinds = KINDS + SIGNING_KINDS if self.signing or any(self.totals[k] for k in SIGNING_KINDS) else KINDS
        return "refused input: " + ", ".join(f"{self.totals[k]} {k}" for k in kinds)
