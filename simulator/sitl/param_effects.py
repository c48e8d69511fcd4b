"""What setting a parameter does to the vehicle and the attacks (the table and encodings are params.py)."""

from __future__ import annotations

from dataclasses import replace

from simulator.autopilot import Autopilot
from simulator.sitl.state import SitlState

# autopilot parameter name (PX4's, then ArduCopter's) -> (AutopilotParams field, scale to SI units)
AUTOPILOT_FIELDS = {"MIS_TAKEOFF_ALT": ("takeoff_alt", 1.0), "COM_OF_LOSS_T": ("offboard_loss_timeout", 1.0),
                    "MPC_TKO_SPEED": ("takeoff_speed", 1.0), "MPC_LAND_SPEED": ("land_speed", 1.0),
                    "RTL_RETURN_ALT": ("rtl_alt", 1.0), "RTL_ALT": ("rtl_alt", 0.01),
                    "LAND_SPEED": ("land_speed", 0.01), "WPNAV_SPEED_UP": ("takeoff_speed", 0.01)}
SPEED_PARAMS = {"MPC_XY_CRUISE": 1.0, "WPNAV_SPEED": 0.01}  # horizontal speed limit, scale to m/s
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
        fld, scale = AUTOPILOT_FIELDS[name]
        set_autopilot_params(ap, **{fld: value * scale})
    elif name == "COM_DISARM_LAND":
        set_autopilot_params(ap, disarm_after_land=value if value >= 0 else NEVER)
    elif name in SPEED_PARAMS:
        set_horizontal_speed(ap, value * SPEED_PARAMS[name])
    elif state.on_param is not None:  # the dialect's own parameters (ArduPilot's SIM_*)
        why = state.on_param(name, value)
        if why is not None:
            params.put(name, old)
            return why
    return None
