"""How far the simulation may run: ``--speed`` (a multiple of wall time) or ``--lockstep`` (setpoint grants).

Counts are physics steps, times are wall seconds (``time.monotonic``).
"""

from __future__ import annotations

import time

from simulator.sitl.config import SitlConfig

BEHIND_LIMIT = 0.25  # wall s the speed mode may fall behind before it stops trying to catch up
LOCKSTEP_POLL = 0.02  # wall s to block in select while waiting for a lockstep grant
MAX_WAIT = 0.05  # wall s to block in select at most in speed mode


class Pacer:
    def __init__(self, cfg: SitlConfig, dt: float) -> None:
        self.speed = cfg.speed
        self.lockstep = cfg.lockstep
        self.lockstep_timeout = cfg.lockstep_timeout
        self.max_chunk_steps = cfg.max_chunk_steps
        self.dt = dt
        self.period_steps = max(1, round(cfg.lockstep_period / dt))
        self.granted_steps = 0
        self._last_setpoint_wall: float | None = None
        self._free_anchor: tuple[float, int] | None = None
        self._anchor: tuple[float, int] = (0.0, 0)
        self._start_wall = time.monotonic()

    def start(self, now: float, steps: int) -> None:
        self._start_wall = now
        self._anchor = (now, steps)

    def note_setpoint(self, steps: int) -> None:
        """A setpoint arrived at step ``steps``: in lockstep it grants one more control period."""
        if not self.lockstep:
            return
        self._last_setpoint_wall = time.monotonic()
        self._free_anchor = None
        self.granted_steps = max(self.granted_steps, steps) + self.period_steps

    def allowed_steps(self, now: float, steps: int) -> int:
        """How many physics steps the simulation (now at ``steps``) may have made by wall time ``now``.

        speed mode: ``speed * (now - anchor)`` of simulated time since the anchor; if the simulation
        falls more than BEHIND_LIMIT wall seconds behind, the anchor moves (it runs flat out, no catch-up
        burst). lockstep: the steps granted by setpoints; if ``lockstep_timeout`` > 0 and no setpoint came
        for that long, the simulation free-runs at real time until the next setpoint.
        """
        dt = self.dt
        if not self.lockstep:
            wall0, steps0 = self._anchor
            allowed = steps0 + int(self.speed * (now - wall0) / dt)
            if allowed - steps > self.speed * BEHIND_LIMIT / dt:
                self._anchor = (now, steps)
                allowed = steps + self.max_chunk_steps
            return allowed
        idle_since = self._last_setpoint_wall if self._last_setpoint_wall is not None else self._start_wall
        if self.lockstep_timeout > 0 and now - idle_since > self.lockstep_timeout:
            if self._free_anchor is None:
                self._free_anchor = (now, steps)
            wall0, steps0 = self._free_anchor
            return max(self.granted_steps, steps0 + int((now - wall0) / dt))
        return self.granted_steps

    def wait_time(self, now: float, steps: int) -> float:
        """Wall seconds to block in select before the simulation may advance again."""
        if self.lockstep:
            return LOCKSTEP_POLL
        wall0, steps0 = self._anchor
        t_next = wall0 + (steps + 1 - steps0) * self.dt / self.speed
        return min(MAX_WAIT, max(0.0, t_next - now))
