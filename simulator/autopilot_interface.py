"""What the autopilot accepts: flight modes, offboard setpoints and its parameters.

``simulator.autopilot`` re-exports these names beside the :class:`~simulator.autopilot.Autopilot`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np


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
