"""Offboard setpoint messages decoded with PX4's semantics (mavlink_receiver.cpp).

SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT: ``type_mask`` bits set mean "ignore" (0-2 position,
3-5 velocity, 6-8 acceleration, 9 force, 10 yaw, 11 yaw rate). Frames LOCAL_NED (1) and
BODY_NED (8) for the local message; in BODY_NED velocity is rotated by yaw only, acceleration
by the full attitude, and position is ignored. SET_ATTITUDE_TARGET: bits 0-2 ignore body
rates, bit 6 ignore thrust, bit 7 ignore attitude.
"""

from __future__ import annotations

import math

import numpy as np

from simulator.autopilot import AttitudeTarget, PositionTarget
from simulator.estimator import EstimatedState
from simulator.rotations import euler_from_matrix
from simulator.sitl.geo import GeoOrigin

FRAME_LOCAL_NED, FRAME_BODY_NED = 1, 8
FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_ALT_INT, FRAME_GLOBAL_TERRAIN_ALT_INT = 5, 6, 11
IGNORE_FORCE, IGNORE_YAW, IGNORE_YAW_RATE = 1 << 9, 1 << 10, 1 << 11


class SetpointError(ValueError):
    """A setpoint PX4 would drop; the message is sent as STATUSTEXT."""


def _group(mask: int, first_bit: int, values) -> np.ndarray | None:
    v = np.array([np.nan if mask & (1 << (first_bit + i)) else float(values[i]) for i in range(3)])
    return None if np.all(np.isnan(v)) else v


def _yaws(m) -> tuple[float | None, float | None]:
    yaw = None if m.type_mask & IGNORE_YAW or not math.isfinite(m.yaw) else float(m.yaw)
    rate = None if m.type_mask & IGNORE_YAW_RATE or not math.isfinite(m.yaw_rate) else float(m.yaw_rate)
    return yaw, rate


def _finish(pos, vel, acc, mask, m) -> PositionTarget:
    if acc is not None and mask & IGNORE_FORCE:
        raise SetpointError("offboard: force setpoints not supported")
    if pos is None and vel is None and acc is None:
        raise SetpointError("offboard: setpoint ignores every field (invalid)")
    yaw, rate = _yaws(m)
    return PositionTarget(pos=pos, vel=vel, acc=acc, yaw=yaw, yaw_rate=rate)


def position_target_local(m, est: EstimatedState) -> PositionTarget:
    mask = int(m.type_mask)
    frame = int(m.coordinate_frame)
    pos = _group(mask, 0, (m.x, m.y, m.z))
    vel = _group(mask, 3, (m.vx, m.vy, m.vz))
    acc = _group(mask, 6, (m.afx, m.afy, m.afz))
    if frame == FRAME_BODY_NED:
        pos = None
        yaw = est.euler[2]
        if vel is not None:
            c, s = math.cos(yaw), math.sin(yaw)
            vel = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]])
        if acc is not None:
            acc = est.rot @ acc
    elif frame != FRAME_LOCAL_NED:
        raise SetpointError(f"offboard: coordinate frame {frame} unsupported")
    return _finish(pos, vel, acc, mask, m)


def position_target_global(m, origin: GeoOrigin, home_down: float) -> PositionTarget:
    mask = int(m.type_mask)
    frame = int(m.coordinate_frame)
    if frame not in (FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_ALT_INT, FRAME_GLOBAL_TERRAIN_ALT_INT):
        raise SetpointError(f"offboard: coordinate frame {frame} unsupported")
    pos = None
    if not mask & 0x7:
        n, e, d = origin.to_local(m.lat_int / 1e7, m.lon_int / 1e7, float(m.alt))
        if frame != FRAME_GLOBAL_INT:  # altitude relative to home (terrain taken as home height)
            d = home_down - float(m.alt)
        pos = np.array([n, e, d])
    vel = _group(mask, 3, (m.vx, m.vy, m.vz))
    acc = _group(mask, 6, (m.afx, m.afy, m.afz))
    return _finish(pos, vel, acc, mask, m)


def attitude_target(m, hover_thrust: float) -> AttitudeTarget:
    mask = int(m.type_mask)
    thrust = hover_thrust if mask & (1 << 6) or not math.isfinite(m.thrust) else float(m.thrust)
    if not 0.0 <= thrust <= 1.0:
        raise SetpointError(f"offboard: thrust {thrust:g} outside [0, 1]")
    if not mask & (1 << 7):
        w, x, y, z = (float(v) for v in m.q)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not math.isfinite(n) or n < 1e-6:
            raise SetpointError("offboard: attitude quaternion invalid")
        w, x, y, z = w / n, x / n, y / n, z / n
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        return AttitudeTarget(thrust=thrust, euler=euler_from_matrix(rot))
    if (mask & 0x7) != 0x7:
        rates = [0.0 if mask & (1 << i) else float(v) for i, v in
                 enumerate((m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))]
        if not all(math.isfinite(r) for r in rates):
            raise SetpointError("offboard: body rates must be finite")
        return AttitudeTarget(thrust=thrust, rates=tuple(rates))
    raise SetpointError("offboard: attitude setpoint ignores attitude and rates (invalid)")
