"""The companion daemon: an asyncio service between a MAVLink autopilot and a controller.

Sequence: wait for the autopilot's heartbeat (PX4 or ArduPilot) -> request telemetry with
SET_MESSAGE_INTERVAL -> optionally arm and take off -> stream hold setpoints, then ask for
OFFBOARD (PX4) / GUIDED (ArduPilot) and confirm it from the heartbeat -> every control tick
(driven by LOCAL_POSITION_NED at the control rate) build O_t, run the controller, pass the
setpoint through the safety layer and send it -> hand the vehicle back in HOLD (or LAND).

Exit codes (``Daemon.run``): 0 mission done or stopped by the user/SIGTERM after a clean
hand-back, 1 internal error, 2 refused to start (e.g. on the ground without --takeoff, no
autopilot found), 3 link lost (no heartbeat for 3 s: the autopilot's own offboard-loss
failsafe takes over), 4 yielded to the pilot (the mode was changed out of OFFBOARD by
someone else: the daemon stops commanding at once and never switches back).
"""

from __future__ import annotations

import asyncio
import gc
import math
import os
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from armor_mav import __version__
from armor_mav.daemon import link as lk
from armor_mav.daemon.alerts import AlertConfig, AttackDetector
from armor_mav.daemon.controller import fast_act, plain_info
from armor_mav.daemon.safety import SafetyConfig, SafetyLayer
from armor_mav.daemon.telemetry import Telemetry, ned_from_geodetic
from armor_mav.flightlog import LOG_ERROR, LOG_INFO, LOG_WARNING, FlightLog, flight_filename
from armor_mav.observation import CONTROL_HZ, observation_from_mavlink, setpoint_from_action

POSITION_MASK = 2552  # x, y, z and yaw used (PX4 / MAVSDK set_position_ned)
VELOCITY_MASK = 3527  # vx, vy, vz only
MSG_IDS = {"LOCAL_POSITION_NED": 32, "ATTITUDE": 30, "GLOBAL_POSITION_INT": 33, "EXTENDED_SYS_STATE": 245,
           "HOME_POSITION": 242, "GPS_GLOBAL_ORIGIN": 49, "HIGHRES_IMU": 105, "ATTITUDE_QUATERNION": 31,
           "ODOMETRY": 331}
# Streams we ask for (Hz; None = the control rate, 0 = off). What O_t needs at the control rate,
# raw IMU at a rate useful for looking into an attack afterwards, duplicates of O_t off.
STREAMS = {"LOCAL_POSITION_NED": None, "ATTITUDE": None, "GLOBAL_POSITION_INT": 5, "EXTENDED_SYS_STATE": 5,
           "HIGHRES_IMU": 10, "ATTITUDE_QUATERNION": 0, "ODOMETRY": 0}
SEVERITY = {"info": mavlink.MAV_SEVERITY_INFO, "notice": mavlink.MAV_SEVERITY_NOTICE,
            "warning": mavlink.MAV_SEVERITY_WARNING, "error": mavlink.MAV_SEVERITY_ERROR}

# phases
DISCOVER, SETUP, TAKEOFF, PRESTREAM, ACTIVE, HANDBACK, DONE, YIELDED = (
    "discover", "setup", "takeoff", "prestream", "active", "handback", "done", "yielded")
EXIT_OK, EXIT_ERROR, EXIT_REFUSED, EXIT_LINK_LOST, EXIT_YIELDED = 0, 1, 2, 3, 4
# Phases in which every tick sends a hold setpoint at the current position: proof of life for the
# autopilot (PX4 accepts setpoints in any mode and applies them only in OFFBOARD), and the clock
# of a lockstep SITL. Setpoints stop for good once the daemon yields or is done.
KEEPALIVE_PHASES = (SETUP, TAKEOFF, PRESTREAM, HANDBACK)


