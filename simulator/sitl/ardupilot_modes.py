"""ArduCopter's flight modes: HEARTBEAT.custom_mode numbers, base_mode flags, and what each means here.

The ArduPilot front keeps the Copter mode number itself (``SitlState.front_mode``) and flies it with
the shared autopilot's modes (:data:`CORE_MODE`): GUIDED flies the last target it was given, LOITER
and BRAKE hold position, RTL returns and lands, LAND lands. STABILIZE is the boot mode; without RC
there is nothing to stabilise to, so it is refused in the air.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode

STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 4, 5, 6, 9, 17
# ArduCopter's mode numbers and names (mode.h); only EMULATED ones can be entered.
NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 7: "CIRCLE",
         9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW",
         19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
         25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
CORE_MODE = {STABILIZE: Mode.HOLD, GUIDED: Mode.HOLD, LOITER: Mode.HOLD, BRAKE: Mode.HOLD, RTL: Mode.RTL,
             LAND: Mode.LAND}
EMULATED = frozenset(CORE_MODE)
ARMABLE = frozenset({STABILIZE, GUIDED, LOITER, BRAKE})  # ArduCopter refuses to arm in RTL and LAND
NEEDS_POSITION = frozenset({GUIDED, LOITER, RTL, BRAKE})
GUIDED_CLASS = frozenset({GUIDED, LOITER, RTL, BRAKE, 3, 7, 16, 21, 23})  # base_mode carries GUIDED_ENABLED


def name(number: int) -> str:
    return NAMES.get(number, f"Mode({number})")


def base_mode(number: int, armed: bool) -> int:
    """HEARTBEAT.base_mode as ArduCopter fills it."""
    flags = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
             | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    if number in GUIDED_CLASS:
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags
