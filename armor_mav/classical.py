"""The classical baseline's estimator: a GPS-spoofing residual detector and a position-offset filter on E_t.

What a careful engineer writes instead of a network (``pid-ekf`` in :mod:`armor_mav.controllers`):

* The flow velocity in NED: E_t's body-frame flow (x, y) completed with the estimate's vertical
  velocity (the barometer's, which a GPS spoofer does not move) and rotated by the estimated attitude.
* Detector: a clamped CUSUM on the magnitude of the low-passed horizontal residual ``v_estimate - v_flow``
  (the estimate's velocity follows a drifting GPS, the flow does not), plus a jump test on the
  position residual against a fast anchor (time constant ``jump_s``), for offsets that arrive at once, and a
  ramp test against a slower one (``ramp_s``, ``ramp_m``), for a fix that drags the position but not the
  velocity (a stair of small steps, an autopilot's GPS-glitch parameter ramped by an attack tool).
* Flow calibration (:mod:`armor_mav.flow_calibration`): while the alarm does not hold and the residual is within
  the slack, the angle between the flow's axes and the estimate's (its heading error; slowly, at cruise) and a
  per-axis scale and bias of the flow are learnt against the estimate's body velocity; the flow is
  corrected with them before anything else reads it. What the calibration does not yet know widens the slack
  (in quadrature, ``scale_sigmas`` of its standard deviation), so the flow's scale error at the first cruise of a
  flight is learnt, not taken for a spoof. When the alarm rises, the calibration goes back to what it was at
  the change time (the spoof's onset is not the flow's error).
* Offset filter: a complementary filter. The flow is dead-reckoned into a position ``p_flow``; the
  anchor ``b`` follows ``p_estimate - p_flow`` slowly (time constant ``anchor_s``) while nothing is
  suspected, absorbing the dead-reckoning drift. When the detector fires, the anchor is frozen at its
  value from the last instant the CUSUM was zero (the change-time estimate), so the offset
  ``p_estimate - p_flow - b`` is the whole spoof since the change. While the alarm holds, a residual below the
  CUSUM's slack, low-passed over ``hold_lowpass_s`` (longer than the CUSUM's own low-pass, so the flow's noise at
  height seldom crosses it), is taken for the flow's own error (its bias wanders at hover) and leaves the offset
  as it is: only a lasting residual the detector would count moves it. The alarm clears once the CUSUM is
  below half its threshold and the offset has stayed under ``clear_m`` for ``clear_s``; the anchor then follows again.
* Estimator reset: when the alarm holds and the estimate jumps in one step (a position change its velocity
  does not explain, larger than ``reset_m``) so that the offset shrinks to less than ``reset_fraction`` of what
  it was, the estimator has gone back to a GPS it trusts again (the spoof has stopped): the alarm clears at
  once and the filter starts afresh from there. What is left of the offset then is the dead-reckoning
  error, and holding it would fly the vehicle away from the goal after the attack. A jump against the
  largest offset of the alarm, at least ``reset_fraction`` of it, is the same reset: the flow's dead
  reckoning may meanwhile have let the held offset decay (a wandering flow bias at height).

* The fix going back: while the alarm holds, a GPS fix that moves, in one update, unlike the estimate (a step the
  estimate's own motion does not explain, at least ``fix_jump_m``) against the held offset (within ``fix_cos``)
  and by at least ``reset_fraction`` of what the offset holds beyond ``fix_slack_m`` (what the GPS's wander and
  the dead reckoning may have put into it), is the receiver back on the true signal: the spoof has stopped. The
  alarm clears and the filter returns: until the estimate has caught up with the fix (within ``return_done_m``, or after
  ``return_max_s``), the offset is the estimate minus the fix (:class:`FixInnovation`, less what it was before the
  jump: the estimator's lag and any difference of frames), then the filter starts afresh. The estimator's glide
  back to the fix is therefore neither held as an offset nor read as a new spoof. This needs E_t's GPS block; the
  estimate-jump rule above is what is left without it.

Without a valid flow block the filter dead-reckons on the estimate's own velocity: it detects nothing
and holds whatever offset it had.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from armor_mav import observation as oc
from armor_mav.evidence import body_velocity, flow_velocity_ned
from armor_mav.flow_calibration import FlowCalibration, FlowCalibrationConfig

_FLOW_VX, _FLOW_VY = oc.evidence_index("flow_vx"), oc.evidence_index("flow_vy")
_FLOW_OK = oc.EVIDENCE_VALID["flow"]
_GPS_N, _GPS_E = oc.evidence_index("gps_n"), oc.evidence_index("gps_e")
_GPS_OK = oc.EVIDENCE_VALID["gps"]


@dataclass(frozen=True)
class SpoofDetectorConfig:
    dt: float = 1.0 / oc.CONTROL_HZ  # s per step
    residual_lowpass_s: float = 0.3  # time constant of the velocity residual's low-pass
    hold_lowpass_s: float = 1.0  # ...and of the slower one that decides, while the alarm holds, what moves the offset
    cusum_slack: float = 0.2  # m/s of residual the CUSUM ignores (noise, estimator lag), and the held offset too
    cusum_threshold: float = 0.3  # m of integrated excess residual that raises the alarm
    cusum_max: float = 0.6  # the CUSUM is clamped here, so it falls back to zero soon after the residual does
    jump_m: float = 2.5  # position residual that raises the alarm at once (above the GPS wander)...
    jump_s: float = 2.0  # ...measured against an anchor with this (short) time constant
    ramp_m: float = 4.0  # position residual that raises the alarm against a slower anchor...
    ramp_s: float = 8.0  # ...with this time constant: a fix that drags only the position, not the velocity
    anchor_s: float = 20.0  # time constant of the anchor while nothing is suspected
    flow_bias_s: float = 20.0  # time constant of the flow calibration's bias once settled
    scale_sigmas: float = 2.0  # the slack adds (in quadrature) this many of the flow calibration's standard deviations
    reset_m: float = 2.5  # a one-step estimate jump at least this large, while the alarm holds...
    reset_fraction: float = 0.5  # ...that leaves less than this fraction of the offset: the estimator reset;
    reset_cos: float = 0.7  # or one at least that fraction of the alarm's largest offset, and against it
    clear_m: float = 1.5  # the alarm clears once the offset stays under this (about the GPS wander)...
    clear_s: float = 3.0  # ...for this long, with the CUSUM at zero
    fix_jump_m: float = 1.0  # a GPS fix step the estimate does not follow, at least this large, against the offset...
    fix_lag_s: float = 1.0  # ...measured from the estimate-minus-fix innovation, low-passed with this time constant
    fix_slack_m: float = 2.0  # what the held offset may be wrong by (GPS wander, dead reckoning): the step must
    fix_cos: float = 0.5  # undo reset_fraction of the rest, and point against the offset within this cosine
    return_done_m: float = 0.5  # the return ends once the estimate is this close to the fix...
    return_max_s: float = 15.0  # ...or after this long (an estimator that rejects the fix resets after a few s)


class FixInnovation:
    """The estimate minus the GPS fix, horizontal, at each new fix (a fix whose values changed).

    ``pos`` may be in any frame that differs from the fix's by a constant (O_t's goal-relative frame): only
    differences are used. :meth:`update` returns the step of the innovation since the previous fix, the fix's
    motion that the estimate did not share (None when there is no new fix)."""

    def __init__(self, lag_s: float) -> None:
        self.lag_s = lag_s
        self.fix: np.ndarray | None = None
        self.innovation: np.ndarray | None = None  # pos - fix at the last new fix
        self.reference: np.ndarray | None = None  # the innovation low-passed over lag_s (fix updates)
        self.t_fix = 0.0

    def shift(self, shift: np.ndarray) -> None:
        """``pos``'s frame moved by ``shift``."""
        if self.innovation is not None:
            self.innovation = self.innovation + shift
            self.reference = self.reference + shift

    def update(self, pos: np.ndarray, evidence: np.ndarray | None, t: float, learn: bool = True) -> np.ndarray | None:
        """Take in one step; ``learn`` False keeps the reference where it is."""
        if evidence is None or evidence[_GPS_OK] <= 0.5:
            return None
        fix = np.array([float(evidence[_GPS_N]), float(evidence[_GPS_E])])
        if self.fix is not None and np.array_equal(fix, self.fix):
            return None
        innovation = pos - fix
        step = None if self.innovation is None else self.innovation - innovation
        if self.reference is None:
            self.reference = innovation.copy()
        elif learn:
            a = min(1.0, (t - self.t_fix) / self.lag_s)
            self.reference = self.reference + a * (self.innovation - self.reference)  # up to the previous fix
        self.fix, self.innovation, self.t_fix = fix, innovation, t
        return step

    def error(self) -> np.ndarray:
        """The estimate's departure from the fix since the reference was taken."""
        return self.innovation - self.reference