class Stop(Exception):
    """Ends the mission sequence with an exit code."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code, self.reason = code, reason


@dataclass
class DaemonConfig:
    url: lk.LinkUrl
    controller: str = "pid"
    sysid: int | None = None  # the autopilot to fly; None = the first one heard
    waypoints: list[tuple[float, float, float]] = field(default_factory=lambda: [(0.0, 0.0, -5.0)])
    acceptance_radius: float = 1.0  # m, estimated distance that counts as "at the waypoint"
    settle_s: float = 1.0  # s (autopilot time) inside the radius before the waypoint counts
    takeoff_alt: float | None = None
    rate_hz: float = CONTROL_HZ
    log_dir: Path | None = Path("logs")
    exit_at_goal: bool = False
    fly_for_s: float | None = None  # stop after this long in control (autopilot clock)
    land_at_end: bool = False
    heartbeat_timeout_s: float = 3.0
    discover_timeout_s: float = 30.0
    telemetry_timeout_s: float = 10.0
    prestream_s: float = 0.5  # autopilot time of hold setpoints before asking for OFFBOARD
    mode_timeout_s: float = 5.0
    takeoff_timeout_s: float = 60.0
    stale_wall_s: float = 0.5  # no LOCAL_POSITION_NED for this long (wall) -> stale
    guard_s: float = 0.2  # in control, no setpoint for this long (wall) -> the guard thread sends a hold
    status_every_s: float = 5.0
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    alerts: AlertConfig = field(default_factory=AlertConfig)
    verbose: bool = True

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["url"] = str(self.url)
        d["log_dir"] = str(self.log_dir) if self.log_dir else None
        return d


class Daemon:
    def __init__(self, cfg: DaemonConfig, controller: Any, controller_meta: dict[str, Any] | None = None) -> None:
        self.cfg = cfg
        self.ctrl = controller
        self._act = fast_act(controller)
        self.ctrl_meta = controller_meta or {"controller": cfg.controller}
        self.link = lk.Link(cfg.url)
        self.tm = Telemetry()
        self.safety = SafetyLayer(cfg.safety)
        self.detector = AttackDetector(cfg.alerts)
        self.log: FlightLog | None = None
        self.phase = DISCOVER
        self.t0 = time.monotonic()
        self._t0_ns = time.monotonic_ns()
        self._timesync_sent = -1
        self.timesync: dict[str, float] = {}
        self.wp = 0
        self.ticks = 0
        self.latencies_us: list[float] = []
        self.compute_us: list[float] = []
        self.alerts: list[Any] = []
        self.stop_request: tuple[int, str] | None = None
        self.internal_error: str | None = None
        self.offboard_engaged = False
        self.offboard_confirmed = False
        self._requested_mode = ""
        self._requested_seen = False
        self.mission_done = False
        self._next_tick_ms = -math.inf
        self._pending_lp: Any = None
        self._tick_rx = 0.0
        self._sent_perf = 0.0
        self._acks: dict[int, asyncio.Future] = {}
        self._last_setpoint_wall = 0.0
        self._send_lock = threading.Lock()
        self._guard_stop = threading.Event()
        self.guard_holds = 0
        self._guard_reported = 0
        self._settle_since: float | None = None
        self._active_since: float | None = None
        self._stale_reported = False
        self._last_status = 0.0
        self._last_reason = ""
        self._reset_pending = False
        self._bad_logged = 0

    # ================================================================ helpers
    def now_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000) & 0xFFFFFFFF

    def say(self, text: str) -> None:
        if self.cfg.verbose:
            print(f"[armor {time.monotonic() - self.t0:6.1f}s] {text}", file=sys.stderr, flush=True)

    @property
    def goal(self) -> np.ndarray:
        return np.asarray(self.cfg.waypoints[min(self.wp, len(self.cfg.waypoints) - 1)], dtype=float)

    def set_phase(self, phase: str, reason: str = "") -> None:
        if phase == self.phase:
            return
        self.phase = phase
        self.say(f"phase {phase}" + (f" ({reason})" if reason else ""))
        if self.log:
            self.log.write("/armor/state", {"phase": phase, "reason": reason, "mode": self.tm.mode,
                                            "armed": self.tm.armed, "waypoint": self.wp})

    def send(self, msg: Any) -> None:
        try:
            with self._send_lock:  # the hold guard thread sends too
                self.link.send(msg)
        except (OSError, ValueError) as e:
            self.say(f"send failed: {e}")
            return
        self._sent_perf = time.perf_counter()
        if self.log:
            self.log.mavlink("tx", msg)

    def statustext(self, text: str, severity: str = "info") -> None:
        """Tell the GCS (and the log)."""
        msg = self.link.mav.statustext_encode(SEVERITY[severity], text.encode()[:50])
        self.send(msg)
        self.say(text)
        if self.log:
            level = {"info": LOG_INFO, "notice": LOG_INFO, "warning": LOG_WARNING}.get(severity, LOG_ERROR)
            self.log.text(text, level)

    def request_stop(self, code: int, reason: str) -> None:
        if self.stop_request is None:
            self.stop_request = (code, reason)

    # ================================================================ receive
    def _on_readable(self) -> None:
        msgs: list[Any] = []
        it = self.link.messages(256)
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
        if self.log:  # after dispatch, so logging never delays a tick
            wall, perf = time.time_ns(), time.perf_counter()
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    try:  # stamped with the time its bytes were read, not the time it is logged
                        self.log.mavlink("rx", m, wall - int((perf - getattr(m, "_armor_rx", perf)) * 1e9))
                    except Exception as e:
                        self.say(f"log error ignored: {e}")

    def _dispatch(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            if self.log and self._bad_logged < 1000:
                self._bad_logged += 1
                data = getattr(m, "data", b"")
                self.log.bad_data(bytes(data) if not isinstance(data, bytes) else data,
                                  str(getattr(m, "reason", "")))
            return
        if mtype == "HEARTBEAT" and self.tm.sysid is None and self.tm.discover(m, self.cfg.sysid):
            self._on_discovered(m)
        if not self.tm.from_autopilot(m):
            return
        if mtype == "HEARTBEAT":
            self.link.add_peer(m)
            self._on_heartbeat(m)
        elif mtype == "LOCAL_POSITION_NED":
            self.tm.local, self.tm.local_rx = m, time.perf_counter()
            self._on_local(m)
        elif mtype == "ATTITUDE":
            self.tm.attitude = m
            self._try_tick()
        elif mtype == "COMMAND_ACK":
            if m.target_system in (0, self.link.mav.srcSystem) and m.target_component in (0, lk.COMP_ID):
                fut = self._acks.get(m.command)
                if fut is not None and not fut.done() and m.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    fut.set_result(int(m.result))
        elif mtype == "TIMESYNC":
            self._on_timesync(m)
        elif mtype == "EXTENDED_SYS_STATE":
            self.tm.landed_state = int(m.landed_state)
        elif mtype == "HOME_POSITION":
            self.tm.home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            self.tm.origin = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
        elif mtype == "GLOBAL_POSITION_INT":
            if self.log:
                self.log.location(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3)
        elif mtype in ("HIL_STATE_QUATERNION", "SIM_STATE"):
            self._on_truth(m)
        elif mtype == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            self.say(f"autopilot: {text.rstrip(chr(0))}")
            if self.log:
                self.log.text(text.rstrip("\0"), LOG_WARNING if m.severity <= 4 else LOG_INFO, name="autopilot")

    def _on_discovered(self, hb: Any) -> None:
        self.link.set_sysid(self.tm.sysid)
        self.link.add_peer(hb)
        self.say(f"autopilot found: system {self.tm.sysid}, {self.tm.kind}")
        if self.cfg.log_dir is not None:
            path = Path(self.cfg.log_dir) / flight_filename(self.tm.sysid)
            n = 1
            while path.exists():
                path = Path(self.cfg.log_dir) / flight_filename(self.tm.sysid).replace(".mcap", f"-{n}.mcap")
                n += 1
            meta = {"armor_mav_version": __version__, "autopilot": self.tm.kind, "sysid": self.tm.sysid,
                    "start_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "config": self.cfg.as_dict(),
                    **self.ctrl_meta}
            self.log = FlightLog(path, meta)
            self.say(f"logging to {path}")
        self._heartbeat()  # introduce ourselves at once, with the autopilot's system id

    def _on_heartbeat(self, hb: Any) -> None:
        prev = self.tm.mode
        self.tm.on_heartbeat(hb)
        if prev != self.tm.mode:
            self.say(f"mode {prev or '-'} -> {self.tm.mode}{' (armed)' if self.tm.armed else ''}")
        if self.tm.mode == self._requested_mode:
            self._requested_seen = True
        offboard = lk.generic_mode(self.tm.kind, "offboard")
        if self.offboard_engaged and self.tm.mode == offboard and self._requested_mode == offboard:
            self.offboard_confirmed = True
        if self.offboard_confirmed and self.phase not in (HANDBACK, DONE, YIELDED) and self.tm.mode != offboard:
            # someone else (pilot, GCS, the autopilot's failsafe) took over: stop commanding now
            self.set_phase(YIELDED, f"mode changed to {self.tm.mode}")
            self.statustext(f"ARMOR: yielding, mode is {self.tm.mode}", "warning")
            self.request_stop(EXIT_YIELDED, f"yielded to the pilot (mode {self.tm.mode})")

    def _clock_ns(self) -> int:
        return time.monotonic_ns() - self._t0_ns

    def _on_timesync(self, m: Any) -> None:
        """Answer the autopilot's TIMESYNC requests; measure the offset from answers to ours."""
        target_ok = getattr(m, "target_system", 0) in (0, self.link.mav.srcSystem) and \
            getattr(m, "target_component", 0) in (0, lk.COMP_ID)
        if m.tc1 == 0 and target_ok:
            self.send(self.link.mav.timesync_encode(self._clock_ns(), m.ts1))
        elif m.tc1 != 0 and m.ts1 == self._timesync_sent:
            now = self._clock_ns()
            rtt = now - m.ts1
            self.timesync = {"rtt_ms": rtt / 1e6, "offset_ms": (m.tc1 - (m.ts1 + now) // 2) / 1e6}
            if self.log:
                self.log.write("/armor/timesync", self.timesync)

    def _on_truth(self, m: Any) -> None:
        ref = self.tm.reference()
        if m.get_type() == "HIL_STATE_QUATERNION":
            lat, lon, alt = m.lat / 1e7, m.lon / 1e7, m.alt / 1e3
            w, x, y, z = m.attitude_quaternion
            roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
            pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            vel = [m.vx / 100, m.vy / 100, m.vz / 100]
        else:
            lat, lon, alt = m.lat, m.lon, m.alt
            roll, pitch, yaw = m.roll, m.pitch, m.yaw
            vel = [m.vn, m.ve, m.vd]
        if ref is None:
            return
        ned = ned_from_geodetic(lat, lon, alt, ref)
        self.tm.truth_ned, self.tm.truth_euler = ned, (roll, pitch, yaw)
        if self.log:
            self.log.write("/sim/ground_truth", {"source": m.get_type(), "pos": ned.tolist(), "vel": vel,
                                                 "euler": [roll, pitch, yaw], "lat": lat, "lon": lon, "alt": alt})
            self.log.pose(ned, (roll, pitch, yaw), truth=True)

    # ================================================================ control tick
    def _on_local(self, lp: Any) -> None:
        if self._pending_lp is not None:  # its ATTITUDE never came: tick on the attitude we have
            self._tick(self._pending_lp)
        self._pending_lp = lp
        self._try_tick()

    def _try_tick(self) -> None:
        """Tick once LOCAL_POSITION_NED and the ATTITUDE of the same autopilot instant are both in."""
        lp, att = self._pending_lp, self.tm.attitude
        if lp is None or att is None or att.time_boot_ms + 2 < lp.time_boot_ms:
            return
        self._pending_lp = None
        self._tick(lp)

    def _tick(self, lp: Any) -> None:
        """Rate-limit to the control rate on the autopilot clock, then send this tick's setpoint."""
        self._tick_rx = max(getattr(lp, "_armor_rx", 0.0), getattr(self.tm.attitude, "_armor_rx", 0.0))
        period = 1000.0 / self.cfg.rate_hz
        t = lp.time_boot_ms
        if self._next_tick_ms - t > 1000:  # autopilot clock went backwards (restart)
            self._next_tick_ms = -math.inf
        if t + 2 < self._next_tick_ms:
            return
        self._next_tick_ms = self._next_tick_ms + period if t - self._next_tick_ms < period else t + period
        if self.phase in KEEPALIVE_PHASES:
            self._send_setpoint(self.safety.hold(self.tm.position()))
        elif self.phase == ACTIVE:
            self._control_tick(lp, self.tm.attitude)

    def _send_still(self) -> None:
        """Zero-velocity setpoint: proof of life before the position is known."""
        self.send(self.link.mav.set_position_target_local_ned_encode(
            self.now_ms(), self.tm.sysid or 1, lk.AUTOPILOT_COMP_ID, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        self._last_setpoint_wall = time.monotonic()

    def _send_setpoint(self, sp: np.ndarray, yaw: float = 0.0) -> None:
        msg = self.link.mav.set_position_target_local_ned_encode(
            self.now_ms(), self.tm.sysid or 1, lk.AUTOPILOT_COMP_ID, mavlink.MAV_FRAME_LOCAL_NED, POSITION_MASK,
            float(sp[0]), float(sp[1]), float(sp[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0)
        self.send(msg)
        self._last_setpoint_wall = time.monotonic()

    def _control_tick(self, lp: Any, att: Any) -> None:
        t_rx = self._tick_rx
        pos = np.array([lp.x, lp.y, lp.z], dtype=float)
        goal = self.goal
        reset = self._reset_pending
        if reset:
            self.ctrl.reset()
            self._reset_pending = False
        if att is None:
            obs = np.full(12, np.nan, dtype=np.float32)
            att_age = math.inf
        else:
            obs = observation_from_mavlink(lp, att, goal)
            att_age = abs(lp.time_boot_ms - att.time_boot_ms) / 1000.0
        c0 = time.perf_counter()
        error = ""
        try:
            action, info = self._act(obs)
            action = np.asarray(action, dtype=np.float64).reshape(3)
        except Exception as e:
            action, info, error = np.full(3, np.nan), {}, f"{type(e).__name__}: {e}"
        compute_s = time.perf_counter() - c0
        sp = setpoint_from_action(pos, action) if np.all(np.isfinite(action)) else np.full(3, np.nan)
        verdict = self.safety.check(sp, obs, pos, att_age, compute_s, lp.time_boot_ms / 1000.0)
        self._send_setpoint(verdict.setpoint)
        latency_us = (self._sent_perf - t_rx) * 1e6
        # ---- everything below happens after the setpoint is out
        self.ticks += 1
        self.latencies_us.append(latency_us)
        self.compute_us.append(compute_s * 1e6)
        if error:
            self.internal_error = f"controller failed: {error}"
            self.statustext("ARMOR: controller error, holding", "error")
            self.request_stop(EXIT_ERROR, self.internal_error)
        if not verdict.ok and verdict.reason != self._last_reason:
            self.statustext(f"ARMOR hold: {verdict.reason}"[:50], "warning")
            if self.log:
                self.log.write("/armor/safety", {"reason": verdict.reason, "hold": verdict.setpoint.tolist()})
        self._last_reason = verdict.reason
        t_s = lp.time_boot_ms / 1000.0
        info = plain_info(info)
        probs, sigma = info.get("attack_probs"), info.get("sigma")
        for a in self.detector.update(t_s, probs, sigma):
            self.alerts.append(a)
            self.statustext(a.text, "warning" if a.event == "suspected" else "info")
            if self.log:
                self.log.write("/armor/alert", {"t": a.t, "t_boot": t_s, "kind": a.kind, "event": a.event, "p": a.p,
                                                "sigma_ratio": a.sigma_ratio, "text": a.text})
        if self.log:
            rec = {"tick": self.ticks, "t_boot": t_s, "wp": self.wp, "goal": goal.tolist(), "pos": pos.tolist(),
                   "obs": obs.tolist(), "reset": reset, "action": action.tolist(), "setpoint": sp.tolist(),
                   "sent": verdict.setpoint.tolist(), "ok": verdict.ok, "reason": verdict.reason,
                   "compute_us": compute_s * 1e6, "latency_us": latency_us,
                   "alerts_active": sorted(self.detector.active)}
            rec.update(info)
            self.log.write("/armor/tick", rec)
            if att is not None:
                self.log.pose(pos, (att.roll, att.pitch, att.yaw))
            self.log.pose(verdict.setpoint, (0.0, 0.0, 0.0), topic="/foxglove/setpoint")
            if reset or self.ticks % 30 == 0:
                self.log.pose(goal, (0.0, 0.0, 0.0), topic="/foxglove/goal")
        self._progress(pos, t_s)
        if self._active_since is None:
            self._active_since = t_s
        elif self.cfg.fly_for_s is not None and t_s - self._active_since >= self.cfg.fly_for_s:
            self.request_stop(EXIT_OK, f"flew for {self.cfg.fly_for_s:g} s")

    def _progress(self, pos: np.ndarray, t_s: float) -> None:
        dist = float(np.linalg.norm(pos - self.goal))
        if dist <= self.cfg.acceptance_radius:
            if self._settle_since is None:
                self._settle_since = t_s
            if t_s - self._settle_since >= self.cfg.settle_s:
                self._settle_since = None
                if self.wp < len(self.cfg.waypoints) - 1:
                    old_goal = self.goal
                    self.wp += 1
                    self.ctrl.goal_moved(old_goal - self.goal)
                    self.say(f"waypoint {self.wp} reached, next {tuple(self.goal)}")
                elif not self.mission_done:
                    self.mission_done = True
                    self.statustext("ARMOR: goal reached")
                    if self.cfg.exit_at_goal:
                        self.request_stop(EXIT_OK, "goal reached")
        else:
            self._settle_since = None
        now = time.monotonic()
        if now - self._last_status >= self.cfg.status_every_s:
            self._last_status = now
            p50 = float(np.median(self.latencies_us[-300:])) if self.latencies_us else 0.0
            self.say(f"t={t_s:6.1f}s pos N{pos[0]:6.1f} E{pos[1]:6.1f} D{pos[2]:6.1f} to goal {dist:5.1f} m, "
                     f"tick p50 {p50:.0f} us, mode {self.tm.mode}")

    # ================================================================ periodic tasks
    def _heartbeat(self) -> None:
        self.send(self.link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, mavlink.MAV_STATE_ACTIVE))

    async def _heartbeat_loop(self) -> None:
        """1 Hz: our HEARTBEAT (onboard controller) and, once the autopilot is known, a TIMESYNC request."""
        while True:
            self._heartbeat()
            if self.tm.sysid is not None:
                self._timesync_sent = self._clock_ns()
                self.send(self.link.mav.timesync_encode(0, self._timesync_sent))
            await asyncio.sleep(1.0)

    async def _watchdog_loop(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            if self.log:
                self.log.maybe_flush()
            if self.guard_holds != self._guard_reported:
                n, self._guard_reported = self.guard_holds - self._guard_reported, self.guard_holds
                self.statustext("ARMOR hold: controller late", "warning")
                if self.log:
                    self.log.write("/armor/safety", {"reason": "controller late (hold guard)", "holds": n})
            if self.tm.sysid is not None and self.tm.heartbeat_age() > self.cfg.heartbeat_timeout_s:
                self.request_stop(EXIT_LINK_LOST, f"link lost: no heartbeat for {self.cfg.heartbeat_timeout_s:.0f} s")
            if self.phase in KEEPALIVE_PHASES or self.phase == ACTIVE:
                age = time.perf_counter() - self.tm.local_rx if self.tm.local_rx else math.inf
                if age > self.cfg.stale_wall_s:
                    # no telemetry: keep the autopilot on a hold setpoint rather than silent (this also
                    # starts a lockstep SITL that waits for setpoints before it sends anything)
                    if time.monotonic() - self._last_setpoint_wall > 0.1:
                        pos = self.tm.position()
                        if pos is None:
                            self._send_still()
                        else:
                            self._send_setpoint(self.safety.hold(pos))
                    if not self._stale_reported and self.phase == ACTIVE:
                        self._stale_reported = True
                        self.statustext("ARMOR hold: telemetry stale", "warning")
                else:
                    self._stale_reported = False

    # ================================================================ commands
    async def _until(self, cond, timeout: float, what: str, code: int = EXIT_ERROR) -> None:
        """Wait for ``cond()``; raise Stop on timeout or when a stop was requested."""
        end = time.monotonic() + timeout
        while not cond():
            if self.stop_request:
                raise Stop(*self.stop_request)
            if time.monotonic() > end:
                raise Stop(code, f"timed out waiting for {what}")
            await asyncio.sleep(0.01)
        if self.stop_request:
            raise Stop(*self.stop_request)

    async def command(self, cmd: int, *params: float, timeout: float = 0.5, retries: int = 3,
                      check_stop: bool = True) -> int | None:
        """COMMAND_LONG with retries; returns the MAV_RESULT or None if never acknowledged."""
        p = list(params) + [0.0] * (7 - len(params))
        fut = asyncio.get_running_loop().create_future()
        self._acks[cmd] = fut
        try:
            for attempt in range(retries):
                self.send(self.link.mav.command_long_encode(self.tm.sysid or 1, lk.AUTOPILOT_COMP_ID, cmd, attempt,
                                                            *p))
                end = time.monotonic() + timeout
                while time.monotonic() < end and not fut.done():
                    if check_stop and self.stop_request:
                        raise Stop(*self.stop_request)
                    await asyncio.sleep(0.005)
                if fut.done():
                    return fut.result()
            return None
        finally:
            self._acks.pop(cmd, None)

    async def set_mode(self, what: str, confirm_s: float, check_stop: bool = True) -> bool:
        """DO_SET_MODE to the autopilot's mode for ``what``; True once the heartbeat shows it."""
        name = lk.generic_mode(self.tm.kind, what)
        # once a heartbeat has shown the mode we never ask again: if it changes after that,
        # someone else changed it, and we do not fight them
        self._requested_mode, self._requested_seen = name, self.tm.mode == name
        end = time.monotonic() + confirm_s
        while time.monotonic() < end and not self._requested_seen:
            res = await self.command(mavlink.MAV_CMD_DO_SET_MODE, *lk.set_mode_params(self.tm.kind, name),
                                     check_stop=check_stop)
            t_ack = time.monotonic()
            while res == mavlink.MAV_RESULT_ACCEPTED and time.monotonic() - t_ack < 1.5 and not self._requested_seen:
                if check_stop and self.stop_request:
                    raise Stop(*self.stop_request)
                await asyncio.sleep(0.01)
            if res not in (None, mavlink.MAV_RESULT_ACCEPTED) and not self._requested_seen:
                await asyncio.sleep(0.2)
        if check_stop and self.stop_request:
            raise Stop(*self.stop_request)
        return self._requested_seen

    def _request_streams(self) -> None:
        for name, hz in STREAMS.items():
            interval = -1 if hz == 0 else int(1e6 / (self.cfg.rate_hz if hz is None else hz))
            self.send(self.link.mav.command_long_encode(self.tm.sysid, lk.AUTOPILOT_COMP_ID,
                                                        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                        MSG_IDS[name], interval, 0, 0, 0, 0, 0))
        for name in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
            self.send(self.link.mav.command_long_encode(self.tm.sysid, lk.AUTOPILOT_COMP_ID,
                                                        mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                        MSG_IDS[name], 0, 0, 0, 0, 0, 0))

    # ================================================================ mission
    async def _mission(self) -> None:
        cfg = self.cfg
        self.say(f"waiting for an autopilot heartbeat on {cfg.url}")
        await self._until(lambda: self.tm.sysid is not None and self.tm.heartbeats > 0, cfg.discover_timeout_s,
                          "an autopilot heartbeat", EXIT_REFUSED)
        self.set_phase(SETUP)
        self._request_streams()
        await self._until(lambda: self.tm.local is not None and self.tm.attitude is not None, cfg.telemetry_timeout_s,
                          "LOCAL_POSITION_NED and ATTITUDE telemetry", EXIT_REFUSED)
        if not self.tm.in_air():
            if cfg.takeoff_alt is None:
                raise Stop(EXIT_REFUSED, "the vehicle is on the ground: pass --takeoff ALT to take off")
            await self._takeoff(cfg.takeoff_alt)
        self.safety.reset(self.tm.position())
        self.set_phase(PRESTREAM)
        t_start = self.tm.local.time_boot_ms
        await self._until(lambda: self.tm.local.time_boot_ms - t_start >= cfg.prestream_s * 1000, 10.0,
                          "telemetry during the setpoint pre-stream")
        self.offboard_engaged = True  # from here on, hand back on exit
        self._reset_pending = True
        if not await self.set_mode("offboard", cfg.mode_timeout_s):
            raise Stop(EXIT_ERROR, f"the autopilot did not enter {lk.generic_mode(self.tm.kind, 'offboard')}")
        self.set_phase(ACTIVE, f"{self.tm.mode} confirmed by heartbeat, controller {cfg.controller}")
        self.statustext(f"ARMOR: {cfg.controller} in control")
        await self._until(lambda: False, math.inf, "the end of the mission")

    async def _takeoff(self, alt: float) -> None:
        self.set_phase(TAKEOFF, f"to {alt:.1f} m")
        kind = self.tm.kind
        if kind == lk.ARDUPILOT and not await self.set_mode("offboard", self.cfg.mode_timeout_s):
            raise Stop(EXIT_ERROR, "could not switch to GUIDED for take-off")
        if kind == lk.PX4:
            # PX4 climbs to MIS_TAKEOFF_ALT when NAV_TAKEOFF's altitude is NaN
            self.send(self.link.mav.param_set_encode(self.tm.sysid, lk.AUTOPILOT_COMP_ID, b"MIS_TAKEOFF_ALT",
                                                     float(alt), mavlink.MAV_PARAM_TYPE_REAL32))
            await asyncio.sleep(0.1)
        if not self.tm.armed:
            res = await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if res != mavlink.MAV_RESULT_ACCEPTED:
                raise Stop(EXIT_ERROR, f"arming refused (result {res})")
        p7 = float("nan") if kind == lk.PX4 else float(alt)
        res = await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), p7)
        if res != mavlink.MAV_RESULT_ACCEPTED:
            raise Stop(EXIT_ERROR, f"take-off refused (result {res})")
        await self._until(lambda: -self.tm.local.z >= 0.9 * alt, self.cfg.takeoff_timeout_s, "the take-off altitude")
        self.say(f"at {-self.tm.local.z:.1f} m")

    async def _handback(self) -> None:
        """Leave the vehicle in HOLD (or LAND), streaming hold setpoints until the mode changed."""
        if not self.offboard_engaged or self.phase == YIELDED or self.tm.heartbeat_age() > self.cfg.heartbeat_timeout_s:
            return
        if self.offboard_confirmed and self.tm.mode != lk.generic_mode(self.tm.kind, "offboard"):
            return  # someone else already has it
        what = "land" if self.cfg.land_at_end else "hold"
        self.set_phase(HANDBACK, f"to {lk.generic_mode(self.tm.kind, what)}")
        ok = await self.set_mode(what, 3.0, check_stop=False)
        if ok:
            self.statustext(f"ARMOR: released, vehicle in {self.tm.mode}")
        else:
            self.statustext(f"ARMOR: hand-back to {what} not confirmed", "error")

    async def run(self) -> int:
        """Run until the mission ends; returns the exit code (see the module docstring)."""
        loop = asyncio.get_running_loop()
        fd = self.link.fileno()
        polled = fd is None
        if not polled:
            loop.add_reader(fd, self._on_readable)
        for sig, name in ((signal.SIGINT, "Ctrl-C"), (signal.SIGTERM, "SIGTERM")):
            try:
                loop.add_signal_handler(sig, self.request_stop, EXIT_OK, f"stopped by {name}")
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        loops = [self._heartbeat_loop(), self._watchdog_loop()] + ([self._poll_loop()] if polled else [])
        tasks = [asyncio.create_task(self._supervised(c)) for c in loops]
        guard = threading.Thread(target=self._hold_guard, name="armor-hold-guard", daemon=True)
        guard.start()
        code, reason = EXIT_OK, "done"
        gc.collect()
        gc.freeze()  # start-up objects (torch, models) leave the collector's view: shorter GC pauses
        try:
            await self._mission()
        except Stop as s:
            code, reason = s.code, s.reason
        except Exception as e:  # our bug: hand the vehicle back all the same
            code, reason = EXIT_ERROR, f"internal error: {type(e).__name__}: {e}"
        try:
            if code != EXIT_LINK_LOST:
                await self._handback()
        except Exception as e:
            reason += f"; hand-back failed: {e}"
        self.set_phase(DONE, reason)
        self._guard_stop.set()
        guard.join(1.0)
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

    def _hold_guard(self) -> None:
        """A thread, so it runs even while the event loop is stuck in a slow controller: in control,
        if no setpoint went out for ``guard_s``, send the hold setpoint (PX4 would otherwise leave
        OFFBOARD after COM_OF_LOSS_T). The event loop reports it once it runs again."""
        while not self._guard_stop.wait(0.02):
            if self.phase != ACTIVE or time.monotonic() - self._last_setpoint_wall < self.cfg.guard_s:
                continue
            sp = self.safety.hold(self.tm.position())
            msg = self.link.mav.set_position_target_local_ned_encode(
                self.now_ms(), self.tm.sysid or 1, lk.AUTOPILOT_COMP_ID, mavlink.MAV_FRAME_LOCAL_NED, POSITION_MASK,
                float(sp[0]), float(sp[1]), float(sp[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            try:
                with self._send_lock:
                    self.link.send(msg)
            except (OSError, ValueError):
                continue
            self._last_setpoint_wall = time.monotonic()
            self.guard_holds += 1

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

    def _close(self, code: int, reason: str) -> None:
        lat = np.asarray(self.latencies_us) if self.latencies_us else np.zeros(1)
        self.summary = {"exit_code": code, "reason": reason, "ticks": self.ticks,
                        "latency_p50_us": float(np.percentile(lat, 50)),
                        "latency_p99_us": float(np.percentile(lat, 99)),
                        "alerts": [a.text for a in self.alerts], "safety_holds": self.safety.holds,
                        "guard_holds": self.guard_holds,
                        "bad_packets": self.link.bad_packets, "log": str(self.log.path) if self.log else None}
        if self.log:
            self.log.metadata("result", self.summary)
            self.log.close()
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
