"""What the autopilot accepts: flight modes, offboard setpoints and its parameters.

``simulator.autopilot`` re-exports these names beside the :class:`~simulator.autopilot.Autopilot`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

# |component| of a setpoint beyond which the autopilot refuses it: no vehicle flies it, and the loops'
# floats would overflow. Clients of the SITL meet tighter bounds first (simulator/sitl/input_limits.py).
SETPOINT_LIMIT = 1e6


class Mode(StrEnum):
    """Flight modes (their PX4 custom-mode numbers are in ``simulator/sitl/px4_modes.py``)."""

    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    OFFBOARD = "offboard"
    POSITION = "position"


@dataclass
class PositionTarget:
    """Offboard position/velocity/acceleration setpoint (NED); None fields are ignored."""

    pos: np.ndarray | None = None
    vel: np.ndarray | None = None
    acc: np.ndarray | None = None
    yaw: float | None = None
    yaw_rate: float | None = None


@dataclass
class AttitudeTarget:
    """Offboard attitude (roll, pitch, yaw rad) or body-rate setpoint plus thrust 0..1."""

    thrust: float
    euler: tuple[float, float, float] | None = None
    rates: tuple[float, float, float] | None = None


class InvalidSetpoint(ValueError):
    """A setpoint the autopilot refuses: an infinite, non-finite where NaN has no meaning, or absurd field."""


def _check3(name: str, v) -> None:
    """NaN components pass (not controlled); +-inf and magnitudes over SETPOINT_LIMIT do not."""
    if v is None:
        return
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else v
    lim = SETPOINT_LIMIT
    if abs(x) > lim or abs(y) > lim or abs(z) > lim:  # (False for NaN)
        raise InvalidSetpoint(f"setpoint {name} {[x, y, z]} is not finite or beyond {lim:g}")


def check_target(t: PositionTarget | AttitudeTarget) -> None:
    """Raise :class:`InvalidSetpoint` unless ``t`` can be flown without propagating inf or NaN.

    PositionTarget: NaN in pos/vel/acc means "not controlled", NaN or None yaw "keep the heading";
    AttitudeTarget: thrust, attitude and rates must be finite.
    """
    lim = SETPOINT_LIMIT
    if isinstance(t, PositionTarget):
        _check3("pos", t.pos)
        _check3("vel", t.vel)
        _check3("acc", t.acc)
        for name, a in (("yaw", t.yaw), ("yaw_rate", t.yaw_rate)):
            if a is not None and abs(a) > lim:
                raise InvalidSetpoint(f"setpoint {name} {a} is not finite or beyond {lim:g}")
        return
    if isinstance(t, AttitudeTarget):
        values = [t.thrust, *(t.euler or ()), *(t.rates or ())]
        if not all(math.isfinite(v) and abs(v) <= lim for v in values):
            raise InvalidSetpoint(f"attitude setpoint {t} is not finite or beyond {lim:g}")
        return
    raise InvalidSetpoint(f"not a setpoint: {type(t).__name__}")


@dataclass(frozen=True)
class AutopilotParams:
    """Mission and failsafe settings, each named after the PX4 parameter it stands for."""

    takeoff_alt: float = 2.5  # MIS_TAKEOFF_ALT (m)
    takeoff_speed: float = 1.5  # MPC_TKO_SPEED (m/s)
    land_speed: float = 0.7  # MPC_LAND_SPEED (m/s)
    rtl_alt: float = 10.0  # RTL_RETURN_ALT (m)
    offboard_loss_timeout: float = 1.0  # COM_OF_LOSS_T (s)
    disarm_after_land: float = 2.0  # COM_DISARM_LAND (s)
    land_trigger_time: float = 0.7  # LNDMC_TRIG_TIME (s): no descent and low thrust this long = landed
    idle_throttle: float = 0.05  # thrust fraction while armed on the ground
