"""How much wall time the SITL may spend on incoming traffic, so that a flood cannot stall the simulation.

A token bucket in seconds: it fills at ``share`` wall seconds per wall second, up to ``burst``,
and each receive pass spends the time it took. Normal traffic never empties it; a flood does, and
then the rest waits in the socket buffer (where the kernel drops what does not fit) while physics
and telemetry keep their rate.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from simulator.sitl.input_limits import RECEIVE_BURST, RECEIVE_SHARE


class ReceiveBudget:
    def __init__(self, share: float = RECEIVE_SHARE, burst: float = RECEIVE_BURST,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.share, self.burst, self.clock = share, burst, clock
        self._tokens = burst
        self._at = clock()
        self.exhausted = 0  # receive passes skipped because the budget was empty

    def _refill(self) -> float:
        now = self.clock()
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.share)
        self._at = now
        return now

    def deadline(self) -> float | None:
        """The clock time a pass starting now must stop by, or None when the budget is empty (skip the pass)."""
        now = self._refill()
        if self._tokens <= 0.0:
            self.exhausted += 1
            return None
        return now + self._tokens

    def spend(self, seconds: float) -> None:
        """A pass took ``seconds``."""
        self._tokens -= seconds

    def wait(self) -> float:
        """Wall s until the budget holds something again (0 when it does now)."""
        self._refill()
        return 0.0 if self._tokens > 0.0 else -self._tokens / self.share + 1e-4
