"""MAVLink telemetry log (``.tlog``: 8-byte big-endian UNIX microseconds + one raw frame, repeated) ->
:class:`~armor_mav.log_import.common.Source`, read with pymavlink's ``mavutil``.

The messages go, in file order, through the daemon's own :class:`~armor_mav.daemon.vehicle_state.VehicleState`
(only the autopilot's: the first PX4/ArduPilot heartbeat's system, component 1) and
:class:`~armor_mav.daemon.tick.TickTrigger`, so the ticks pair LOCAL_POSITION_NED with ATTITUDE and E_t is built
from OPTICAL_FLOW_RAD, HIGHRES_IMU, GPS_RAW_INT, ALTITUDE and ESTIMATOR_STATUS exactly as the daemon does.
Times are the autopilot's (``time_boot_ms``); messages without a stamp take that of the latest tick stream.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon.tick import TickTrigger
from armor_mav.daemon.vehicle_state import TRUTH_MESSAGES, VehicleState, decode_truth, statustext
from armor_mav.log_import.common import Series, Source, syslog_level
from armor_mav.log_import.ulog import vehicle_type_name
from armor_mav.observation import CONTROL_HZ, EVIDENCE_DIM

WANTED = ("LOCAL_POSITION_NED", "ATTITUDE", "HIGHRES_IMU", "GPS_RAW_INT", "OPTICAL_FLOW_RAD", "ESTIMATOR_STATUS")


def messages(path: str | Path) -> list[Any]:
    """Every message of a tlog, in file order, each with its ``_timestamp`` (UNIX s)."""
    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    out = []
    try:
        while (m := conn.recv_match()) is not None:
            if m.get_type() != "BAD_DATA":
                out.append(m)
    finally:
        conn.close()
    return out


def read(path: str | Path, hz: float = CONTROL_HZ) -> Source:
    """A tlog's content; what it lacks is listed in ``missing``."""
    path = Path(path)
    state, trigger = VehicleState(), TickTrigger(hz)
    ticks: list[tuple[float, tuple, tuple, tuple, np.ndarray]] = []
    fixes, truth, texts, params, seen = [], [], [], {}, set()
    info: dict[str, Any] = {}
    now = math.nan  # the autopilot time of the latest tick stream
    for m in messages(path):
        mtype = m.get_type()
        if mtype == "HEARTBEAT" and state.sysid is None:
            state.discover(m)
        if not state.update(m):
            continue
        seen.add(mtype)
        due: tuple = ()
        if mtype == "LOCAL_POSITION_NED":
            now = m.time_boot_ms / 1e3
            due = trigger.on_local(m, state.attitude)
        elif mtype == "ATTITUDE":
            now = max(now, m.time_boot_ms / 1e3) if math.isfinite(now) else m.time_boot_ms / 1e3
            due = trigger.on_attitude(m)
        elif mtype == "HEARTBEAT" and "autopilot" not in info:
            info.update(autopilot={mavlink.MAV_AUTOPILOT_PX4: "PX4", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
                        .get(m.autopilot, str(m.autopilot)), mav_type=m.type, vehicle_type=vehicle_type_name(m.type),
                        sysid=state.sysid)
        elif mtype == "AUTOPILOT_VERSION":
            v = m.flight_sw_version
            info["version"] = f"{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"
        elif mtype == "PARAM_VALUE":
            params[str(m.param_id).strip("\0")] = m.param_value
        elif mtype == "GPS_RAW_INT" and m.fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX and math.isfinite(now):
            fixes.append((now, m.lat / 1e7, m.lon / 1e7, m.alt / 1e3))
        elif mtype == "STATUSTEXT" and state.new_text is not None and math.isfinite(now):
            texts.append((now, syslog_level(m.severity), state.new_text or statustext(m)))
        elif mtype in TRUTH_MESSAGES and math.isfinite(now):
            rec = decode_truth(m, state.reference())
            if rec is not None:
                truth.append((now, *rec.pos, *rec.vel, *rec.euler, rec.lat, rec.lon, rec.alt))
        for lp in due:
            att = state.attitude
            t = lp.time_boot_ms / 1e3
            ticks.append((t, (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz), (att.roll, att.pitch, att.yaw),
                          (att.rollspeed, att.pitchspeed, att.yawspeed), state.evidence(t)))
    if state.sysid is None:
        raise ValueError(f"{path}: no PX4 or ArduPilot heartbeat: not a telemetry log of an autopilot")
    t = np.array([k[0] for k in ticks])
    src = Source("tlog", path, Series(t, np.array([k[1] for k in ticks]).reshape(len(t), 6), "LOCAL_POSITION_NED"),
                 Series(t, np.array([k[2] for k in ticks]).reshape(len(t), 3), "ATTITUDE"),
                 rates=Series(t, np.array([k[3] for k in ticks]).reshape(len(t), 3), "ATTITUDE"),
                 tick_evidence=np.array([k[4] for k in ticks]).reshape(len(t), EVIDENCE_DIM))
    if fixes:
        src.fix = Series([f[0] for f in fixes], [f[1:] for f in fixes], "GPS_RAW_INT")
    if truth:
        src.truth = Series([r[0] for r in truth], [r[1:] for r in truth], "truth")
    src.texts, src.parameters = texts, params
    src.info = {"autopilot": "unknown", **info}
    src.missing = [w for w in WANTED if w not in seen]
    if not truth:
        src.missing.append("HIL_STATE_QUATERNION / SIM_STATE (no ground truth)")
    return src
