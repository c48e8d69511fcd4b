"""What the SITL accepts from a client: a value outside these bounds is refused, never flown.

The bounds are far beyond what any multicopter this SITL flies can do (the x500 tops out at
5 m/s in its position loop and under 1 g of horizontal acceleration), so no real client meets
them; they exist so that a forged or corrupted number cannot steer the vehicle or overflow the
controller's floats. Within them, the autopilot's own limits (speed, tilt, rates) apply, as in PX4.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

MAX_SETPOINT_DISTANCE = 10_000.0  # m: a position setpoint or goto target farther from the local origin is refused
MAX_REPOSITION = 10_000.0  # m: a DO_REPOSITION target farther than this from the vehicle is refused
MAX_SETPOINT_SPEED = 50.0  # m/s: norm of a velocity setpoint
MAX_SETPOINT_ACCEL = 50.0  # m/s^2: norm of an acceleration setpoint (about 5 g)
MAX_BODY_RATE = 35.0  # rad/s (2000 deg/s): each body rate of SET_ATTITUDE_TARGET, and a yaw-rate setpoint

MAX_DATAGRAM_IN = 4096  # bytes: a longer datagram is dropped unread (a MAVLink 2 frame is at most 280 bytes)
MAX_DATAGRAMS_PER_PASS = 64  # datagrams read from one link between two physics chunks at most
RECEIVE_SHARE = 0.5  # at most this share of wall time goes to reading and handling input under a flood
RECEIVE_BURST = 0.01  # wall s of receive work one pass may spend when the budget is full


def norm(values: Iterable[float]) -> float:
    """Euclidean norm of the components that are not NaN (NaN: a component the type mask ignores)."""
    return math.sqrt(sum(v * v for v in values if v == v))
