"""What the daemon knows about the vehicle, updated from the autopilot's messages by :meth:`VehicleState.update`.

A flight-mode change is believed only once ``mode_heartbeats`` (``MODE_HEARTBEATS``) heartbeats in a row
show it (the first heartbeat's mode is taken as it is): one odd heartbeat can neither make the daemon
yield nor confirm a mode it asked for. Autopilots send a heartbeat
at once on a mode change and then at 1 Hz, so a change is believed up to a heartbeat period after it.

An autopilot reboot shows as its frame sequence starting again and its clock going back; each such
sign is kept for ``REBOOT_SIGN_S`` (:meth:`VehicleState.reboot_suspected`), so that a mode change
that comes with one (the rebooted autopilot's boot mode) is reported as the reboot it is.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink

from armor_mav import evidence as ev
from armor_mav.daemon.autopilot_modes import ARDUPILOT, PX4, autopilot_kind, mode_name
from armor_mav.daemon.connection import AUTOPILOT_COMP_ID
from armor_mav.daemon.geodesy import ned_from_geodetic
from armor_mav.daemon.records import GroundTruthRecord
from armor_mav.observation import build_evidence

TRUTH_MESSAGES = ("HIL_STATE_QUATERNION", "SIM_STATE", "SIMSTATE")  # SIMSTATE: ArduPilot SITL's truth
# Streams whose time_boot_ms must run forward: the ones a control tick is built from.
CLOCKED = ("LOCAL_POSITION_NED", "ATTITUDE")
# The sensor messages E_t is built from (the latest of each is kept), the first present of each group used.
EVIDENCE_MESSAGES = ("OPTICAL_FLOW_RAD", "OPTICAL_FLOW", "HIGHRES_IMU", "SCALED_IMU", "GPS_RAW_INT", "ALTITUDE",
                     "ESTIMATOR_STATUS", "EKF_STATUS_REPORT")
HIGHRES_MAG = mavlink.HIGHRES_IMU_UPDATED_XMAG | mavlink.HIGHRES_IMU_UPDATED_YMAG | mavlink.HIGHRES_IMU_UPDATED_ZMAG
STATUSTEXT_LEN = 50  # chars in one STATUSTEXT
MAX_OPEN_TEXTS = 8  # chunked texts kept while waiting for their last chunk
MODE_HEARTBEATS = 2  # heartbeats in a row that must show a new flight mode before the daemon believes it
REBOOT_SIGN_S = 5.0  # a sign of an autopilot reboot counts this long
SEQ_RESTART_BELOW = 8  # a frame sequence number this low ...
SEQ_RESTART_GAP = 32  # ... that skips more frames than this (mod 256) is a sequence starting again
MAX_STAMP_AGE_S = 60.0  # a sensor stamp further from the tick than this is on another clock: use arrival times


@dataclass
class ClockGate:
    """Accepts a stream's ``time_boot_ms`` only while it runs forward without a jump.

    A stamp earlier than the last accepted one, or more than ``max_jump_ms`` after it, is refused and
    counted: one forged message can neither rewind nor fast-forward the daemon's clock. A clock that
    really restarted (an autopilot reboot) or jumped shows as ``resync_after`` refused stamps in a
    row that run forward among themselves; the gate then adopts the new clock and counts a restart
    when it went backwards.
    """

    max_jump_ms: int = 10_000
    resync_after: int = 30
    last_ms: int | None = None
    refused: int = 0
    went_back: int = 0  # refused stamps earlier than the last accepted one
    restarts: int = 0
    _candidate_ms: int | None = None
    _candidate_run: int = 0

    def accept(self, t_ms: int) -> bool:
        if self.last_ms is None or 0 <= t_ms - self.last_ms <= self.max_jump_ms:
            self.last_ms, self._candidate_ms, self._candidate_run = t_ms, None, 0
            return True
        self.refused += 1
        self.went_back += t_ms < self.last_ms
        in_line = self._candidate_ms is not None and 0 <= t_ms - self._candidate_ms <= self.max_jump_ms
        self._candidate_run = self._candidate_run + 1 if in_line else 1
        self._candidate_ms = t_ms
        if self._candidate_run < self.resync_after:
            return False
        if t_ms < self.last_ms:
            self.restarts += 1
        self.last_ms, self._candidate_ms, self._candidate_run = t_ms, None, 0
        return True


@dataclass
class VehicleState:
    sysid: int | None = None
    kind: str | None = None  # px4 / ardupilot
    mode: str = ""  # the flight mode believed: shown by two heartbeats in a row
    mode_before: str = ""  # the mode believed before the last heartbeat
    custom_mode: int = 0  # of ``mode``
    mode_heartbeats: int = MODE_HEARTBEATS  # heartbeats in a row that must show a new mode
    mode_pending: str = ""  # a new mode the last heartbeats showed, not believed yet
    mode_pending_run: int = 0  # how many heartbeats in a row showed it
    modes_unconfirmed: int = 0  # heartbeats whose mode was not (yet) believed
    shown_mode: str = ""  # the mode the last heartbeat showed, believed or not
    armed: bool = False
    last_heartbeat: float = 0.0  # monotonic s
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    local: Any = None  # LOCAL_POSITION_NED
    local_rx: float = 0.0  # perf_counter s when it arrived
    attitude: Any = None  # ATTITUDE
    home: tuple[float, float, float] | None = None  # lat, lon (deg), alt (m AMSL)
    origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN
    heartbeats: int = 0
    peer: Any = None  # the address the autopilot's first heartbeat came from (UDP server links)
    wrong_sender: int = 0  # messages in the autopilot's name from another address, refused
    seq_restarts: int = 0  # times the autopilot's frame sequence started again
    reboot_sign: str = ""  # the latest sign of an autopilot reboot
    reboot_sign_at: float = -math.inf  # when it was seen (monotonic s)
    _seq: int | None = None  # the autopilot's last frame sequence number
    clocks: dict[str, ClockGate] = field(default_factory=lambda: {t: ClockGate() for t in CLOCKED})
    sensors: dict[str, tuple[Any, float]] = field(default_factory=dict)  # E_t's messages: (latest, arrival s)
    texts: int = 0  # STATUSTEXTs received from the autopilot, chunks joined
    last_text: str = ""  # the latest of them
    new_text: str | None = None  # the text the last STATUSTEXT completed (None: a chunk of one still coming)
    _chunks: dict[int, dict[int, str]] = field(default_factory=dict)  # MAVLink 2 STATUSTEXT id -> seq -> part

    def from_autopilot(self, msg: Any) -> bool:
        """The message is from our autopilot: its system and component, and the address it was found at."""
        if self.sysid is None or msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != AUTOPILOT_COMP_ID:
            return False
        if self.peer is not None and getattr(msg, "_armor_addr", None) != self.peer:
            self.wrong_sender += 1
            return False
        return True

    @property
    def clock_refused(self) -> int:
        """Telemetry refused because its time_boot_ms went back or jumped."""
        return sum(g.refused for g in self.clocks.values())

    @property
    def clock_restarts(self) -> int:
        """Times the autopilot's clock was seen to start again (a reboot)."""
        return max(g.restarts for g in self.clocks.values())

    def reboot_suspected(self, within_s: float = REBOOT_SIGN_S) -> bool:
        """A sign of an autopilot reboot (sequence or clock starting again) came within the last ``within_s``."""
        return time.monotonic() - self.reboot_sign_at <= within_s

    def _reboot_signs(self, msg: Any, gate: ClockGate | None, went_back: int) -> None:
        """Note the frame sequence starting again, or a clocked stamp that went back."""
        seq = msg.get_seq()
        if self._seq is not None and seq < SEQ_RESTART_BELOW and (seq - self._seq) % 256 > SEQ_RESTART_GAP:
            self.seq_restarts += 1
            self._sign(f"frame sequence started again ({self._seq} -> {seq})")
        self._seq = seq
        if gate is not None and gate.went_back > went_back:
            self._sign(f"{msg.get_type()} time_boot_ms went back to {int(msg.time_boot_ms)} ms")

    def _sign(self, what: str) -> None:
        self.reboot_sign, self.reboot_sign_at = what, time.monotonic()

    def discover(self, hb: Any, want_sysid: int | None = None) -> bool:
        """Adopt the first autopilot heartbeat (compid 1, PX4 or ArduPilot, of ``want_sysid`` if given)."""
        if self.sysid is not None or hb.get_srcComponent() != AUTOPILOT_COMP_ID:
            return False
        if want_sysid is not None and hb.get_srcSystem() != want_sysid:
            return False
        kind = autopilot_kind(hb)
        if kind is None:
            return False
        self.sysid, self.kind = hb.get_srcSystem(), kind
        self.peer = getattr(hb, "_armor_addr", None)
        return True

    def update(self, msg: Any) -> bool:
        """Take in one message; False (and nothing changed) unless it came from our autopilot and, for
        the tick's streams, its clock runs forward."""
        if not self.from_autopilot(msg):
            return False
        mtype = msg.get_type()
        gate = self.clocks.get(mtype)
        went_back = gate.went_back if gate is not None else 0
        accepted = gate is None or gate.accept(int(msg.time_boot_ms))
        self._reboot_signs(msg, gate, went_back)
        if not accepted:
            return False
        if mtype == "LOCAL_POSITION_NED":
            self.local, self.local_rx = msg, time.perf_counter()
        elif mtype == "ATTITUDE":
            self.attitude = msg
        elif mtype == "HEARTBEAT":
            self._heartbeat(msg)
        elif mtype == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif mtype == "HOME_POSITION":
            self.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            self.origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
        elif mtype in EVIDENCE_MESSAGES:
            self.sensors[mtype] = (msg, time.perf_counter())
        elif mtype == "STATUSTEXT":
            self.new_text = self._join_chunks(msg)
            if self.new_text is not None:
                self.texts += 1
                self.last_text = self.new_text
        return True

    def _join_chunks(self, msg: Any) -> str | None:
        """A text longer than one STATUSTEXT comes in chunks sharing an ``id``; the last is shorter than the
        field. Returns the whole text once complete, else None."""
        text, sid = statustext(msg), getattr(msg, "id", 0)
        if not sid:
            return text
        parts = self._chunks.setdefault(sid, {})
        parts[int(msg.chunk_seq)] = text
        if len(text) >= STATUSTEXT_LEN:
            while len(self._chunks) > MAX_OPEN_TEXTS:  # chunks whose end was lost
                self._chunks.pop(next(iter(self._chunks)))
            return None
        del self._chunks[sid]
        return "".join(parts[k] for k in sorted(parts))

    def _sensor(self, *names: str, t_s: float, stamped: bool = True) -> tuple[Any, float] | tuple[None, None]:
        """The latest of the first of ``names`` received, and its age (s) at autopilot time ``t_s`` (``stamped``
        False: from its arrival, for a stamp known to be on another clock)."""
        for name in names:
            got = self.sensors.get(name)
            if got is None:
                continue
            msg, rx = got
            if not stamped:
                age = None
            elif hasattr(msg, "time_boot_ms"):
                age = t_s - msg.time_boot_ms / 1e3
            else:
                age = t_s - msg.time_usec / 1e6 if hasattr(msg, "time_usec") else None
            if age is None or not -1.0 <= age <= MAX_STAMP_AGE_S:  # no stamp, or a UNIX-epoch one
                age = time.perf_counter() - rx
            return msg, max(0.0, age)
        return None, None

    def evidence(self, t_s: float) -> np.ndarray:
        """E_t (:mod:`armor_mav.observation`) from the latest sensor messages, ages at autopilot time ``t_s``."""
        nan = math.nan
        src: dict[str, Any] = {}
        att = self.attitude
        m, age = self._sensor("OPTICAL_FLOW_RAD", t_s=t_s)
        if m is not None:
            ok = m.quality > 0 and m.distance > 0
            vx, vy = ev.flow_body_velocity(m.integrated_x, m.integrated_y, m.integration_time_us, m.distance) \
                if ok else (nan, nan)
            src["flow"] = ((vx, vy, m.distance, m.quality / ev.QUALITY_MAX), age)
        elif self.kind == ARDUPILOT and att is not None:  # ArduPilot streams OPTICAL_FLOW, in its own units...
            m, age = self._sensor("OPTICAL_FLOW", t_s=t_s, stamped=False)  # ...with milliseconds in time_usec
            if m is not None:
                ok = m.quality > 0 and m.ground_distance > 0
                vx, vy = ev.flow_body_velocity_ardupilot(m.flow_comp_m_x, m.flow_comp_m_y, m.ground_distance,
                                                         att.roll, att.pitch) if ok else (nan, nan)
                src["flow"] = ((vx, vy, m.ground_distance, m.quality / ev.QUALITY_MAX), age)
        m, age = self._sensor("HIGHRES_IMU", "SCALED_IMU", t_s=t_s)
        if m is not None:
            if m.get_type() == "HIGHRES_IMU":
                imu = (m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro)
                mag = (m.xmag, m.ymag, m.zmag) if m.fields_updated & HIGHRES_MAG == HIGHRES_MAG else None
            else:  # SCALED_IMU: mG, mrad/s, mgauss
                g = 9.80665e-3
                imu = (m.xacc * g, m.yacc * g, m.zacc * g, m.xgyro * 1e-3, m.ygyro * 1e-3, m.zgyro * 1e-3)
                mag = (m.xmag, m.ymag, m.zmag)
            src["imu"] = (imu, age)
            if mag is not None and att is not None:
                src["mag"] = ((ev.heading_from_mag(mag, att.roll, att.pitch),), age)
        ref = self.reference()
        m, age = self._sensor("GPS_RAW_INT", t_s=t_s)
        if m is not None and ref is not None:
            if m.fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX:
                n, e, d = ned_from_geodetic(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3, ref).tolist()
                vn, ve = ev.gps_velocity_ned(m.vel, m.cog)
            else:
                n = e = d = vn = ve = nan
            src["gps"] = ((n, e, d, vn, ve), age)
        m, age = self._sensor("ALTITUDE", t_s=t_s)
        if m is not None and ref is not None:
            src["baro"] = ((-(m.altitude_monotonic - ref[2]),), age)  # PX4: the barometer's altitude (AMSL)
        m, age = self._sensor("ESTIMATOR_STATUS", "EKF_STATUS_REPORT", t_s=t_s)
        if m is not None:
            if m.get_type() == "ESTIMATOR_STATUS":
                src["ekf"] = (ev.ekf_values(m.vel_ratio, m.pos_horiz_ratio, m.pos_vert_ratio, m.hagl_ratio, m.flags),
                              age)
            else:  # ArduPilot: normalised innovations in the *_variance fields
                glitch = 1.0 if m.flags & apm.EKF_GPS_GLITCHING else 0.0
                src["ekf"] = ((m.velocity_variance, m.pos_horiz_variance, m.pos_vert_variance,
                               m.terrain_alt_variance, glitch), age)
        return build_evidence(**src)

    def _heartbeat(self, hb: Any) -> None:
        self.mode_before = self.mode
        custom = int(hb.custom_mode)
        name = mode_name(self.kind or PX4, custom)
        self.shown_mode = name
        run = self.mode_pending_run + 1 if name == self.mode_pending else 1
        if not self.heartbeats or name == self.mode or run >= self.mode_heartbeats:
            self.mode, self.custom_mode, self.mode_pending, self.mode_pending_run = name, custom, "", 0
        else:
            self.mode_pending, self.mode_pending_run = name, run
            self.modes_unconfirmed += 1
        self.armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.last_heartbeat = time.monotonic()
        self.heartbeats += 1

    def telemetry_age(self) -> float:
        """Wall seconds since the last LOCAL_POSITION_NED (inf before the first)."""
        return time.perf_counter() - self.local_rx if self.local_rx else math.inf

    def heartbeat_age(self) -> float:
        return time.monotonic() - self.last_heartbeat if self.last_heartbeat else math.inf

    def has_telemetry(self) -> bool:
        """Both messages a control tick needs have arrived."""
        return self.local is not None and self.attitude is not None

    def position(self) -> np.ndarray | None:
        lp = self.local
        return None if lp is None else np.array([lp.x, lp.y, lp.z], dtype=float)

    def in_air(self) -> bool:
        if self.landed_state:
            return self.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND
        lp = self.local
        return self.armed and lp is not None and -lp.z > 0.5

    def reference(self) -> tuple[float, float, float] | None:
        """The geodetic point that local NED is relative to (origin, else home)."""
        return self.origin or self.home


