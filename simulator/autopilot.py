"""Emulated autopilot: arming, flight modes and a cascaded PID, flying on the estimate.

Position -> velocity -> acceleration/thrust vector -> attitude -> body rates -> torques
-> motor mixer, as PX4's multicopter controllers are cascaded. The outer loops run at
``outer_hz``, attitude and rate loops at the physics rate. Every loop uses the
:class:`~simulator.estimator.EstimatedState` it is given - never the truth.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from simulator.airframe import GRAVITY, Airframe
from simulator.estimator import EstimatedState
from simulator.rotations import cross, matrix_from_euler, wrap_angle


class Mode(StrEnum):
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
    takeoff_alt: float = 2.5  # MIS_TAKEOFF_ALT (m)
    takeoff_speed: float = 1.5  # MPC_TKO_SPEED (m/s)
    land_speed: float = 0.7  # MPC_LAND_SPEED (m/s)
    rtl_alt: float = 10.0  # RTL_RETURN_ALT (m)
    offboard_loss_timeout: float = 1.0  # COM_OF_LOSS_T (s)
    disarm_after_land: float = 2.0  # COM_DISARM_LAND (s)
    idle_throttle: float = 0.05


class Autopilot:
    def __init__(self, airframe: Airframe, physics_hz: float, outer_hz: float = 60.0,
                 params: AutopilotParams | None = None) -> None:
        self.af = airframe
        self.g = airframe.control
        self.dt = 1.0 / physics_hz
        self.outer_every = max(1, round(physics_hz / outer_hz))
        self.params = params or AutopilotParams()
        self._mix_inv = None
        self.events: deque[str] = deque(maxlen=64)
        self._build_mixer()
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, armed: bool = False, mode: Mode = Mode.HOLD, hold_pos: np.ndarray | None = None,
              yaw: float = 0.0, landed: bool = True) -> None:
        self.armed = armed
        self.mode = mode
        self.landed = landed
        self.time = 0.0
        self.arm_time: float | None = 0.0 if armed else None
        self.hold_pos = np.zeros(3) if hold_pos is None else np.asarray(hold_pos, float).copy()
        self.hold_yaw = yaw
        self.target: PositionTarget | AttitudeTarget | None = None
        self.last_setpoint_time = -1e9
        self.home = self.hold_pos.copy()
        self._tick = 0
        self._vel_int = np.zeros(3)
        self._rate_int = np.zeros(3)
        self._prev_rate_err = np.zeros(3)
        self._prev_vel = np.zeros(3)
        self._att_sp = (np.eye(3), yaw)
        self._thrust = 0.0
        self._rates_sp_direct: np.ndarray | None = None
        self._tko_z = 0.0
        self._land_timer = 0.0
        self._landed_since: float | None = None
        self.rotor_cmd = np.zeros(4)

    def _build_mixer(self) -> None:
        af = self.af
        mix = np.vstack([np.ones(4), -af.motor_xy[:, 1], af.motor_xy[:, 0], -af.motor_dir * af.km / af.kf])
        self._mix_inv = np.linalg.inv(mix)

    # ---------------------------------------------------------------- commands
    def arm(self, est: EstimatedState) -> tuple[bool, str]:
        if self.armed:
            return True, "already armed"
        if not self.landed:
            return False, "cannot arm in the air"
        self.armed = True
        self.arm_time = self.time
        self.mode = Mode.HOLD if self.mode != Mode.OFFBOARD else Mode.OFFBOARD
        self.hold_pos = est.pos.copy()
        self.hold_yaw = est.euler[2]
        self.home = est.pos.copy()
        self._vel_int[:] = 0
        self.events.append("Armed")
        return True, "armed"

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        if not self.armed:
            return True, "already disarmed"
        if not self.landed and not force:
            return False, "cannot disarm in the air"
        self.armed = False
        self.arm_time = None
        self.events.append("Disarmed")
        return True, "disarmed"

    def set_mode(self, mode: Mode, est: EstimatedState) -> tuple[bool, str]:
        if mode == Mode.OFFBOARD and self.time - self.last_setpoint_time > self.params.offboard_loss_timeout:
            return False, "Switching to Offboard is currently not available"
        if mode == Mode.TAKEOFF:
            if not self.armed:
                return False, "Takeoff denied: disarmed"
            self._tko_z = est.pos[2]
            self.hold_pos = est.pos.copy()
            self.hold_pos[2] = self.home[2] - self.params.takeoff_alt
            self.hold_yaw = est.euler[2]
            self.landed = False
        if mode in (Mode.HOLD, Mode.POSITION):
            self.hold_pos = est.pos.copy()
            self.hold_yaw = est.euler[2]
        if mode == Mode.LAND:
            self.hold_pos = est.pos.copy()
            self.hold_yaw = est.euler[2]
            self._landed_since = None
        if mode == Mode.OFFBOARD and self.armed:
            self.landed = False
        if mode != self.mode:
            self.events.append(f"Mode: {mode.value}")
        self.mode = mode
        return True, "ok"

    def set_target(self, target: PositionTarget | AttitudeTarget) -> None:
        """Accept an offboard setpoint (proof of life in every mode; used only in OFFBOARD)."""
        self.target = target
        self.last_setpoint_time = self.time

    # -------------------------------------------------------------- the loops
    def update(self, est: EstimatedState) -> np.ndarray:
        """One physics step: returns commanded rotor speeds (rad/s)."""
        self.time += self.dt
        p = self.params
        if self.mode == Mode.OFFBOARD and self.time - self.last_setpoint_time > p.offboard_loss_timeout:
            self.events.append("Failsafe: offboard signal lost, switching to Hold")
            self.set_mode(Mode.HOLD, est)
        if not self.armed:
            self.rotor_cmd[:] = 0.0
            self._vel_int[:] = 0
            self._rate_int[:] = 0
            return self.rotor_cmd
        if self.landed and self.mode not in (Mode.TAKEOFF, Mode.OFFBOARD):
            if self.mode == Mode.LAND:
                self._land_detect(est, self.dt)
            self._idle()
            return self.rotor_cmd
        if self._tick % self.outer_every == 0:
            self._outer(est, self.dt * self.outer_every)
        self._tick += 1
        return self._inner(est)

    def _idle(self) -> None:
        w = math.sqrt(self.params.idle_throttle * self.af.max_motor_thrust / self.af.kf)
        self.rotor_cmd[:] = w
        self._vel_int[:] = 0
        self._rate_int[:] = 0

    def _outer(self, est: EstimatedState, dt: float) -> None:
        p, g = self.params, self.g
        pos_sp, vel_ff, acc_ff, yaw_sp = self.hold_pos, np.zeros(3), np.zeros(3), self.hold_yaw
        self._rates_sp_direct = None
        if self.mode == Mode.TAKEOFF:
            self._tko_z = max(self.hold_pos[2], self._tko_z - p.takeoff_speed * dt)
            pos_sp = np.array([self.hold_pos[0], self.hold_pos[1], self._tko_z])
            if abs(est.pos[2] - self.hold_pos[2]) < 0.3:
                self.events.append("Takeoff complete")
                self.mode = Mode.HOLD
        elif self.mode == Mode.LAND:
            pos_sp = np.array([self.hold_pos[0], self.hold_pos[1], np.nan])
            vel_ff = np.array([0.0, 0.0, p.land_speed])
            self._land_detect(est, dt)
        elif self.mode == Mode.RTL:
            alt = max(p.rtl_alt, -(est.pos[2] - self.home[2]))
            z = self.home[2] - alt
            if abs(est.pos[2] - z) > 1.0 and math.hypot(*(est.pos[:2] - self.home[:2])) > 1.0:
                pos_sp = np.array([est.pos[0], est.pos[1], z]) if est.pos[2] > z + 1.0 else np.array(
                    [self.home[0], self.home[1], z])
            else:
                pos_sp = np.array([self.home[0], self.home[1], z])
            if math.hypot(*(est.pos[:2] - self.home[:2])) < 1.0:
                self.set_mode(Mode.LAND, est)
        elif self.mode == Mode.OFFBOARD and self.target is not None:
            t = self.target
            if isinstance(t, AttitudeTarget):
                self._attitude_target(t, est)
                return
            pos_sp = t.pos if t.pos is not None else np.full(3, np.nan)
            vel_ff = t.vel if t.vel is not None else np.zeros(3)
            acc_ff = t.acc if t.acc is not None else np.zeros(3)
            if t.yaw is not None and math.isfinite(t.yaw):
                yaw_sp = t.yaw
            elif t.yaw_rate is not None and math.isfinite(t.yaw_rate):
                yaw_sp = wrap_angle(est.euler[2] + t.yaw_rate * 0.1)
            else:
                yaw_sp = est.euler[2] if t.pos is None else self._att_sp[1]
            self.hold_pos = est.pos.copy()
        # position -> velocity
        pos_sp = np.asarray(pos_sp, float)
        vel_ff = np.nan_to_num(np.asarray(vel_ff, float))
        acc_ff = np.nan_to_num(np.asarray(acc_ff, float))
        err = np.where(np.isnan(pos_sp), 0.0, pos_sp - est.pos)
        vel_sp = np.asarray(g.pos_p) * err + vel_ff
        h = math.hypot(vel_sp[0], vel_sp[1])
        if h > g.max_vel_xy:
            vel_sp[:2] *= g.max_vel_xy / h
        vel_sp[2] = min(max(vel_sp[2], -g.max_vel_up), g.max_vel_down)
        # velocity -> acceleration
        verr = vel_sp - est.vel
        self._vel_int = np.clip(self._vel_int + verr * dt, -3.0, 3.0)
        dvel = (est.vel - self._prev_vel) / dt
        self._prev_vel = est.vel.copy()
        acc_sp = np.asarray(g.vel_p) * verr + np.asarray(g.vel_i) * self._vel_int - np.asarray(g.vel_d) * dvel
        acc_sp += acc_ff
        h = math.hypot(acc_sp[0], acc_sp[1])
        if h > g.max_acc_xy:
            acc_sp[:2] *= g.max_acc_xy / h
        self._thrust_vector(acc_sp, yaw_sp)

    def _thrust_vector(self, acc_sp: np.ndarray, yaw_sp: float) -> None:
        g = self.g
        f = acc_sp - np.array([0.0, 0.0, GRAVITY])  # desired specific force (NED)
        f[2] = min(f[2], -0.1 * GRAVITY)  # always some upward thrust
        # limit tilt
        tilt = math.atan2(math.hypot(f[0], f[1]), -f[2])
        if tilt > g.max_tilt:
            s = math.tan(g.max_tilt) * -f[2] / math.hypot(f[0], f[1])
            f[:2] *= s
        z_b = -f / np.linalg.norm(f)
        x_c = np.array([math.cos(yaw_sp), math.sin(yaw_sp), 0.0])
        y_b = cross(z_b, x_c)
        y_b /= np.linalg.norm(y_b)
        x_b = cross(y_b, z_b)
        self._att_sp = (np.column_stack([x_b, y_b, z_b]), yaw_sp)
        self._thrust = self.af.mass * float(np.linalg.norm(f))

    def _attitude_target(self, t: AttitudeTarget, est: EstimatedState) -> None:
        thrust = min(max(t.thrust, 0.0), 1.0) * 4.0 * self.af.max_motor_thrust
        self._thrust = thrust
        if t.rates is not None:
            self._rates_sp_direct = np.asarray(t.rates, float)
        elif t.euler is not None:
            self._att_sp = (matrix_from_euler(*t.euler), t.euler[2])

    def _land_detect(self, est: EstimatedState, dt: float) -> None:
        descending = est.vel[2] > 0.15
        if not descending and self._thrust < 0.8 * self.af.mass * GRAVITY:
            if self._landed_since is None:
                self._landed_since = self.time
            if self.time - self._landed_since > 0.7 and not self.landed:
                self.landed = True
                self.events.append("Landing detected")
        else:
            self._landed_since = None
        if self.landed and self._landed_since is not None and (
            self.time - self._landed_since > 0.7 + self.params.disarm_after_land
        ):
            self.disarm()
            self.mode = Mode.HOLD

    def _inner(self, est: EstimatedState) -> np.ndarray:
        g, af = self.g, self.af
        r_sp, _ = self._att_sp
        if self._rates_sp_direct is not None:
            rate_sp = self._rates_sp_direct
        else:
            r = est.rot
            e = r_sp.T @ r - r.T @ r_sp
            e_r = 0.5 * np.array([e[2, 1], e[0, 2], e[1, 0]])
            rate_sp = -np.asarray(g.att_p) * e_r
        rate_sp = np.clip(rate_sp, -np.asarray(g.max_rate), np.asarray(g.max_rate))
        rerr = rate_sp - est.rates
        self._rate_int = np.clip(self._rate_int + rerr * self.dt, -0.3, 0.3)
        drate = (rerr - self._prev_rate_err) / self.dt
        self._prev_rate_err = rerr
        ang_acc = np.asarray(g.rate_p) * rerr + np.asarray(g.rate_i) * self._rate_int + np.asarray(g.rate_d) * drate
        torque = np.asarray(af.inertia) * ang_acc
        thrusts = self._mix_inv @ np.array([self._thrust, torque[0], torque[1], torque[2]])
        np.clip(thrusts, 0.02 * af.max_motor_thrust, af.max_motor_thrust, out=thrusts)
        self.rotor_cmd = np.sqrt(thrusts / af.kf)
        return self.rotor_cmd