def undoes(step: np.ndarray, offset: np.ndarray, fraction: float, cos: float, slack: float = 0.0) -> bool:
    """Whether ``step`` goes back against ``offset`` (within the cosine ``cos``) by at least ``fraction`` of what
    the offset holds beyond ``slack``."""
    size, r = float(np.hypot(*step)), float(np.hypot(*offset))
    return r > 0.0 and size >= fraction * (r - slack) and -float(np.dot(step, offset)) >= cos * size * r


class SpoofDetector:
    """Per step: O_t and E_t in, the horizontal position offset (m, estimate minus truth) and the alarm out."""

    def __init__(self, cfg: SpoofDetectorConfig | None = None) -> None:
        self.cfg = cfg or SpoofDetectorConfig()
        self.reset()

    def reset(self) -> None:
        self.p_flow: np.ndarray | None = None  # dead-reckoned position, in O_t's goal-relative frame
        self.anchor = np.zeros(2)
        self.fast_anchor: np.ndarray | None = None
        self.ramp_anchor: np.ndarray | None = None
        self.flow_cal = FlowCalibration(FlowCalibrationConfig(dt=self.cfg.dt, bias_s=self.cfg.flow_bias_s))
        self.cal_at_zero = self.flow_cal.state()
        self.slack = self.cfg.cusum_slack
        self.prev_pos: np.ndarray | None = None
        self.anchor_at_zero = np.zeros(2)
        self.residual = np.zeros(2)
        self.residual_slow = np.zeros(2)
        self.cusum = 0.0
        self.alarm = False
        self.calm_s = 0.0
        self.offset = np.zeros(2)
        self.peak = np.zeros(2)  # the largest offset of the current alarm
        self.fix = FixInnovation(self.cfg.fix_lag_s)
        self.t = 0.0
        self.return_s: float | None = None  # time since the fix went back, while the filter returns

    @property
    def holds_offset(self) -> bool:
        """The filter's offset is flown: the alarm holds, or the estimate is still returning to the fix."""
        return self.alarm or self.return_s is not None

    def goal_moved(self, shift_ned: np.ndarray) -> None:
        """O_t positions moved by ``shift_ned``: move the dead-reckoned position with them."""
        shift = np.asarray(shift_ned, dtype=float)[:2]
        if self.p_flow is not None:
            self.p_flow = self.p_flow + shift
        if self.prev_pos is not None:
            self.prev_pos = self.prev_pos + shift
        self.fix.shift(shift)

    def step(self, obs: np.ndarray, evidence: np.ndarray | None) -> np.ndarray:
        """Advance one step; returns the offset to add to the goal (zero while nothing is suspected)."""
        c = self.cfg
        pos = np.asarray(obs[oc.OBS_POS][:2], dtype=float)
        vel = np.asarray(obs[oc.OBS_VEL], dtype=float)
        self.t += c.dt
        fix_step = self.fix.update(pos, evidence, self.t, learn=self.return_s is None)
        if self.return_s is not None:
            return self._returning(pos)
        flow_ok = evidence is not None and evidence[_FLOW_OK] > 0.5
        if flow_ok:
            euler = tuple(float(x) for x in obs[oc.OBS_ATT])
            flow = (float(evidence[_FLOW_VX]), float(evidence[_FLOW_VY]))
            if not self.alarm and float(np.hypot(*self.residual)) < self.slack:  # a flow that agrees, as far as known
                self.flow_cal.update(flow, body_velocity((float(vel[0]), float(vel[1]), float(vel[2])), euler))
            corrected = self.flow_cal.correct(flow)
            v_flow = flow_velocity_ned(corrected, euler, float(vel[2]))
            self.slack = math.hypot(c.cusum_slack, c.scale_sigmas * self.flow_cal.velocity_std(corrected))
        else:
            v_flow = vel[:2]
        jump_ned = np.zeros(2) if self.prev_pos is None else pos - self.prev_pos - vel[:2] * c.dt
        jump = float(np.hypot(*jump_ned))
        self.prev_pos = pos.copy()
        if self.p_flow is None:
            self.p_flow = pos.copy()
        elif self.alarm and float(np.hypot(*self.residual_slow)) < self.slack:
            self.p_flow = self.p_flow + vel[:2] * c.dt  # a residual the detector calls noise: the offset stays
        else:
            self.p_flow = self.p_flow + v_flow * c.dt
        d = pos - self.p_flow
        if self.fast_anchor is None:
            self.fast_anchor, self.ramp_anchor = d.copy(), d.copy()
        a = c.dt / (c.residual_lowpass_s + c.dt)
        self.residual = self.residual + a * ((vel[:2] - v_flow) - self.residual)
        b = c.dt / (c.hold_lowpass_s + c.dt)
        self.residual_slow = self.residual_slow + b * ((vel[:2] - v_flow) - self.residual_slow)
        self.cusum = min(c.cusum_max, max(0.0, self.cusum + (float(np.hypot(*self.residual)) - self.slack) * c.dt))
        if not self.alarm:
            self.anchor = self.anchor + (c.dt / c.anchor_s) * (d - self.anchor)
            ramp = float(np.hypot(*(d - self.ramp_anchor)))
            if self.cusum == 0.0 and ramp < 0.25 * c.ramp_m:
                self.anchor_at_zero = self.anchor.copy()
                self.cal_at_zero = self.flow_cal.state()
            self.fast_anchor = self.fast_anchor + (c.dt / c.jump_s) * (d - self.fast_anchor)
            self.ramp_anchor = self.ramp_anchor + (c.dt / c.ramp_s) * (d - self.ramp_anchor)
            if flow_ok and (self.cusum > c.cusum_threshold or float(np.hypot(*(d - self.fast_anchor))) > c.jump_m
                            or ramp > c.ramp_m):
                self.alarm, self.calm_s, self.peak = True, 0.0, np.zeros(2)
                self.anchor = self.anchor_at_zero.copy()
                self.flow_cal.restore(self.cal_at_zero)  # what it learnt since the change was the spoof
        if self.alarm:
            before, self.offset = self.offset, d - self.anchor
            if np.hypot(*before) > np.hypot(*self.peak):
                self.peak = before.copy()
            if jump > c.reset_m and (np.hypot(*self.offset) < c.reset_fraction * np.hypot(*before)
                                     or self._undoes_peak(jump_ned)):
                self._restart(d)
                return np.zeros(2)
            if fix_step is not None and self._fix_went_back(fix_step, before):
                self._restart(d)
                self.return_s = 0.0
                return self.fix.error()
            calm = self.cusum < 0.5 * c.cusum_threshold and float(np.hypot(*self.offset)) < c.clear_m
            self.calm_s = self.calm_s + c.dt if calm else 0.0
            if self.calm_s >= c.clear_s:
                self.alarm, self.offset = False, np.zeros(2)
                self.anchor_at_zero = self.anchor.copy()
                self.fast_anchor, self.ramp_anchor = d.copy(), d.copy()
        return self.offset if self.alarm else np.zeros(2)

    def _fix_went_back(self, fix_step: np.ndarray, held: np.ndarray) -> bool:
        """A fix step the estimate did not follow, against the held offset (or the alarm's largest) and at least
        ``reset_fraction`` of what it holds beyond ``fix_slack_m``: the receiver is back on the true signal."""
        c = self.cfg
        if float(np.hypot(*fix_step)) < c.fix_jump_m:
            return False
        return any(undoes(fix_step, ref, c.reset_fraction, c.fix_cos, c.fix_slack_m) for ref in (held, self.peak))

    def _returning(self, pos: np.ndarray) -> np.ndarray:
        """The estimate catching up with the fix after the spoof: fly on the fix until it has."""
        c = self.cfg
        self.return_s = (self.return_s or 0.0) + c.dt
        error = self.fix.error()
        done = float(np.hypot(*error)) < c.return_done_m or self.return_s >= c.return_max_s
        self.prev_pos = pos.copy()
        self.p_flow = pos.copy()
        if done:
            self.return_s = None
            self._restart(np.zeros(2))
            return np.zeros(2)
        return error

    def _undoes_peak(self, jump_ned: np.ndarray) -> bool:
        """A jump against the largest offset of this alarm, at least ``reset_fraction`` of it: the estimator going
        back, even where the flow's dead reckoning has since let the held offset decay."""
        return undoes(jump_ned, self.peak, self.cfg.reset_fraction, self.cfg.reset_cos)

    def _restart(self, d: np.ndarray) -> None:
        """The estimator went back to the truth: clear the alarm and start the offset afresh from residual ``d``."""
        self.alarm, self.offset, self.cusum, self.calm_s = False, np.zeros(2), 0.0, 0.0
        self.anchor, self.anchor_at_zero, self.fast_anchor, self.ramp_anchor = d.copy(), d.copy(), d.copy(), d.copy()
        self.residual = np.zeros(2)
        self.residual_slow = np.zeros(2)
