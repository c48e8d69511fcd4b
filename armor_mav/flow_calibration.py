"""The optical flow's own error, learnt in flight: a heading misalignment, then a per-axis scale and bias.

A flow sensor reads ``flow = scale * v + bias + noise`` on each body axis (the scale error is a few percent
per flight, from the lens and the range finder; the bias wanders slowly), turned by the angle ``theta`` between
its axes and those of the estimate that resolves ``v`` (mostly the estimate's own heading error: a disturbed
magnetometer and a gyro bias turn the estimate's body frame a few degrees away from the flow's). While nothing is
suspected, the estimate's body velocity stands in for ``v``. At cruise speed the angle is learnt as a slow
low-pass (``theta_s``) of the angle between the flow and that velocity; then, on the flow turned back by it, a
two-state Kalman filter per axis learns ``scale`` and ``bias``. :meth:`FlowCalibration.correct` turns a flow
reading back into a velocity. Unlike a bias learnt at one speed, scale and angle carry over to other speeds and
headings (a per-axis scale and bias take a misalignment out in one direction of flight only, and put it back
twice at the next turn), and the filter says how well it knows scale and bias
(:meth:`FlowCalibration.velocity_std`), so a detector can widen its tolerance while they are not yet learnt (at
the first acceleration of a flight) instead of taking the scale error for a spoof. The angle is learnt slowly on
purpose: a spoof at cruise puts a residual across the track just as a misalignment does, and a fast learner
(one Kalman filter with the angle as a fifth state, tried) took slow spoofs for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FlowCalibrationConfig:
    dt: float  # s per update
    scale_std: float = 0.05  # prior std of the scale error (a few percent)
    scale_limit: float = 0.15  # the learnt scale stays within 1 +- this
    bias_std: float = 0.02  # m/s, prior std of the bias, about its settled std: never learnt faster than bias_s
    bias_s: float = 20.0  # s, the bias estimate's time constant once settled (how slowly it may follow)
    noise: float = 0.45  # m/s, one update's white flow-minus-estimate noise (the flow's rate noise times the range)
    lag_noise: float = 0.05  # m/s of it correlated over ``lag_s`` (the estimate's lag, the GPS velocity's error)...
    lag_s: float = 1.0  # ...so those samples are not each worth a new one
    gate: float = 4.0  # innovations beyond this many standard deviations (of one sample) are not learnt from
    theta_s: float = 20.0  # s, time constant of the heading misalignment's estimate (learnt at cruise only)...
    theta_speed: float = 2.0  # m/s, ...above this body speed
    theta_limit: float = 0.2  # rad, the misalignment estimate stays within +- this


def turn(xy: tuple[float, float], angle: float) -> tuple[float, float]:
    """``xy`` turned by ``angle`` (rad) about the body's z axis."""
    ca, sa = math.cos(angle), math.sin(angle)
    return ca * xy[0] - sa * xy[1], sa * xy[0] + ca * xy[1]


class FlowCalibration:
    """The angle ``theta`` (rad); per body axis (x, y), the state ``(scale, bias)`` and its covariance
    ``(p_ss, p_sb, p_bb)``."""

    def __init__(self, cfg: FlowCalibrationConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        c = self.cfg
        self.scale = [1.0, 1.0]
        self.bias = [0.0, 0.0]
        self.cov = [[c.scale_std ** 2, 0.0, c.bias_std ** 2] for _ in range(2)]
        self.theta = 0.0

    def state(self) -> tuple:
        """What :meth:`restore` needs to go back to this instant."""
        return (tuple(self.scale), tuple(self.bias), tuple(tuple(c) for c in self.cov), self.theta)

    def restore(self, state: tuple) -> None:
        scale, bias, cov, self.theta = state
        self.scale, self.bias, self.cov = list(scale), list(bias), [list(c) for c in cov]

    def update(self, flow_body: tuple[float, float], vel_body: tuple[float, float]) -> None:
        """Learn from one flow reading and the estimate's body velocity at the same instant."""
        c = self.cfg
        vx, vy = vel_body
        speed2 = vx * vx + vy * vy
        fx, fy = flow_body
        if speed2 > c.theta_speed ** 2 and math.hypot(fx - vx, fy - vy) < c.gate * c.noise:
            seen = math.atan2(vx * fy - vy * fx, vx * fx + vy * fy)  # the flow's direction less the estimate's
            self.theta += (c.dt / c.theta_s) * (seen - self.theta)
            self.theta = min(c.theta_limit, max(-c.theta_limit, self.theta))
        flow_body = turn(flow_body, -self.theta)
        n2 = c.noise ** 2
        r = n2 + c.lag_noise ** 2 * max(1.0, c.lag_s / c.dt)  # per update: the correlated part counts lag_s / dt times
        q_bias = r * (c.dt / c.bias_s) ** 2  # the random walk whose steady gain is dt / bias_s
        for i in range(2):
            v, z = vel_body[i], flow_body[i]
            pss, psb, pbb = self.cov[i]
            pbb += q_bias
            hp0, hp1 = pss * v + psb, psb * v + pbb  # h P with h = (v, 1)
            hph = hp0 * v + hp1
            s = hph + r
            y = z - (self.scale[i] * v + self.bias[i])
            if y * y > c.gate ** 2 * (hph + n2):
                self.cov[i] = [pss, psb, pbb]
                continue
            k0, k1 = hp0 / s, hp1 / s
            lim = c.scale_limit
            self.scale[i] = min(1.0 + lim, max(1.0 - lim, self.scale[i] + k0 * y))
            self.bias[i] += k1 * y
            self.cov[i] = [pss - k0 * hp0, psb - k0 * hp1, pbb - k1 * hp1]

    def correct(self, flow_body: tuple[float, float]) -> tuple[float, float]:
        """The body velocity a flow reading stands for."""
        flow_body = turn(flow_body, -self.theta)
        return ((flow_body[0] - self.bias[0]) / self.scale[0], (flow_body[1] - self.bias[1]) / self.scale[1])

    def velocity_std(self, vel_body: tuple[float, float]) -> float:
        """Standard deviation (m/s, both axes together) of :meth:`correct`'s error at the corrected body velocity
        ``vel_body``, from what is not yet known of scale and bias."""
        var = 0.0
        for i, (v, s) in enumerate(zip(vel_body, self.scale)):
            pss, psb, pbb = self.cov[i]
            var += (v * v * pss + 2.0 * v * psb + pbb) / (s * s)
        return math.sqrt(max(0.0, var))
