"""PX4 and ArduPilot flight modes: which autopilot a heartbeat is from, mode names, DO_SET_MODE params."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink

PX4 = "px4"
ARDUPILOT = "ardupilot"

# PX4 custom_mode = main << 16 | sub << 24 (see docs/design.md).
PX4_MODES = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "READY": (4, 1), "TAKEOFF": (4, 2),
    "HOLD": (4, 3), "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6), "ACRO": (5, 0),
    "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
PX4_AUTO = 4  # the main mode whose sub-modes are told apart
# ArduCopter custom_mode numbers.
APM_MODES = {"STABILIZE": 0, "ACRO": 1, "ALTHOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
             "LAND": 9, "POSHOLD": 16, "BRAKE": 17}
# What our generic names mean on each autopilot.
# "brake" is where a hand-back goes when "hold" is refused (ArduPilot's LOITER needs a good position).
_GENERIC = {PX4: {"offboard": "OFFBOARD", "hold": "HOLD", "land": "LAND", "takeoff": "TAKEOFF", "brake": "HOLD"},
            ARDUPILOT: {"offboard": "GUIDED", "hold": "LOITER", "land": "LAND", "takeoff": "GUIDED", "brake": "BRAKE"}}


def autopilot_kind(heartbeat: Any) -> str | None:
    """``px4`` / ``ardupilot`` for an autopilot heartbeat, None for anything else."""
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return PX4
    if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    return None


def mode_name(kind: str, custom_mode: int) -> str:
    """Flight-mode name from a heartbeat's custom_mode."""
    if kind == PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        for name, (mm, ss) in PX4_MODES.items():
            if mm == main and (ss == sub or (mm != PX4_AUTO and ss == 0)):
                return name
        return f"PX4({main},{sub})"
    for name, num in APM_MODES.items():
        if num == custom_mode:
            return name
    return f"APM({custom_mode})"


def generic_mode(kind: str, what: str) -> str:
    """The autopilot's name for offboard / hold / land / takeoff / brake."""
    return _GENERIC[kind][what]


def set_mode_params(kind: str, name: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE param1..3 for a mode name."""
    if kind == PX4:
        main, sub = PX4_MODES[name]
        return float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
    return float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(APM_MODES[name]), 0.0
