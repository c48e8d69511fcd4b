"""Rigid-body quadrotor physics in PyBullet (DIRECT by default).

PyBullet's world is ENU with a FLU body; everything leaving this module is NED/FRD.
Rotor speeds follow their commands with a first-order lag; each rotor gives thrust
``kf w^2`` along -z_body and a reaction torque ``km w^2`` about z_body. The summed
wrench, plus linear drag, is applied at the centre of mass; gravity and ground
contact are PyBullet's.

The per-step work is done on plain floats (3-tuples, row-major 9-tuple matrices):
numpy's per-call overhead dwarfs 3-vector arithmetic. :attr:`QuadPhysics.state` builds
the numpy :class:`TrueState` only when it is read.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from simulator.airframe import GRAVITY, Airframe
from simulator.quiet_pybullet import pybullet as p
from simulator.rotations import ENU_TO_NED, FLU_TO_FRD, Mat9, Vec3, matrix_from_euler, quaternion_from_matrix

_WORLD = p.WORLD_FRAME  # (pybullet's positional client-id arguments are the cheapest to pass)


@dataclass
class TrueState:
    """Ground truth, NED world and FRD body."""

    pos: np.ndarray  # m
    vel: np.ndarray  # m/s
    acc: np.ndarray  # m/s^2, inertial (gravity not included)
    rot: np.ndarray  # body -> NED rotation matrix
    rates: np.ndarray  # body rates p, q, r (rad/s)
    on_ground: bool
    impact_speed: float  # vertical speed at the last touchdown (m/s)


class QuadPhysics:
    """One quadrotor in its own PyBullet client.

    The float fields ``pos``, ``vel``, ``acc`` (3-tuples, NED), ``rot`` (row-major
    9-tuple, body FRD -> NED), ``rates`` (body), ``on_ground`` and ``impact_speed``
    are the truth after the last step; ``state`` is the same as a :class:`TrueState`.
    """

    def __init__(self, airframe: Airframe, dt: float = 1.0 / 240.0, gui: bool = False) -> None:
        self.airframe = airframe
        self.dt = dt
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        c = self.client
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setTimeStep(dt, physicsClientId=c)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        self.ground = p.createMultiBody(0, plane, physicsClientId=c)
        shape = p.createCollisionShape(
            p.GEOM_CYLINDER,
            radius=airframe.collision_radius,
            height=airframe.collision_height,
            physicsClientId=c,
        )
        self.body = p.createMultiBody(airframe.mass, shape, basePosition=[0, 0, 1], physicsClientId=c)
        ix, iy, iz = airframe.inertia
        p.changeDynamics(
            self.body, -1, localInertiaDiagonal=[ix, iy, iz], linearDamping=0.0,
            angularDamping=0.0, lateralFriction=0.8, restitution=0.0, physicsClientId=c,
        )
        self.rest_height = airframe.collision_height / 2.0
        self._mix_rows = tuple(tuple(float(v) for v in row) for row in airframe.mixer[1:])  # torque rows
        self._rotor = [0.0, 0.0, 0.0, 0.0]
        self._alpha = min(1.0, dt / airframe.motor_time_constant)
        self._top, self._kf = float(airframe.max_rotor_speed), float(airframe.kf)
        self._drag = (float(airframe.drag_xy), float(airframe.drag_xy), float(airframe.drag_z))
        self._near_ground = self.rest_height + 0.05
        self._was_on_ground = True
        self._impact = 0.0
        self._state: TrueState | None = None
        self.acc: Vec3 = (0.0, 0.0, 0.0)
        self.on_ground = False
        self.impact_speed = 0.0
        self._read((0.0, 0.0, 0.0))

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)

    # ------------------------------------------------------------------ truth
    @property
    def state(self) -> TrueState:
        """The truth after the last step, as numpy arrays (built on first read, then cached)."""
        if self._state is None:
            self._state = TrueState(
                np.array(self.pos), np.array(self.vel), np.array(self.acc),
                np.array(self.rot).reshape(3, 3), np.array(self.rates), self.on_ground, self.impact_speed,
            )
        return self._state

    # ------------------------------------------------------------------ stepping
    def reset(self, pos_ned: np.ndarray, yaw: float = 0.0, rotor_speed: float = 0.0,
              vel_ned: np.ndarray | None = None) -> None:
        """Place the vehicle; a position below the resting height puts it on the ground."""
        pos = np.asarray(pos_ned, dtype=float).copy()
        pos[2] = min(pos[2], -self.rest_height)
        r_enu = ENU_TO_NED @ matrix_from_euler(0.0, 0.0, yaw) @ FLU_TO_FRD
        w, qx, qy, qz = quaternion_from_matrix(r_enu)
        p.resetBasePositionAndOrientation(
            self.body, (ENU_TO_NED @ pos).tolist(), [qx, qy, qz, w], physicsClientId=self.client
        )
        v = np.zeros(3) if vel_ned is None else np.asarray(vel_ned, dtype=float)
        p.resetBaseVelocity(self.body, (ENU_TO_NED @ v).tolist(), [0, 0, 0], physicsClientId=self.client)
        self._rotor = [float(rotor_speed)] * 4
        self._read(tuple(v.tolist()))
        self.on_ground = bool(pos[2] >= -self.rest_height - 1e-3)
        self._was_on_ground = self.on_ground
        self._impact = 0.0
        self.impact_speed = 0.0

    def step(self, rotor_cmd: Sequence[float]) -> None:
        """Advance one physics step with the four commanded rotor speeds (rad/s, floats); the float
        fields then hold the new truth (``state`` builds its numpy form when read)."""
        w1, w2, w3, w4 = rotor_cmd
        top, a, kf = self._top, self._alpha, self._kf
        # clip to [0, max] (a NaN passes, as with np.clip), then the first-order motor lag
        w1 = 0.0 if w1 < 0.0 else (top if w1 > top else w1)
        w2 = 0.0 if w2 < 0.0 else (top if w2 > top else w2)
        w3 = 0.0 if w3 < 0.0 else (top if w3 > top else w3)
        w4 = 0.0 if w4 < 0.0 else (top if w4 > top else w4)
        o1, o2, o3, o4 = self._rotor
        o1 += a * (w1 - o1)
        o2 += a * (w2 - o2)
        o3 += a * (w3 - o3)
        o4 += a * (w4 - o4)
        self._rotor = [o1, o2, o3, o4]
        t1, t2, t3, t4 = kf * o1 * o1, kf * o2 * o2, kf * o3 * o3, kf * o4 * o4
        (m10, m11, m12, m13), (m20, m21, m22, m23), (m30, m31, m32, m33) = self._mix_rows
        tx = m10 * t1 + m11 * t2 + m12 * t3 + m13 * t4
        ty = m20 * t1 + m21 * t2 + m22 * t3 + m23 * t4
        tz = m30 * t1 + m31 * t2 + m32 * t3 + m33 * t4
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self.rot
        vx, vy, vz = self.vel
        dx, dy, dz = self._drag
        # drag in the body frame, thrust along -z_body
        fx = -dx * (r00 * vx + r10 * vy + r20 * vz)
        fy = -dy * (r01 * vx + r11 * vy + r21 * vz)
        fz = -dz * (r02 * vx + r12 * vy + r22 * vz) - (t1 + t2 + t3 + t4)
        # body FRD -> NED -> ENU (swap x/y, negate z)
        force = (r10 * fx + r11 * fy + r12 * fz, r00 * fx + r01 * fy + r02 * fz, -(r20 * fx + r21 * fy + r22 * fz))
        torque = (r10 * tx + r11 * ty + r12 * tz, r00 * tx + r01 * ty + r02 * tz, -(r20 * tx + r21 * ty + r22 * tz))
        c, body = self.client, self.body
        px, py, pz = self.pos
        p.applyExternalForce(body, -1, force, (py, px, -pz), _WORLD, c)
        p.applyExternalTorque(body, -1, torque, _WORLD, c)
        p.stepSimulation(c)
        self._read(self.vel)

    def _read(self, prev_vel: Vec3) -> None:
        c = self.client
        pos_enu, quat = p.getBasePositionAndOrientation(self.body, c)
        vel_enu, om = p.getBaseVelocity(self.body, c)
        a, b, cc, d, e, f, g, h, i = p.getMatrixFromQuaternion(quat)
        # ENU_TO_NED @ R_enu @ FLU_TO_FRD: swap rows 0/1, negate row 2, negate columns 1/2
        rot: Mat9 = (d, -e, -f, a, -b, -cc, -g, h, i)
        self.rot = rot
        x, y, z = pos_enu[1], pos_enu[0], -pos_enu[2]
        vx, vy, vz = vel_enu[1], vel_enu[0], -vel_enu[2]
        self.pos = (x, y, z)
        self.vel = (vx, vy, vz)
        wx, wy, wz = om[1], om[0], -om[2]
        self.rates = (d * wx + a * wy - g * wz, -e * wx - b * wy + h * wz, -f * wx - cc * wy + i * wz)
        pvx, pvy, pvz = prev_vel
        dt = self.dt
        self.acc = ((vx - pvx) / dt, (vy - pvy) / dt, (vz - pvz) / dt)
        on_ground = False
        if -z < self._near_ground:
            on_ground = bool(p.getContactPoints(self.body, self.ground, physicsClientId=c))
            if on_ground and not self._was_on_ground:
                self._impact = float(max(pvz, 0.0))
        self._was_on_ground = on_ground
        self.on_ground = on_ground
        self.impact_speed = self._impact
        self._state = None
