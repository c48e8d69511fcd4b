"""Rigid-body quadrotor physics in PyBullet (DIRECT by default).

PyBullet's world is ENU with a FLU body; everything leaving this module is NED/FRD.
Rotor speeds follow their commands with a first-order lag; each rotor gives thrust
``kf w^2`` along -z_body and a reaction torque ``km w^2`` about z_body. The summed
wrench, plus linear drag, is applied at the centre of mass; gravity and ground
contact are PyBullet's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from simulator.airframe import GRAVITY, Airframe
from simulator.rotations import ENU_TO_NED, FLU_TO_FRD, matrix_from_euler, quaternion_from_matrix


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

    def copy(self) -> TrueState:
        return TrueState(
            self.pos.copy(), self.vel.copy(), self.acc.copy(), self.rot.copy(),
            self.rates.copy(), self.on_ground, self.impact_speed,
        )


class QuadPhysics:
    """One quadrotor in its own PyBullet client."""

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
        mix = np.vstack(
            [
                np.ones(4),
                -airframe.motor_xy[:, 1],  # roll torque from y offset
                airframe.motor_xy[:, 0],  # pitch torque from x offset
                -airframe.motor_dir * airframe.km / airframe.kf,  # yaw reaction torque
            ]
        )
        self.mix = mix  # [T, tx, ty, tz] = mix @ motor_thrusts
        self.rotor_speed = np.zeros(4)
        self._alpha = min(1.0, dt / airframe.motor_time_constant)
        self._drag = np.array([airframe.drag_xy, airframe.drag_xy, airframe.drag_z])
        self._was_on_ground = True
        self._impact = 0.0
        self.state = self._read(np.zeros(3))

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)

    def reset(self, pos_ned: np.ndarray, yaw: float = 0.0, rotor_speed: float = 0.0,
              vel_ned: np.ndarray | None = None) -> None:
        """Place the vehicle; a position below the resting height puts it on the ground."""
        pos = np.asarray(pos_ned, dtype=float).copy()
        pos[2] = min(pos[2], -self.rest_height)
        r_enu = ENU_TO_NED @ matrix_from_euler(0.0, 0.0, yaw) @ FLU_TO_FRD
        quat = _quat_xyzw(r_enu)
        p.resetBasePositionAndOrientation(
            self.body, (ENU_TO_NED @ pos).tolist(), quat, physicsClientId=self.client
        )
        v = np.zeros(3) if vel_ned is None else np.asarray(vel_ned, dtype=float)
        p.resetBaseVelocity(self.body, (ENU_TO_NED @ v).tolist(), [0, 0, 0], physicsClientId=self.client)
        self.rotor_speed[:] = rotor_speed
        self.state = self._read(v)
        self.state.on_ground = pos[2] >= -self.rest_height - 1e-3
        self._was_on_ground = self.state.on_ground
        self._impact = 0.0
        self.state.impact_speed = 0.0

    def step(self, rotor_cmd: np.ndarray) -> TrueState:
        """Advance one physics step with commanded rotor speeds (rad/s)."""
        af = self.airframe
        cmd = np.clip(rotor_cmd, 0.0, af.max_rotor_speed)
        self.rotor_speed += self._alpha * (cmd - self.rotor_speed)
        thrusts = af.kf * self.rotor_speed * self.rotor_speed
        wrench = self.mix @ thrusts
        s = self.state
        rot = s.rot
        v_body = rot.T @ s.vel
        f_body = -self._drag * v_body
        f_body[2] -= wrench[0]
        force_enu = ENU_TO_NED @ (rot @ f_body)
        torque_enu = ENU_TO_NED @ (rot @ wrench[1:])
        c = self.client
        pos_enu = (s.pos[1], s.pos[0], -s.pos[2])
        p.applyExternalForce(self.body, -1, force_enu.tolist(), pos_enu, p.WORLD_FRAME, physicsClientId=c)
        p.applyExternalTorque(self.body, -1, torque_enu.tolist(), p.WORLD_FRAME, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        prev_vel = s.vel
        self.state = self._read(prev_vel)
        return self.state

    def _read(self, prev_vel: np.ndarray) -> TrueState:
        c = self.client
        pos_enu, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
        vel_enu, omega_enu = p.getBaseVelocity(self.body, physicsClientId=c)
        r_enu = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        rot = ENU_TO_NED @ r_enu @ FLU_TO_FRD
        pos = np.array([pos_enu[1], pos_enu[0], -pos_enu[2]])
        vel = np.array([vel_enu[1], vel_enu[0], -vel_enu[2]])
        rates = rot.T @ np.array([omega_enu[1], omega_enu[0], -omega_enu[2]])
        acc = (vel - prev_vel) / self.dt
        on_ground = False
        if -pos[2] < self.rest_height + 0.05:
            on_ground = bool(p.getContactPoints(self.body, self.ground, physicsClientId=c))
            if on_ground and not self._was_on_ground:
                self._impact = float(max(prev_vel[2], 0.0))
        self._was_on_ground = on_ground
        return TrueState(pos, vel, acc, rot, rates, on_ground, self._impact)


def _quat_xyzw(r: np.ndarray) -> list[float]:
    w, x, y, z = quaternion_from_matrix(r)
    return [x, y, z, w]
