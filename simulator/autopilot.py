"""Emulated autopilot: arming, flight modes and a cascaded PID, flying on the estimate.

Position -> velocity -> acceleration/thrust vector -> attitude -> body rates -> torques
-> motor mixer, as PX4's multicopter controllers are cascaded. The outer loops run at
``outer_hz``, attitude and rate loops at the physics rate. Every loop uses the
estimate it is given (an :class:`~simulator.estimator.Estimator`'s output) - never the truth.

The loops run on plain floats (:meth:`Autopilot.update`, fed by the estimator's float
outputs); commands (arm, modes, setpoints) take the numpy ``EstimatedState``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from simulator.airframe import GRAVITY, Airframe, ControlGains
from simulator.autopilot_interface import (
    AttitudeTarget,
    AutopilotParams,
    InvalidSetpoint,
    Mode,
    PositionTarget,
    check_target,
)
from simulator.estimator import EstimatedState, Estimator
from simulator.rotations import ZERO3, Mat9, mat9_from_euler, wrap_angle

__all__ = ["AttitudeTarget", "Autopilot", "AutopilotParams", "InvalidSetpoint", "Mode", "PositionTarget"]


_MAX_FLOAT = 1.7976931348623157e308
_NAN3 = (math.nan, math.nan, math.nan)


def _finite_or_zero(v) -> tuple[float, float, float]:
    """``np.nan_to_num`` of a 3-vector as floats: NaN -> 0, +-inf -> +-largest float."""
    if v is ZERO3:
        return v
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else (float(c) for c in v)
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        return x, y, z
    return tuple(0.0 if c != c else (c if math.isfinite(c) else math.copysign(_MAX_FLOAT, c)) for c in (x, y, z))


def _floats3(v) -> tuple[float, float, float]:
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else (float(c) for c in v)
    return x, y, z


_OFFBOARD, _TAKEOFF = Mode.OFFBOARD, Mode.TAKEOFF  # (module constants: enum attribute lookups are slow)


class Autopilot:
    """Arming, modes and the cascaded controller of one airframe (fixed at construction)."""

    def __init__(self, airframe: Airframe, physics_hz: float, outer_hz: float = 60.0,
                 params: AutopilotParams | None = None) -> None:
        self._c: tuple | None = None
        self.af = airframe
        self.g = airframe.control
        self.dt = 1.0 / physics_hz
        self.outer_every = max(1, round(physics_hz / outer_hz))
        self.params = params or AutopilotParams()
        self._mix_inv = np.linalg.inv(airframe.mixer)
        self.events: deque[str] = deque(maxlen=64)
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
        self._vel_int = ZERO3
        self._rate_int = ZERO3
        self._prev_rate_err = ZERO3
        self._prev_vel = ZERO3
        self._att_sp9: tuple[Mat9, float] = ((1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), yaw)
        self._thrust = 0.0
        self._rates_sp_direct: tuple[float, float, float] | None = None
        self._tko_z = 0.0
        self._land_timer = 0.0
        self._landed_since: float | None = None
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._cmd_array: np.ndarray | None = None

    @property
    def g(self) -> ControlGains:
        """The cascaded PID gains (the airframe's unless replaced)."""
        return self._g

    @g.setter
    def g(self, gains: ControlGains) -> None:
        self._g, self._c = gains, None

    def _consts(self) -> tuple:
        """Inner-loop gains and airframe numbers as floats (rebuilt when ``g`` is replaced)."""
        g, af = self._g, self.af
        self._c = (
            tuple(float(x) for x in g.att_p), tuple(float(x) for x in g.max_rate),
            tuple(float(x) for x in g.rate_p), tuple(float(x) for x in g.rate_i),
            tuple(float(x) for x in g.rate_d), tuple(float(x) for x in af.inertia),
            tuple(tuple(float(x) for x in row) for row in self._mix_inv),
            0.02 * af.max_motor_thrust, af.max_motor_thrust, float(af.kf),
        )
        return self._c

    @property
    def rotor_cmd(self) -> np.ndarray:
        """Commanded rotor speeds of the last update (rad/s)."""
        if self._cmd_array is None:
            self._cmd_array = np.array(self._cmd)
        return self._cmd_array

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
        self._vel_int = ZERO3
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
            self._tko_z = float(est.pos[2])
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
        """Accept an offboard setpoint (proof of life in every mode; used only in OFFBOARD).

        Raises :class:`InvalidSetpoint` (and keeps the previous target) for one with an infinite or
        absurd field (``autopilot_interface.check_target``)."""
        check_target(target)
        self.target = target
        self.last_setpoint_time = self.time

    # -------------------------------------------------------------- the loops
    def update(self, e: Estimator) -> tuple[float, float, float, float]:
        """One physics step on the estimate ``e`` in float form; returns the commanded rotor speeds
        (rad/s). ``e`` is an :class:`~simulator.estimator.Estimator` or anything with its float
        outputs ``out_pos``, ``out_vel``, ``out_rot`` (row-major 9-tuple), ``out_euler``,
        ``out_rates`` and ``publish()`` giving the :class:`EstimatedState` (read only when the
        mode changes)."""
        now = self.time = self.time + self.dt
        self._cmd_array = None
        mode = self.mode
        if mode == _OFFBOARD and now - self.last_setpoint_time > self.params.offboard_loss_timeout:
            self.events.append("Failsafe: offboard signal lost, switching to Hold")
            self.set_mode(Mode.HOLD, e.publish())
            mode = self.mode
        if not self.armed:
            self._cmd = (0.0, 0.0, 0.0, 0.0)
            self._vel_int = ZERO3
            self._rate_int = ZERO3
            return self._cmd
        if self.landed and mode != _TAKEOFF and mode != _OFFBOARD:
            if mode == Mode.LAND:
                self._land_detect(e.out_vel[2], self.dt)
            self._idle()
            return self._cmd
        tick = self._tick
        if tick % self.outer_every == 0:
            self._outer(e, self.dt * self.outer_every)
        self._tick = tick + 1
        return self._inner(e)

    def _idle(self) -> None:
        w = math.sqrt(self.params.idle_throttle * self.af.max_motor_thrust / self.af.kf)
        self._cmd = (w, w, w, w)
        self._vel_int = ZERO3
        self._rate_int = ZERO3

    def _outer(self, e, dt: float) -> None:
        p, g = self.params, self.g
        ex, ey, ez = e.out_pos
        pos_sp = _floats3(self.hold_pos)
        vel_ff, acc_ff, yaw_sp = ZERO3, ZERO3, self.hold_yaw
        self._rates_sp_direct = None
        mode = self.mode
        if mode == _TAKEOFF:
            hx, hy, hz = pos_sp
            self._tko_z = max(hz, self._tko_z - p.takeoff_speed * dt)
            pos_sp = (hx, hy, self._tko_z)
            if abs(ez - hz) < 0.3:
                self.events.append("Takeoff complete")
                self.mode = Mode.HOLD
        elif mode == Mode.LAND:
            pos_sp = (pos_sp[0], pos_sp[1], math.nan)
            vel_ff = (0.0, 0.0, p.land_speed)
            self._land_detect(e.out_vel[2], dt)
        elif mode == Mode.RTL:
            hx, hy, hz = _floats3(self.home)
            alt = max(p.rtl_alt, -(ez - hz))
            z = hz - alt
            if abs(ez - z) > 1.0 and math.hypot(ex - hx, ey - hy) > 1.0:
                pos_sp = (ex, ey, z) if ez > z + 1.0 else (hx, hy, z)
            else:
                pos_sp = (hx, hy, z)
            if math.hypot(ex - hx, ey - hy) < 1.0:
                self.set_mode(Mode.LAND, e.publish())
        elif mode == _OFFBOARD and self.target is not None:
            t = self.target
            if isinstance(t, AttitudeTarget):
                self._attitude_target(t)
                return
            pos_sp = _floats3(t.pos) if t.pos is not None else _NAN3
            vel_ff = t.vel if t.vel is not None else ZERO3
            acc_ff = t.acc if t.acc is not None else ZERO3
            if t.yaw is not None and math.isfinite(t.yaw):
                yaw_sp = t.yaw
            elif t.yaw_rate is not None and math.isfinite(t.yaw_rate):
                yaw_sp = wrap_angle(e.out_euler[2] + t.yaw_rate * 0.1)
            else:
                yaw_sp = e.out_euler[2] if t.pos is None else self._att_sp9[1]
            self.hold_pos = np.array(e.out_pos)
        # position -> velocity (a NaN setpoint component means "not controlled")
        vfx, vfy, vfz = _finite_or_zero(vel_ff)
        afx, afy, afz = _finite_or_zero(acc_ff)
        px, py, pz = pos_sp
        kx, ky, kz = g.pos_p
        vsx = kx * (0.0 if px != px else px - ex) + vfx
        vsy = ky * (0.0 if py != py else py - ey) + vfy
        vsz = kz * (0.0 if pz != pz else pz - ez) + vfz
        h = math.hypot(vsx, vsy)
        if h > g.max_vel_xy:
            s = g.max_vel_xy / h
            vsx, vsy = vsx * s, vsy * s
        vsz = min(max(vsz, -g.max_vel_up), g.max_vel_down)
        # velocity -> acceleration
        vx, vy, vz = e.out_vel
        rx, ry, rz = vsx - vx, vsy - vy, vsz - vz
        ix, iy, iz = self._vel_int
        ix, iy, iz = ix + rx * dt, iy + ry * dt, iz + rz * dt
        ix = -3.0 if ix < -3.0 else (3.0 if ix > 3.0 else ix)  # np.clip: a NaN passes
        iy = -3.0 if iy < -3.0 else (3.0 if iy > 3.0 else iy)
        iz = -3.0 if iz < -3.0 else (3.0 if iz > 3.0 else iz)
        self._vel_int = (ix, iy, iz)
        qx, qy, qz = self._prev_vel
        dx, dy, dz = (vx - qx) / dt, (vy - qy) / dt, (vz - qz) / dt
        self._prev_vel = (vx, vy, vz)
        (p0, p1, p2), (i0, i1, i2), (d0, d1, d2) = g.vel_p, g.vel_i, g.vel_d
        asx = p0 * rx + i0 * ix - d0 * dx + afx
        asy = p1 * ry + i1 * iy - d1 * dy + afy
        asz = p2 * rz + i2 * iz - d2 * dz + afz
        h = math.hypot(asx, asy)
        if h > g.max_acc_xy:
            s = g.max_acc_xy / h
            asx, asy = asx * s, asy * s
        self._thrust_vector(asx, asy, asz, yaw_sp)

    def _thrust_vector(self, ax: float, ay: float, az: float, yaw_sp: float) -> None:
        g = self.g
        # desired specific force (NED), always with some upward thrust
        fx, fy, fz = ax, ay, min(az - GRAVITY, -0.1 * GRAVITY)
        # limit tilt
        h = math.hypot(fx, fy)
        if math.atan2(h, -fz) > g.max_tilt:
            s = math.tan(g.max_tilt) * -fz / h
            fx, fy = fx * s, fy * s
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        zx, zy, zz = -fx / n, -fy / n, -fz / n
        cy, sy = math.cos(yaw_sp), math.sin(yaw_sp)
        # y_b = z_b x (cos yaw, sin yaw, 0), normalised; x_b = y_b x z_b
        yx, yy, yz = -zz * sy, zz * cy, zx * sy - zy * cy
        m = math.sqrt(yx * yx + yy * yy + yz * yz)
        yx, yy, yz = yx / m, yy / m, yz / m
        xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
        self._att_sp9 = ((xx, yx, zx, xy, yy, zy, xz, yz, zz), yaw_sp)
        self._thrust = self.af.mass * n

    def _attitude_target(self, t: AttitudeTarget) -> None:
        thrust = min(max(t.thrust, 0.0), 1.0) * 4.0 * self.af.max_motor_thrust
        self._thrust = thrust
        if t.rates is not None:
            self._rates_sp_direct = _floats3(t.rates)
        elif t.euler is not None:
            self._att_sp9 = (mat9_from_euler(*t.euler), t.euler[2])

    def _land_detect(self, vz: float, dt: float) -> None:
        descending = vz > 0.15
        if not descending and self._thrust < 0.8 * self.af.mass * GRAVITY:
            if self._landed_since is None:
                self._landed_since = self.time
            if self.time - self._landed_since > self.params.land_trigger_time and not self.landed:
                self.landed = True
                self.events.append("Landing detected")
        else:
            self._landed_since = None
        if self.landed and self._landed_since is not None and (
            self.time - self._landed_since > self.params.land_trigger_time + self.params.disarm_after_land
        ):
            self.disarm()
            self.mode = Mode.HOLD

    def _inner(self, e) -> tuple[float, float, float, float]:
        att_p, (mx, my, mz), rate_p, rate_i, rate_d, inertia, mix_inv, t_lo, t_hi, kf = self._c or self._consts()
        dt = self.dt
        if self._rates_sp_direct is not None:
            sx, sy, sz = self._rates_sp_direct
        else:
            # attitude error e_r = vee(R_sp^T R - R^T R_sp) / 2
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = self._att_sp9[0]
            b00, b01, b02, b10, b11, b12, b20, b21, b22 = e.out_rot
            e21 = (a02 * b01 + a12 * b11 + a22 * b21) - (b02 * a01 + b12 * a11 + b22 * a21)
            e02 = (a00 * b02 + a10 * b12 + a20 * b22) - (b00 * a02 + b10 * a12 + b20 * a22)
            e10 = (a01 * b00 + a11 * b10 + a21 * b20) - (b01 * a00 + b11 * a10 + b21 * a20)
            sx, sy, sz = -att_p[0] * (0.5 * e21), -att_p[1] * (0.5 * e02), -att_p[2] * (0.5 * e10)
        # rate setpoint limits (clip; a NaN passes as with np.clip)
        sx = -mx if sx < -mx else (mx if sx > mx else sx)
        sy = -my if sy < -my else (my if sy > my else sy)
        sz = -mz if sz < -mz else (mz if sz > mz else sz)
        wx, wy, wz = e.out_rates
        rx, ry, rz = sx - wx, sy - wy, sz - wz
        ix, iy, iz = self._rate_int
        ix, iy, iz = ix + rx * dt, iy + ry * dt, iz + rz * dt
        ix = -0.3 if ix < -0.3 else (0.3 if ix > 0.3 else ix)
        iy = -0.3 if iy < -0.3 else (0.3 if iy > 0.3 else iy)
        iz = -0.3 if iz < -0.3 else (0.3 if iz > 0.3 else iz)
        self._rate_int = (ix, iy, iz)
        px, py, pz = self._prev_rate_err
        self._prev_rate_err = (rx, ry, rz)
        tx = inertia[0] * (rate_p[0] * rx + rate_i[0] * ix + rate_d[0] * ((rx - px) / dt))
        ty = inertia[1] * (rate_p[1] * ry + rate_i[1] * iy + rate_d[1] * ((ry - py) / dt))
        tz = inertia[2] * (rate_p[2] * rz + rate_i[2] * iz + rate_d[2] * ((rz - pz) / dt))
        thrust = self._thrust
        (m00, m01, m02, m03), (m10, m11, m12, m13), (m20, m21, m22, m23), (m30, m31, m32, m33) = mix_inv
        f1 = m00 * thrust + m01 * tx + m02 * ty + m03 * tz
        f2 = m10 * thrust + m11 * tx + m12 * ty + m13 * tz
        f3 = m20 * thrust + m21 * tx + m22 * ty + m23 * tz
        f4 = m30 * thrust + m31 * tx + m32 * ty + m33 * tz
        # motor thrust limits, then rotor speed from thrust = kf w^2
        f1 = t_lo if f1 < t_lo else (t_hi if f1 > t_hi else f1)
        f2 = t_lo if f2 < t_lo else (t_hi if f2 > t_hi else f2)
        f3 = t_lo if f3 < t_lo else (t_hi if f3 > t_hi else f3)
        f4 = t_lo if f4 < t_lo else (t_hi if f4 > t_hi else f4)
        sqrt = math.sqrt
        cmd = self._cmd = (sqrt(f1 / kf), sqrt(f2 / kf), sqrt(f3 / kf), sqrt(f4 / kf))
        return cmd
