"""Offboard setpoint messages decoded with PX4's semantics (mavlink_receiver.cpp).

SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT: ``type_mask`` bits set mean "ignore" (0-2 position,
3-5 velocity, 6-8 acceleration, 10 yaw, 11 yaw rate); bit 9 means the acceleration is a force.
Frames LOCAL_NED and BODY_NED for the local message; in BODY_NED velocity is rotated by yaw only,
acceleration by the full attitude, and position is ignored. SET_ATTITUDE_TARGET: bits 0-2 ignore body
rates, bit 6 ignore thrust, bit 7 ignore attitude.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import AttitudeTarget, PositionTarget
from simulator.estimator import EstimatedState
from simulator.rotations import euler_from_matrix
from simulator.sitl.geo import GeoOrigin

M = mavlink
GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
# POSITION_TARGET_TYPEMASK "ignore" bits of each x/y/z group
POS_BITS = (M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
            M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VEL_BITS = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
            M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
ACC_BITS = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
            M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
IGNORE_POSITION = POS_BITS[0] | POS_BITS[1] | POS_BITS[2]
# ATTITUDE_TARGET_TYPEMASK "ignore" bits of the body roll, pitch and yaw rates
RATE_BITS = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
             M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
IGNORE_BODY_RATES = RATE_BITS[0] | RATE_BITS[1] | RATE_BITS[2]


class SetpointError(ValueError):
    """A setpoint PX4 would drop; the message is sent as STATUSTEXT."""


def _group(mask: int, bits: tuple[int, int, int], values) -> np.ndarray | None:
    v = np.array([np.nan if mask & bit else float(value) for bit, value in zip(bits, values, strict=True)])
    return None if np.all(np.isnan(v)) else v


def _yaws(m) -> tuple[float | None, float | None]:
    mask = m.type_mask
    yaw = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE or not math.isfinite(m.yaw) else float(m.yaw)
    ignore_rate = mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    rate = None if ignore_rate or not math.isfinite(m.yaw_rate) else float(m.yaw_rate)
    return yaw, rate


def _finish(pos, vel, acc, mask, m) -> PositionTarget:
    if acc is not None and mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
        raise SetpointError("offboard: force setpoints not supported")
    if pos is None and vel is None and acc is None:
        raise SetpointError("offboard: setpoint ignores every field (invalid)")
    yaw, rate = _yaws(m)
    return PositionTarget(pos=pos, vel=vel, acc=acc, yaw=yaw, yaw_rate=rate)


def position_target_local(m, est: EstimatedState) -> PositionTarget:
    mask = int(m.type_mask)
    frame = int(m.coordinate_frame)
    pos = _group(mask, POS_BITS, (m.x, m.y, m.z))
    vel = _group(mask, VEL_BITS, (m.vx, m.vy, m.vz))
    acc = _group(mask, ACC_BITS, (m.afx, m.afy, m.afz))
    if frame == M.MAV_FRAME_BODY_NED:
        pos = None
        yaw = est.euler[2]
        if vel is not None:
            c, s = math.cos(yaw), math.sin(yaw)
            vel = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]])
        if acc is not None:
            acc = est.rot @ acc
    elif frame != M.MAV_FRAME_LOCAL_NED:
        raise SetpointError(f"offboard: coordinate frame {frame} unsupported")
    return _finish(pos, vel, acc, mask, m)


def position_target_global(m, origin: GeoOrigin, home_down: float) -> PositionTarget:
    mask = int(m.type_mask)
    frame = int(m.coordinate_frame)
    if frame not in GLOBAL_FRAMES:
        raise SetpointError(f"offboard: coordinate frame {frame} unsupported")
    pos = None
    if not mask & IGNORE_POSITION:
        n, e, d = origin.to_local(m.lat_int / 1e7, m.lon_int / 1e7, float(m.alt))
        if frame != M.MAV_FRAME_GLOBAL_INT:  # altitude relative to home (terrain taken as home height)
            d = home_down - float(m.alt)
        pos = np.array([n, e, d])
    vel = _group(mask, VEL_BITS, (m.vx, m.vy, m.vz))
    acc = _group(mask, ACC_BITS, (m.afx, m.afy, m.afz))
    return _finish(pos, vel, acc, mask, m)


def attitude_target(m, hover_thrust: float) -> AttitudeTarget:
    mask = int(m.type_mask)
    ignore_thrust = mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    thrust = hover_thrust if ignore_thrust or not math.isfinite(m.thrust) else float(m.thrust)
    if not 0.0 <= thrust <= 1.0:
        raise SetpointError(f"offboard: thrust {thrust:g} outside [0, 1]")
    if not mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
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
    if (mask & IGNORE_BODY_RATES) != IGNORE_BODY_RATES:
        rates = [0.0 if mask & bit else float(v) for bit, v in
                 zip(RATE_BITS, (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate), strict=True)]
        if not all(math.isfinite(r) for r in rates):
            raise SetpointError("offboard: body rates must be finite")
        return AttitudeTarget(thrust=thrust, rates=tuple(rates))
    raise SetpointError("offboard: attitude setpoint ignores attitude and rates (invalid)")
