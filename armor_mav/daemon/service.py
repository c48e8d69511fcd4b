"""The companion daemon's shell: it wires the parts together and runs them on one asyncio loop.

The parts, each in its own module: the connection (:mod:`.connection`), the vehicle state that
each received message updates (:mod:`.vehicle_state`), the control tick without I/O (:mod:`.tick`),
the mission sequence (:mod:`.mission`), the hold guard and watchdog (:mod:`.guard`), everything sent
(:mod:`.sender`), TIMESYNC (:mod:`.timesync`) and the log records (:mod:`.records`).

The shell receives, dispatches each message, runs a due tick (the setpoint goes out before
anything is logged), and runs the mission to its end; ``Daemon.run`` returns the exit code
(:mod:`.phases`).
"""

from __future__ import annotations

import asyncio
import gc
import os
import signal
import sys
import time
from typing import Any

import numpy as np

from armor_mav import __version__
from armor_mav.daemon.autopilot_modes import ARDUPILOT
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import MavlinkConnection
from armor_mav.daemon.controller_adapter import fast_act
from armor_mav.daemon.guard import HoldGuard, Watchdog
from armor_mav.daemon.mission import Mission
from armor_mav.daemon.phases import (
    ACTIVE,
    COMMANDING_PHASES,
    DISCOVER,
    DONE,
    EXIT_ERROR,
    EXIT_LINK_LOST,
    EXIT_LOG_FAILED,
    EXIT_OK,
    SETUP,
    TAKEOFF,
    Stop,
    keeps_alive,
)
from armor_mav.daemon.recorder import FlightRecorder
from armor_mav.daemon.records import StateRecord
from armor_mav.daemon.sender import Sender
from armor_mav.daemon.tick import ControlTick, TickTrigger
from armor_mav.daemon.timesync import TimeSync
from armor_mav.daemon.vehicle_state import TRUTH_MESSAGES, VehicleState, decode_truth
from armor_mav.daemon.waiting import Waits
from armor_mav.flightlog import FlightLog

LOGGING_STOPPED = "ARMOR: logging stopped"  # STATUSTEXT (warning), sent once when the flight log fails
BOOT_PHASES = (DISCOVER, SETUP, TAKEOFF)  # autopilot texts repeat here (pre-arm checks): each is shown once


