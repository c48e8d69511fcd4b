"""What setting a parameter does to the vehicle and the attacks (the table and encodings are params.py)."""

from __future__ import annotations

from dataclasses import replace

from simulator.autopilot import Autopilot
from simulator.sitl.state import SitlState

# autopilot parameter name -> AutopilotParams field
AUTOPILOT_FIELDS = {"MIS_TAKEOFF_ALT": "takeoff_alt", "COM_OF_LOSS_T": "offboard_loss_timeout",
                    "MPC_TKO_SPEED": "takeoff_speed", "MPC_LAND_SPEED": "land_speed", "RTL_RETURN_ALT": "rtl_alt"}
NEVER = 1e9  # s: COM_DISARM_LAND < 0 means never disarm after landing


def set_autopilot_params(ap: Autopilot, **changes: float) -> None:
    ap.params = replace(ap.params, **changes)


def set_horizontal_speed(ap: Autopilot, value: float) -> None:
    """The position loop's horizontal speed limit (the airframe gains' ``max_vel_xy``)."""
    ap.g = replace(ap.g, max_vel_xy=float(value))


def apply_param(state: SitlState, name: str, value: float) -> str | None:
    """Validate and apply one parameter; None on success, else why it was refused (value unchanged)."""
    params, ap = state.params, state.sim.autopilot
    old = params[name]
    why = params.set(name, value)
    if why is not None:
        return why
    if name == "ATK_ENABLE":
        why = state.attacks.set_enable(value)
        if why is not None:
            params.put(name, old)
            return why
    elif name in AUTOPILOT_FIELDS:
        set_autopilot_params(ap, **{AUTOPILOT_FIELDS[name]: value})
    elif name == "COM_DISARM_LAND":
        set_autopilot_params(ap, disarm_after_land=value if value >= 0 else NEVER)
    elif name == "MPC_XY_CRUISE":
        set_horizontal_speed(ap, value)
    return None
