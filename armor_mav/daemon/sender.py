"""Everything the daemon sends: one lock (the hold-guard thread sends too), the tx log, and the setpoint encoders.

:func:`position_target` is the one place a position setpoint is encoded.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon.connection import AUTOPILOT_COMP_ID, MavlinkConnection
from armor_mav.daemon.recorder import FlightRecorder
from armor_mav.flightlog import LOG_ERROR, LOG_INFO, LOG_WARNING

_VEL = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_POS = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_ACC = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_YAW_RATE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# x, y, z and yaw used (as PX4 / MAVSDK set_position_ned)
POSITION_MASK = _VEL | _ACC | _YAW_RATE
# vx, vy, vz only
VELOCITY_MASK = _POS | _ACC | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | _YAW_RATE

SEVERITY = {"info": mavlink.MAV_SEVERITY_INFO, "notice": mavlink.MAV_SEVERITY_NOTICE,
            "warning": mavlink.MAV_SEVERITY_WARNING, "error": mavlink.MAV_SEVERITY_ERROR}
_LOG_LEVEL = {"info": LOG_INFO, "notice": LOG_INFO, "warning": LOG_WARNING, "error": LOG_ERROR}


def position_target(mav: Any, time_ms: int, target_system: int, sp: np.ndarray, yaw: float = 0.0) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED holding position ``sp`` (local NED, m) with heading ``yaw``."""
    return mav.set_position_target_local_ned_encode(
        time_ms, target_system, AUTOPILOT_COMP_ID, mavlink.MAV_FRAME_LOCAL_NED, POSITION_MASK,
        float(sp[0]), float(sp[1]), float(sp[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw, 0.0)


def still_target(mav: Any, time_ms: int, target_system: int) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED at zero velocity: proof of life before the position is known."""
    return mav.set_position_target_local_ned_encode(
        time_ms, target_system, AUTOPILOT_COMP_ID, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Sender:
    """Sends on the connection, logs what went out, and remembers when the last setpoint left."""

    def __init__(self, conn: MavlinkConnection, target_system: Callable[[], int], say: Callable[[str], None],
                 recorder: FlightRecorder) -> None:
        self.conn, self.mav, self.recorder = conn, conn.mav, recorder
        self._target, self._say = target_system, say
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self.sent_perf = 0.0  # perf_counter when the last send returned
        self.last_setpoint_wall = 0.0  # monotonic s of the last setpoint

    def now_ms(self) -> int:
        """Our boot time in ms, as MAVLink's time_boot_ms (wraps at 32 bits)."""
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def send(self, msg: Any) -> None:
        """Send one message, then log it (a failed send is reported, not raised)."""
        try:
            with self._lock:
                self.conn.send(msg)
        except (OSError, ValueError) as e:
            self._say(f"send failed: {e}")
            return
        self.sent_perf = time.perf_counter()
        self.recorder.sent(msg)

    def position(self, sp: np.ndarray, yaw: float = 0.0) -> None:
        self.send(position_target(self.mav, self.now_ms(), self._target(), sp, yaw))
        self.last_setpoint_wall = time.monotonic()

    def still(self) -> None:
        self.send(still_target(self.mav, self.now_ms(), self._target()))
        self.last_setpoint_wall = time.monotonic()

    def position_unlogged(self, sp: np.ndarray) -> bool:
        """A position setpoint from another thread (the guard): not logged; False when the send failed."""
        msg = position_target(self.mav, self.now_ms(), self._target(), sp)
        try:
            with self._lock:
                self.conn.send(msg)
        except (OSError, ValueError):
            return False
        self.last_setpoint_wall = time.monotonic()
        return True

    def statustext(self, text: str, severity: str = "info") -> None:
        """Tell the GCS (through the autopilot), the console and the log."""
        self.send(self.mav.statustext_encode(SEVERITY[severity], text.encode()[:50]))
        self._say(text)
        self.recorder.text(text, _LOG_LEVEL.get(severity, LOG_ERROR))

    def heartbeat(self) -> None:
        """Our HEARTBEAT: an onboard controller, no autopilot of its own."""
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, mavlink.MAV_STATE_ACTIVE))