def statustext(m: Any) -> str:
    """A STATUSTEXT's text as a str, without the padding."""
    return (m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")).rstrip("\0")


def decode_truth(m: Any, ref: tuple[float, float, float] | None) -> GroundTruthRecord | None:
    """Simulation truth (HIL_STATE_QUATERNION, SIM_STATE or ArduPilot's SIMSTATE) in local NED; None without a
    reference point. SIMSTATE carries no altitude and no velocity: those are NaN (null in the log)."""
    if m.get_type() == "HIL_STATE_QUATERNION":
        lat, lon, alt = m.lat / 1e7, m.lon / 1e7, m.alt / 1e3
        w, x, y, z = m.attitude_quaternion
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        vel = [m.vx / 100, m.vy / 100, m.vz / 100]
    elif m.get_type() == "SIMSTATE":  # lat/lng in degE7, attitude in rad
        lat, lon, alt = m.lat / 1e7, m.lng / 1e7, math.nan
        roll, pitch, yaw = m.roll, m.pitch, m.yaw
        vel = [math.nan] * 3
    else:
        lat, lon, alt = m.lat, m.lon, m.alt
        roll, pitch, yaw = m.roll, m.pitch, m.yaw
        vel = [m.vn, m.ve, m.vd]
    if ref is None:
        return None
    ned = ned_from_geodetic(lat, lon, alt, ref)
    return GroundTruthRecord(m.get_type(), ned.tolist(), vel, [roll, pitch, yaw], lat, lon, alt)
