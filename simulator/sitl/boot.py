"""A PX4-like boot (``--boot-delay S``): first no position estimate, then pre-arm checks that still fail.

- Before ``S`` s of simulated time the estimator has no origin yet: the position messages
  (:data:`POSITION_MESSAGES`) are neither streamed nor sent on request (REQUEST_MESSAGE is DENIED,
  as PX4 answers for a message it could not send), and arming is refused.
- From ``S`` to ``2 S`` the position estimate is there, but the GPS quality checks still fail and
  arming is still refused.
- From ``2 S`` on the vehicle is ready. ``S = 0`` (the default) is a vehicle that is ready at once.

The refusal texts are PX4's own (commander and the estimator checks of its health and arming checks).
"""

from __future__ import annotations

from dataclasses import dataclass

POSITION_MESSAGES = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY", "GPS_GLOBAL_ORIGIN",
                               "HOME_POSITION"})
NONE: frozenset[str] = frozenset()
ARM_DENIED = "Arming denied: Resolve system health failures first"
NO_POSITION = "Preflight Fail: Estimator not using GPS"
GPS_CHECKS = "Preflight Fail: GPS Horizontal Pos Drift too high"
PREARM_FACTOR = 2.0  # arming is allowed from this many boot delays on


@dataclass(frozen=True)
class Boot:
    delay: float = 0.0  # simulated s without a position estimate
    denied_text: str | None = ARM_DENIED  # sent after the failing check's text when arming is refused

    def gps_fixed(self, t: float) -> bool:
        """Whether the GPS has its 3D fix at simulated time ``t`` (PX4's boot: from the start)."""
        return True

    def withheld(self, t: float) -> frozenset[str]:
        """The messages not sent at simulated time ``t``."""
        return POSITION_MESSAGES if t < self.delay else NONE

    def prearm_failure(self, t: float) -> str | None:
        """The failing pre-arm check at simulated time ``t``, None once arming is allowed."""
        if t >= PREARM_FACTOR * self.delay:
            return None
        return NO_POSITION if t < self.delay else GPS_CHECKS
