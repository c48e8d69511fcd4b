"""Offboard setpoint messages decoded with PX4's semantics (mavlink_receiver.cpp).

SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT: ``type_mask`` bits set mean "ignore" (0-2 position,
3-5 velocity, 6-8 acceleration, 10 yaw, 11 yaw rate); bit 9 means the acceleration is a force.
Frames LOCAL_NED and BODY_NED for the local message; in BODY_NED velocity is rotated by yaw only,
acceleration by the full attitude, and position is ignored. SET_ATTITUDE_TARGET: bits 0-2 ignore body
rates, bit 6 ignore thrust, bit 7 ignore attitude.

Every field the type mask does not ignore must be finite and within ``input_limits``, or the
setpoint is refused (:class:`SetpointError`). NaN keeps PX4's meaning only where PX4 gives it
one: a NaN yaw or yaw rate keeps the heading.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import AttitudeTarget, PositionTarget
from simulator.estimator import EstimatedState
from simulator.rotations import euler_from_matrix
from simulator.sitl.geo import GeoOrigin
from simulator.sitl.input_limits import (
    MAX_BODY_RATE,
    MAX_SETPOINT_ACCEL,
    MAX_SETPOINT_DISTANCE,
    MAX_SETPOINT_SPEED,
    norm,
)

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
VEL_NAMES, ACC_NAMES = ("vx", "vy", "vz"), ("afx", "afy", "afz")
RATE_NAMES = ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")


class SetpointError(ValueError):
    """A setpoint that is refused; the message is sent as STATUSTEXT.

    ``reason`` is a fixed label (the STATUSTEXT rate limit is per label): ``unsupported`` for what
    PX4 drops too, ``non-finite`` and ``out of bounds`` for values no client should send.
    """

    def __init__(self, text: str, reason: str = "unsupported") -> None:
        super().__init__(text)
        self.reason = reason


def _finite(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise SetpointError(f"offboard: setpoint refused, {name} = {v} is not finite", "non-finite")
    return v


def _within(name: str, v: np.ndarray | None, limit: float, unit: str) -> np.ndarray | None:
    if v is not None and norm(v.tolist()) > limit:
        raise SetpointError(f"offboard: setpoint refused, {name} beyond {limit:g} {unit}", "out of bounds")
    return v


def _group(mask: int, bits: tuple[int, int, int], values, names: tuple[str, str, str]) -> np.ndarray | None:
    """The x/y/z group; an ignored component is NaN, None when all three are ignored."""
    if all(mask & bit for bit in bits):
        return None
    return np.array([np.nan if mask & bit else _finite(name, value)
                     for bit, value, name in zip(bits, values, names, strict=True)])


def _yaws(m) -> tuple[float | None, float | None]:
    """Yaw and yaw rate; None when ignored or NaN (PX4: keep the heading), refused when infinite."""
    mask = m.type_mask
    yaw = rate = None
    if not mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE and not math.isnan(m.yaw):
        yaw = _finite("yaw", m.yaw)
    if not mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE and not math.isnan(m.yaw_rate):
        rate = _finite("yaw_rate", m.yaw_rate)
        if abs(rate) > MAX_BODY_RATE:
            raise SetpointError(f"offboard: setpoint refused, yaw_rate beyond {MAX_BODY_RATE:g} rad/s",
                                "out of bounds")
    return yaw, rate


def _finish(pos, vel, acc, mask, m) -> PositionTarget:
    if acc is not None and mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
        raise SetpointError("offboard: force setpoints not supported")
    if pos is None and vel is None and acc is None:
        raise SetpointError("offboard: setpoint ignores every field (invalid)")
    yaw, rate = _yaws(m)
    _within("position", pos, MAX_SETPOINT_DISTANCE, "m from the origin")
    _within("velocity", vel, MAX_SETPOINT_SPEED, "m/s")
    _within("acceleration", acc, MAX_SETPOINT_ACCEL, "m/s^2")
    return PositionTarget(pos=pos, vel=vel, acc=acc, yaw=yaw, yaw_rate=rate)


def position_target_local(m, est: EstimatedState) -> PositionTarget:
    mask = int(m.type_mask)
    frame = int(m.coordinate_frame)
    pos = _group(mask, POS_BITS, (m.x, m.y, m.z), ("x", "y", "z"))
    vel = _group(mask, VEL_BITS, (m.vx, m.vy, m.vz), VEL_NAMES)
    acc = _group(mask, ACC_BITS, (m.afx, m.afy, m.afz), ACC_NAMES)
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
        lat, lon, alt = m.lat_int / 1e7, m.lon_int / 1e7, _finite("alt", m.alt)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise SetpointError(f"offboard: setpoint refused, lat/lon {lat:g}, {lon:g} invalid", "out of bounds")
        n, e, d = origin.to_local(lat, lon, alt)
        if frame != M.MAV_FRAME_GLOBAL_INT:  # altitude relative to home (terrain taken as home height)
            d = home_down - alt
        pos = np.array([n, e, d])
    vel = _group(mask, VEL_BITS, (m.vx, m.vy, m.vz), VEL_NAMES)
    acc = _group(mask, ACC_BITS, (m.afx, m.afy, m.afz), ACC_NAMES)
    return _finish(pos, vel, acc, mask, m)


def attitude_target(m, hover_thrust: float) -> AttitudeTarget:
    mask = int(m.type_mask)
    ignore_thrust = mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    thrust = hover_thrust if ignore_thrust else _finite("thrust", m.thrust)
    if not 0.0 <= thrust <= 1.0:
        raise SetpointError(f"offboard: thrust {thrust:g} outside [0, 1]", "out of bounds")
    if not mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
        w, x, y, z = (_finite(f"q[{i}]", v) for i, v in enumerate(m.q))
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not math.isfinite(n) or n < 1e-6:
            raise SetpointError("offboard: attitude quaternion invalid", "out of bounds")
        w, x, y, z = w / n, x / n, y / n, z / n
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        return AttitudeTarget(thrust=thrust, euler=euler_from_matrix(rot))
    if (mask & IGNORE_BODY_RATES) != IGNORE_BODY_RATES:
        rates = [0.0 if mask & bit else _finite(name, v) for bit, v, name in
                 zip(RATE_BITS, (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate), RATE_NAMES, strict=True)]
        if max(abs(r) for r in rates) > MAX_BODY_RATE:
            raise SetpointError(f"offboard: setpoint refused, body rate beyond {MAX_BODY_RATE:g} rad/s",
                                "out of bounds")
        return AttitudeTarget(thrust=thrust, rates=tuple(rates))
    raise SetpointError("offboard: attitude setpoint ignores attitude and rates (invalid)")
