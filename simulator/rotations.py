"""Small rotation helpers. Convention: R maps body FRD vectors into world NED."""

from __future__ import annotations

import math

import numpy as np

# ENU <-> NED swap (its own inverse) and FLU <-> FRD flip.
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def euler_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (ZYX, rad) of a body->NED rotation matrix."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw


def matrix_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quaternion_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) quaternion of a rotation matrix (MAVLink ATTITUDE_QUATERNION order)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    if r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        return ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    if r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        return ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
    return ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------
# Scalar versions for the simulator's hot loop. A 3x3 matrix is a flat row-major
# 9-tuple (r00, r01, r02, r10, ..., r22) and a vector a 3-tuple of floats: at this
# size numpy's per-call overhead costs more than the arithmetic.

Mat9 = tuple[float, float, float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


def mat9_from_euler(roll: float, pitch: float, yaw: float) -> Mat9:
    """Row-major body->NED matrix of ZYX Euler angles (same as ``matrix_from_euler``)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr)


def euler_from_mat9(r: Mat9) -> Vec3:
    """Roll, pitch, yaw (ZYX, rad) of a row-major body->NED matrix."""
    s = r[6]
    s = s if s < 1.0 else 1.0  # max(-1, min(1, s)) as euler_from_matrix, NaN included
    s = s if s > -1.0 else -1.0
    return (math.atan2(r[7], r[8]), -math.asin(s), math.atan2(r[3], r[0]))


def mat9_step(r: Mat9, wx: float, wy: float, wz: float, dt: float) -> Mat9:
    """Integrate body rates over ``dt``: R @ exp([w dt]x) by Rodrigues' formula, keeping R orthonormal."""
    wx, wy, wz = wx * dt, wy * dt, wz * dt
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    if angle < 1e-12:
        return r
    x, y, z = wx / angle, wy / angle, wz / angle
    s, c = math.sin(angle), 1.0 - math.cos(angle)
    # exp = I + s K + c K^2 with K the unit axis' cross matrix and K^2 = k k^T - I
    d00, d11, d22 = 1.0 - c * (y * y + z * z), 1.0 - c * (x * x + z * z), 1.0 - c * (x * x + y * y)
    cxy, cxz, cyz = c * x * y, c * x * z, c * y * z
    d01, d10 = cxy - s * z, cxy + s * z
    d02, d20 = cxz + s * y, cxz - s * y
    d12, d21 = cyz - s * x, cyz + s * x
    a0, a1, a2, b0, b1, b2, e0, e1, e2 = r
    return (a0 * d00 + a1 * d10 + a2 * d20, a0 * d01 + a1 * d11 + a2 * d21, a0 * d02 + a1 * d12 + a2 * d22,
            b0 * d00 + b1 * d10 + b2 * d20, b0 * d01 + b1 * d11 + b2 * d21, b0 * d02 + b1 * d12 + b2 * d22,
            e0 * d00 + e1 * d10 + e2 * d20, e0 * d01 + e1 * d11 + e2 * d21, e0 * d02 + e1 * d12 + e2 * d22)


def mat9(r: np.ndarray) -> Mat9:
    """A 3x3 numpy matrix as a row-major 9-tuple of floats."""
    return tuple(np.asarray(r, dtype=float).ravel().tolist())  # type: ignore[return-value]


def as_matrix(r: Mat9) -> np.ndarray:
    """A row-major 9-tuple as a 3x3 numpy matrix."""
    return np.array(r, dtype=float).reshape(3, 3)
