"""PX4's flight-mode encoding in HEARTBEAT.custom_mode and its mapping to our autopilot modes.

PX4 packs ``main_mode`` into byte 2 and ``sub_mode`` into byte 3 of ``custom_mode``:
``custom_mode = (main << 16) | (sub << 24)``.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode

# PX4 main modes (px4_custom_mode.h; not in the MAVLink dialect)
MANUAL, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, STABILIZED = 1, 2, 3, 4, 5, 6, 7
# PX4 AUTO sub-modes
AUTO_READY, AUTO_TAKEOFF, AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = 1, 2, 3, 4, 5, 6

# MAV_MODE_FLAG bits
CUSTOM_MODE_ENABLED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
AUTO_ENABLED = mavlink.MAV_MODE_FLAG_AUTO_ENABLED
GUIDED_ENABLED = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
STABILIZE_ENABLED = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
MANUAL_INPUT_ENABLED = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
SAFETY_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED

MODE_TO_PX4: dict[Mode, tuple[int, int]] = {
    Mode.HOLD: (AUTO, AUTO_LOITER),
    Mode.TAKEOFF: (AUTO, AUTO_TAKEOFF),
    Mode.LAND: (AUTO, AUTO_LAND),
    Mode.RTL: (AUTO, AUTO_RTL),
    Mode.OFFBOARD: (OFFBOARD, 0),
    Mode.POSITION: (POSCTL, 0),
}
PX4_TO_MODE = {v: k for k, v in MODE_TO_PX4.items()}

PX4_NAMES = {
    (MANUAL, 0): "MANUAL", (ALTCTL, 0): "ALTCTL", (POSCTL, 0): "POSCTL", (ACRO, 0): "ACRO",
    (OFFBOARD, 0): "OFFBOARD", (STABILIZED, 0): "STABILIZED", (AUTO, AUTO_READY): "AUTO.READY",
    (AUTO, AUTO_TAKEOFF): "AUTO.TAKEOFF", (AUTO, AUTO_LOITER): "AUTO.LOITER", (AUTO, AUTO_MISSION): "AUTO.MISSION",
    (AUTO, AUTO_RTL): "AUTO.RTL", (AUTO, AUTO_LAND): "AUTO.LAND",
}


def custom_mode(mode: Mode) -> int:
    main, sub = MODE_TO_PX4[mode]
    return (main << 16) | (sub << 24)


def decode_custom_mode(value: int) -> tuple[int, int]:
    """(main, sub) from a PX4 custom_mode."""
    value = int(value) & 0xFFFFFFFF
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


def base_mode(mode: Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 fills it: custom-mode flag, mode-class flags, armed bit."""
    flags = CUSTOM_MODE_ENABLED
    if mode == Mode.POSITION:
        flags |= MANUAL_INPUT_ENABLED | STABILIZE_ENABLED | GUIDED_ENABLED
    else:
        flags |= AUTO_ENABLED | GUIDED_ENABLED | STABILIZE_ENABLED
    if armed:
        flags |= SAFETY_ARMED
    return flags


def mode_from_px4(main: int, sub: int) -> Mode | None:
    """Our autopilot mode for a PX4 (main, sub) pair; None if we do not emulate it."""
    if main == AUTO and sub == 0:  # PX4 takes AUTO without a sub-mode as MISSION
        sub = AUTO_MISSION
    return PX4_TO_MODE.get((main, sub))


def px4_name(main: int, sub: int) -> str:
    return PX4_NAMES.get((main, sub), f"main {main} sub {sub}")
