"""The safety layer between the controller and the autopilot.

Every tick the controller's setpoint is checked; when a check fails the vehicle is given
a *hold* setpoint (the last accepted setpoint, or where it is when there is none) and the
reason is reported once as a STATUSTEXT. Checks: non-finite numbers, stale telemetry, a
late controller, the geofence (a cylinder around the local origin) for the setpoint and, when
the caller passes one, a breach only the sensor evidence shows (:mod:`.fence_evidence`), and a
setpoint jump larger than ``max_jump`` between ticks. A jump hold lasts at most ``jump_hold_s``; after
that the new setpoint is accepted as the new reference.

A jump is measured against the estimate: the change of the setpoint minus the change of the position it was
computed from. When the estimate itself jumps (an estimator reset, as when the autopilot goes back to a GPS it
trusts again after a spoof), a setpoint that moves with it is no jump: the autopilot flies that estimate, and
holding the pre-reset setpoint would send the vehicle the size of the reset away (PX4's own position controller
shifts its setpoints by the reset delta for the same reason).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SafetyConfig:
    fence_radius: float = 100.0  # m, horizontal distance from the local origin
    fence_max_alt: float = 60.0  # m above the origin
    fence_min_alt: float = 0.3  # m above the origin
    max_jump: float = 6.0  # m between consecutive setpoints
    jump_hold_s: float = 1.0
    stale_s: float = 0.5  # telemetry older than this (autopilot time) is stale
    late_s: float = 0.025  # controller compute time above this is late


@dataclass
class SafetyVerdict:
    setpoint: np.ndarray
    ok: bool
    reason: str = ""  # empty when ok


@dataclass
class SafetyLayer:
    cfg: SafetyConfig = field(default_factory=SafetyConfig)
    last_sent: np.ndarray | None = None
    sent_from: np.ndarray | None = None  # the position ``last_sent`` was accepted at
    hold_point: np.ndarray | None = None
    _jump_since: float | None = None
    _last_position: np.ndarray | None = None  # the last finite position hold() was given
    holds: int = 0

    def reset(self, position: np.ndarray) -> None:
        self.last_sent = self.sent_from = None
        self.hold_point = np.asarray(position, dtype=float).copy()
        self._jump_since = None

    def inside_fence(self, sp: np.ndarray) -> bool:
        alt = -float(sp[2])
        return (math.hypot(sp[0], sp[1]) <= self.cfg.fence_radius
                and self.cfg.fence_min_alt <= alt <= self.cfg.fence_max_alt)

    def hold(self, position: np.ndarray | None = None) -> np.ndarray:
        """The hold setpoint: last accepted setpoint, else ``position``, else the last finite position
        seen here (telemetry may turn non-finite), else the origin (nothing finite was ever seen)."""
        if self.hold_point is not None and np.all(np.isfinite(self.hold_point)):
            return self.hold_point.copy()
        if position is not None and np.all(np.isfinite(position)):
            self._last_position = np.asarray(position, dtype=float).copy()
            return self._last_position.copy()
        if self._last_position is not None:
            return self._last_position.copy()
        return np.zeros(3)

    def check(self, setpoint: np.ndarray, obs: np.ndarray, position: np.ndarray, telemetry_age_s: float,
              compute_s: float, now_s: float, evidence_breach: str = "") -> SafetyVerdict:
        """Accept ``setpoint`` or return a hold with the first failed check's reason (``evidence_breach``: why
        the sensor evidence puts the vehicle outside the fence, empty if it does not)."""
        sp = np.asarray(setpoint, dtype=float)
        reason = ""
        if not (np.all(np.isfinite(sp)) and np.all(np.isfinite(obs)) and np.all(np.isfinite(position))):
            reason = "non-finite setpoint or telemetry"
        elif telemetry_age_s > self.cfg.stale_s:
            reason = f"telemetry stale ({telemetry_age_s:.1f} s)"
        elif compute_s > self.cfg.late_s:
            reason = f"controller late ({compute_s * 1e3:.0f} ms)"
        elif not self.inside_fence(sp):
            reason = "setpoint outside geofence"
        elif evidence_breach:
            reason = evidence_breach
        elif self.last_sent is not None and (jump := self._jump(sp, position)) > self.cfg.max_jump:
            if self._jump_since is None:
                self._jump_since = now_s
            if now_s - self._jump_since < self.cfg.jump_hold_s:
                reason = f"setpoint jump {jump:.1f} m"
        if reason:
            self.holds += 1
            out = self.hold(position)
            # a jump hold keeps comparing against the pre-jump setpoint
            if not reason.startswith("setpoint jump"):
                self._jump_since = None
            return SafetyVerdict(out, False, reason)
        self._jump_since = None
        self.last_sent, self.sent_from = sp.copy(), np.asarray(position, dtype=float).copy()
        self.hold_point = sp.copy()
        return SafetyVerdict(sp, True)

    def _jump(self, sp: np.ndarray, position: np.ndarray) -> float:
        """How far ``sp`` moved from the last accepted setpoint, less the move of the position it rests on (m)."""
        moved = np.asarray(position, dtype=float) - self.sent_from if self.sent_from is not None else 0.0
        return float(np.linalg.norm(sp - self.last_sent - moved))