class Daemon:
    def __init__(self, cfg: DaemonConfig, controller: Any, controller_meta: dict[str, Any] | None = None) -> None:
        self.cfg = cfg
        self.ctrl_meta = controller_meta or {"controller": cfg.controller}
        self.t0 = time.monotonic()
        self.phase = DISCOVER
        self.link = MavlinkConnection(cfg.url)
        self.state = VehicleState()
        self.recorder = FlightRecorder(self.say, cfg.log_max_bytes)
        self.tx = Sender(self.link, lambda: self.state.sysid or 1, self.say, self.recorder)
        self.recorder.on_failure = lambda: self.tx.statustext(LOGGING_STOPPED, "warning")
        self.waits = Waits()
        self.tick = ControlTick(controller, cfg, fast_act(controller), self.state.evidence)
        self.trigger = TickTrigger(cfg.rate_hz)
        self.clock = TimeSync()
        self.mission = Mission(cfg, self, self.state, self.tx, self.tick, self.waits)
        self.guard = HoldGuard(self.tx, lambda: self.phase == ACTIVE, lambda: self.tick.hold(self.state.position()),
                               cfg.guard_s, self.state.telemetry_age)
        self.watchdog = Watchdog(cfg, self.state, self.tx, self.recorder, self.guard, lambda: self.phase,
                                 self.tick.hold, self.request_stop)
        self.internal_error: str | None = None
        self.summary: dict[str, Any] = {}
        self._last_status = 0.0
        self._boot_texts: set[str] = set()  # autopilot texts already shown before control
        self._handlers = {"HEARTBEAT": self._on_heartbeat, "LOCAL_POSITION_NED": self._on_local,
                          "ATTITUDE": self._on_attitude, "COMMAND_ACK": self.mission.on_ack,
                          "TIMESYNC": self._on_timesync, "GLOBAL_POSITION_INT": self.recorder.location,
                          "STATUSTEXT": self._on_statustext, **{t: self._on_truth for t in TRUTH_MESSAGES}}

    # ================================================================ what others read
    @property
    def log(self) -> FlightLog | None:
        return self.recorder.log

    @property
    def stop_request(self) -> tuple[int, str] | None:
        return self.waits.stop_request

    @property
    def ticks(self) -> int:
        return self.tick.ticks

    @property
    def latencies_us(self) -> list[float]:
        return self.tick.latencies_us

    @property
    def compute_us(self) -> list[float]:
        return self.tick.compute_us

    def say(self, text: str) -> None:
        if self.cfg.verbose:
            print(f"[armor {time.monotonic() - self.t0:6.1f}s] {text}", file=sys.stderr, flush=True)

    def set_phase(self, phase: str, reason: str = "") -> None:
        if phase == self.phase:
            return
        self.phase = phase
        self.say(f"phase {phase}" + (f" ({reason})" if reason else ""))
        self.recorder.record(StateRecord(phase, reason, self.state.mode, self.state.armed, self.tick.wp))

    def request_stop(self, code: int, reason: str) -> None:
        self.waits.request_stop(code, reason)

    # ================================================================ receive
    def _on_readable(self) -> None:
        msgs: list[Any] = []
        it = self.link.messages()  # bounded: the loop runs its timers before the next batch
        while True:  # each message is handled as soon as it is parsed: a tick never waits behind a batch
            try:
                m = next(it, None)
            except Exception as e:  # never crash on what arrives
                self.say(f"read error ignored: {e}")
                break
            if m is None:
                break
            try:
                self._dispatch(m)
            except Exception as e:  # a bug of ours while handling a message
                self.internal_error = f"{type(e).__name__}: {e}"
                self.request_stop(EXIT_ERROR, f"internal error: {self.internal_error}")
            msgs.append(m)
        if self.link.eof:
            self.request_stop(EXIT_LINK_LOST, "link lost: the connection was closed")
            fd = self.link.fileno()
            if fd is not None:
                asyncio.get_running_loop().remove_reader(fd)
        self.recorder.received(msgs)  # after dispatch, so logging never delays a tick

    def _dispatch(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            self.recorder.bad_data(m)
            return
        st = self.state
        if mtype == "HEARTBEAT" and st.sysid is None and st.discover(m, self.cfg.sysid):
            self._on_discovered(m)
        restarts = st.clock_restarts
        if not st.update(m):
            return
        if st.clock_restarts > restarts and self.phase in COMMANDING_PHASES:  # the clock began again: a reboot
            self.mission.rebooted(st.reboot_sign or "its clock started again")
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(m)
        self.waits.changed()

    def _on_discovered(self, hb: Any) -> None:
        st = self.state
        self.link.set_sysid(st.sysid)
        self.link.add_peer(hb)
        self.link.trust(st.peer)
        self.say(f"autopilot found: system {st.sysid}, {st.kind}")
        if self.cfg.log_dir is not None:
            meta = {"armor_mav_version": __version__, "autopilot": st.kind, "sysid": st.sysid,
                    "start_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "config": self.cfg.as_dict(),
                    **self.ctrl_meta}
            log = self.recorder.open(self.cfg.log_dir, st.sysid, meta)
            if log is not None:
                self.say(f"logging to {log.path}")
        self.tx.heartbeat()  # introduce ourselves at once, with the autopilot's system id

    def _on_heartbeat(self, hb: Any) -> None:
        self.link.add_peer(hb)
        st = self.state
        if st.mode_before != st.mode:
            self.say(f"mode {st.mode_before or '-'} -> {st.mode}{' (armed)' if st.armed else ''}")
        self.mission.on_heartbeat()

    def _on_timesync(self, m: Any) -> None:
        reply = self.clock.reply(m, self.link.mav.srcSystem)
        if reply is not None:
            self.tx.send(self.tx.mav.timesync_encode(*reply))
            return
        rec = self.clock.measure(m)
        if rec is not None:
            self.recorder.record(rec)

    def _on_truth(self, m: Any) -> None:
        rec = decode_truth(m, self.state.reference())
        if rec is not None:
            self.recorder.truth(rec)

    def _on_statustext(self, m: Any) -> None:
        """Show and log the autopilot's text; before control (its boot, pre-arm refusals) each text shows once."""
        text = self.state.new_text
        if text is None:  # a chunk of a longer text: shown once it is whole
            return
        if self.phase not in BOOT_PHASES:
            self.say(f"autopilot: {text}")
        elif text not in self._boot_texts:
            self._boot_texts.add(text)
            self.say(f"autopilot: {text}")
        self.recorder.autopilot_text(text, m.severity)

    # ================================================================ control tick
    def _on_local(self, lp: Any) -> None:
        for due in self.trigger.on_local(lp, self.state.attitude):
            self._tick(due)

    def _on_attitude(self, att: Any) -> None:
        for due in self.trigger.on_attitude(att):
            self._tick(due)

    def _tick(self, lp: Any) -> None:
        if self.phase == ACTIVE:
            self._control(lp, self.state.attitude)
        elif keeps_alive(self.phase, self.state.kind == ARDUPILOT):
            self.tx.position(self.tick.hold(self.state.position()))

    def _control(self, lp: Any, att: Any) -> None:
        """Decide, send the setpoint, and only then report and log."""
        t_rx = max(getattr(lp, "_armor_rx", 0.0), getattr(att, "_armor_rx", 0.0))
        d = self.tick.decide(lp, att)
        self.tx.position(d.verdict.setpoint)
        out = self.tick.conclude(d, (self.tx.sent_perf - t_rx) * 1e6)
        # ---- everything below happens after the setpoint is out
        if out.error:
            self.internal_error = out.error
        for text, severity in out.texts:
            self.tx.statustext(text, severity)
        for code, reason in out.stops:
            self.request_stop(code, reason)
        self.recorder.tick(d, out, att)
        for note in out.notes:
            self.say(note)
        now = time.monotonic()
        if now - self._last_status >= self.cfg.status_every_s:
            self._last_status = now
            lat = self.tick.latency.recent()[-300:]
            p50 = float(np.median(lat)) if lat else 0.0
            pos = d.pos
            self.say(f"t={d.t_s:6.1f}s pos N{pos[0]:6.1f} E{pos[1]:6.1f} D{pos[2]:6.1f} to goal {out.distance:5.1f} m, "
                     f"tick p50 {p50:.0f} us, mode {self.state.mode}")

    # ================================================================ run
    async def _heartbeat_loop(self) -> None:
        """1 Hz: our HEARTBEAT (onboard controller) and, once the autopilot is known, a TIMESYNC request."""
        while True:
            self.tx.heartbeat()
            if self.state.sysid is not None:
                self.tx.send(self.tx.mav.timesync_encode(*self.clock.request()))
            await asyncio.sleep(1.0)

    async def _supervised(self, loop_coro) -> None:
        """Run a background loop; if it ever fails, that is an internal error: stop and hand back."""
        try:
            await loop_coro
        except asyncio.CancelledError:
            raise
        except Exception as e:
            self.internal_error = f"{type(e).__name__}: {e}"
            self.request_stop(EXIT_ERROR, f"internal error: {self.internal_error}")

    async def _poll_loop(self) -> None:
        while True:
            self._on_readable()
            await asyncio.sleep(0.002)

    async def run(self) -> int:
        """Run until the mission ends; returns the exit code (see :mod:`.phases`)."""
        loop = asyncio.get_running_loop()
        self.waits.start()
        fd = self.link.fileno()
        polled = fd is None
        if not polled:
            loop.add_reader(fd, self._on_readable)
        for sig, name in ((signal.SIGINT, "Ctrl-C"), (signal.SIGTERM, "SIGTERM")):
            try:
                loop.add_signal_handler(sig, self.request_stop, EXIT_OK, f"stopped by {name}")
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        loops = [self._heartbeat_loop(), self.watchdog.run()] + ([self._poll_loop()] if polled else [])
        tasks = [asyncio.create_task(self._supervised(c)) for c in loops]
        self.guard.start()
        code, reason = EXIT_OK, "done"
        gc.collect()
        gc.freeze()  # start-up objects (torch, models) leave the collector's view: shorter GC pauses
        try:
            await self.mission.fly()
        except Stop as s:
            code, reason = s.code, s.reason
        except Exception as e:  # our bug: hand the vehicle back all the same
            code, reason = EXIT_ERROR, f"internal error: {type(e).__name__}: {e}"
        try:
            if code != EXIT_LINK_LOST:
                await self.mission.hand_back()
        except Exception as e:
            reason += f"; hand-back failed: {e}"
        if code == EXIT_OK and self.recorder.failure:
            code, reason = EXIT_LOG_FAILED, f"{reason}; logging stopped: {self.recorder.failure}"
        self.set_phase(DONE, reason)
        self.guard.stop(1.0)
        for t in tasks:
            t.cancel()
        if not polled:
            loop.remove_reader(fd)
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.remove_signal_handler(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        self.say(f"exit {code}: {reason}")
        self._close(code, reason)
        return code

    def _close(self, code: int, reason: str) -> None:
        lat = self.tick.latency
        self.summary = {"exit_code": code, "reason": reason, "ticks": self.ticks,
                        "latency_p50_us": lat.percentile(50), "latency_p99_us": lat.percentile(99),
                        "alerts": [a.text for a in self.tick.alerts], "safety_holds": self.tick.safety.holds,
                        "guard_holds": self.guard.holds, "telemetry_holds": self.guard.telemetry_holds,
                        "bad_packets": self.link.bad_packets, "signing_rejected": self.link.signing_rejected,
                        "wrong_sender": self.state.wrong_sender, "clock_refused": self.state.clock_refused,
                        "clock_restarts": self.state.clock_restarts,
                        "seq_restarts": self.state.seq_restarts, "modes_unconfirmed": self.state.modes_unconfirmed,
                        "stranger_datagrams": self.link.stranger_datagrams,
                        "strangers_dropped": self.link.strangers_dropped,
                        "log": str(self.recorder.paths[0]) if self.recorder.paths else None}
        if len(self.recorder.paths) > 1:
            self.summary["log_parts"] = [str(p) for p in self.recorder.paths]
        if self.recorder.failure:
            self.summary["log_failed"] = self.recorder.failure
        self.recorder.close(self.summary)
        self.link.close()


def realtime_priority(priority: int = 20) -> str:
    """Ask the OS for SCHED_FIFO (as PX4 and MAVROS run on Linux); returns what happened."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO priority {priority}"
    except (AttributeError, OSError, PermissionError) as e:
        return f"normal priority (SCHED_FIFO refused: {e})"


def run_daemon(cfg: DaemonConfig, controller: Any, controller_meta: dict[str, Any] | None = None) -> tuple[int, dict]:
    """Run the daemon to completion in a fresh event loop; returns (exit code, summary)."""
    d = Daemon(cfg, controller, controller_meta)
    code = asyncio.run(d.run())
    return code, d.summary
