"""What the daemon knows about the vehicle, updated from the autopilot's messages by :meth:`VehicleState.update`."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon.autopilot_modes import PX4, autopilot_kind, mode_name
from armor_mav.daemon.connection import AUTOPILOT_COMP_ID
from armor_mav.daemon.geodesy import ned_from_geodetic
from armor_mav.daemon.records import GroundTruthRecord

TRUTH_MESSAGES = ("HIL_STATE_QUATERNION", "SIM_STATE")


@dataclass
class VehicleState:
    sysid: int | None = None
    kind: str | None = None  # px4 / ardupilot
    mode: str = ""
    mode_before: str = ""  # the mode before the last heartbeat
    custom_mode: int = 0
    armed: bool = False
    last_heartbeat: float = 0.0  # monotonic s
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    local: Any = None  # LOCAL_POSITION_NED
    local_rx: float = 0.0  # perf_counter s when it arrived
    attitude: Any = None  # ATTITUDE
    home: tuple[float, float, float] | None = None  # lat, lon (deg), alt (m AMSL)
    origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN
    heartbeats: int = 0

    def from_autopilot(self, msg: Any) -> bool:
        return self.sysid is not None and msg.get_srcSystem() == self.sysid and \
            msg.get_srcComponent() == AUTOPILOT_COMP_ID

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
        return True

    def update(self, msg: Any) -> bool:
        """Take in one message; False (and nothing changed) unless it came from our autopilot."""
        if not self.from_autopilot(msg):
            return False
        mtype = msg.get_type()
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
        return True

    def _heartbeat(self, hb: Any) -> None:
        self.mode_before = self.mode
        self.custom_mode = int(hb.custom_mode)
        self.mode = mode_name(self.kind or PX4, self.custom_mode)
        self.armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        self.last_heartbeat = time.monotonic()
        self.heartbeats += 1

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


def decode_truth(m: Any, ref: tuple[float, float, float] | None) -> GroundTruthRecord | None:
    """Simulation truth (HIL_STATE_QUATERNION or SIM_STATE) in local NED; None without a reference point."""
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
        return None
    ned = ned_from_geodetic(lat, lon, alt, ref)
    return GroundTruthRecord(m.get_type(), ned.tolist(), vel, [roll, pitch, yaw], lat, lon, alt)
