"""What keeps the autopilot on a setpoint when the daemon's own loop does not: the hold guard and the watchdog."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable

import numpy as np

from armor_mav.daemon.autopilot_modes import ARDUPILOT
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.phases import ACTIVE, EXIT_LINK_LOST, keeps_alive
from armor_mav.daemon.recorder import FlightRecorder
from armor_mav.daemon.records import SafetyRecord
from armor_mav.daemon.sender import Sender
from armor_mav.daemon.vehicle_state import VehicleState

GUARD_PERIOD_S = 0.02
WATCHDOG_PERIOD_S = 0.05
STALE_HOLD_EVERY_S = 0.1  # hold setpoints while telemetry is stale: 10 Hz


class HoldGuard:
    """A thread, so it runs even while the event loop is stuck in a slow controller: in control, if no
    setpoint went out for ``guard_s``, it sends the hold setpoint (PX4 would otherwise leave OFFBOARD
    after COM_OF_LOSS_T). The watchdog reports its holds once the event loop runs again.

    Each hold is put down to its cause. ``telemetry_holds``: the event loop was running (the watchdog
    beat within the last two periods, :meth:`loop_beat`) but no LOCAL_POSITION_NED had come for
    ``guard_s``, so no tick was due - the telemetry stalled. ``holds``: the loop itself was stuck (a slow
    controller, a long pause), so a tick that was due did not go out."""

    def __init__(self, tx: Sender, in_control: Callable[[], bool], hold: Callable[[], np.ndarray],
                 guard_s: float, telemetry_age: Callable[[], float] = lambda: 0.0) -> None:
        self.tx, self.in_control, self.hold, self.guard_s = tx, in_control, hold, guard_s
        self.telemetry_age = telemetry_age
        self.holds = 0
        self.telemetry_holds = 0
        self._loop_seen = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="armor-hold-guard", daemon=True)

    def loop_beat(self) -> None:
        """The event loop is running (called by the watchdog every period)."""
        self._loop_seen = time.monotonic()

    def cause(self) -> str:
        """Why a hold is needed now: "telemetry" or "controller"."""
        loop_running = time.monotonic() - self._loop_seen < 2 * WATCHDOG_PERIOD_S
        return "telemetry" if loop_running and self.telemetry_age() >= self.guard_s else "controller"

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _run(self) -> None:
        while not self._stop.wait(GUARD_PERIOD_S):
            if not self.in_control() or time.monotonic() - self.tx.last_setpoint_wall < self.guard_s:
                continue
            if self.tx.position_unlogged(self.hold()):
                if self.cause() == "telemetry":
                    self.telemetry_holds += 1
                else:
                    self.holds += 1


class Watchdog:
    """Every 50 ms: flush the log, report the guard's holds, notice a lost link, and hold the vehicle
    on a setpoint while telemetry is stale (this also starts a lockstep SITL that waits for setpoints
    before it sends anything)."""

    def __init__(self, cfg: DaemonConfig, state: VehicleState, tx: Sender, recorder: FlightRecorder,
                 guard: HoldGuard, phase: Callable[[], str], hold: Callable[[np.ndarray], np.ndarray],
                 request_stop: Callable[[int, str], None]) -> None:
        self.cfg, self.state, self.tx, self.recorder, self.guard = cfg, state, tx, recorder, guard
        self.phase, self.hold, self.request_stop = phase, hold, request_stop
        self._guard_reported = 0
        self._telemetry_reported = 0
        self._stale_reported = False

    async def run(self) -> None:
        while True:
            await asyncio.sleep(WATCHDOG_PERIOD_S)
            self.check()

    def check(self) -> None:
        tx, st = self.tx, self.state
        self.guard.loop_beat()
        self.recorder.maybe_flush()
        holds = self.guard.holds
        if holds != self._guard_reported:
            n, self._guard_reported = holds - self._guard_reported, holds
            tx.statustext("ARMOR hold: controller late", "warning")
            self.recorder.record(SafetyRecord("controller late (hold guard)", holds=n))
        holds = self.guard.telemetry_holds
        if holds != self._telemetry_reported:
            n, self._telemetry_reported = holds - self._telemetry_reported, holds
            tx.statustext("ARMOR hold: telemetry late", "warning")
            self.recorder.record(SafetyRecord("telemetry late (hold guard)", holds=n))
        if st.sysid is not None and st.heartbeat_age() > self.cfg.heartbeat_timeout_s:
            self.request_stop(EXIT_LINK_LOST, f"link lost: no heartbeat for {self.cfg.heartbeat_timeout_s:.0f} s")
        phase = self.phase()
        if not keeps_alive(phase, st.kind == ARDUPILOT) and phase != ACTIVE:
            return
        age = st.telemetry_age()
        if age <= self.cfg.stale_wall_s:
            self._stale_reported = False
            return
        if time.monotonic() - tx.last_setpoint_wall > STALE_HOLD_EVERY_S:
            pos = st.position()
            if pos is None:
                tx.still()
            else:
                tx.position(self.hold(pos))
        if not self._stale_reported and phase == ACTIVE:
            self._stale_reported = True
            tx.statustext("ARMOR hold: telemetry stale", "warning")
