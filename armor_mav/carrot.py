"""A lookahead carrot: any controller flies a far goal as a chain of near ones.

The learned controllers were trained on goals a few metres to a few tens of metres away; O_t's
position block (vehicle minus goal) far outside that range is out of their distribution. ``Carrot``
wraps a controller and hands it O_t relative to a carrot placed ``lookahead_m`` ahead of the vehicle's
estimated position, horizontally, on the line to the real goal, at the goal's altitude (the real goal
itself once it is that close).

The carrot only ever moves towards the goal, and only once that brings it at least ``step_m`` nearer
(``step_m = 0``: every step). Progress is judged by the carrot, not by the vehicle's distance to it: a
controller that corrects a spoofed position parks its estimate an offset away from the carrot, and a
carrot waiting for the estimate to arrive would stall it. A controller that reports ``offset`` in its act
info (pid-ekf and armor-ekf: the spoofed offset their filter measures, m) or ``recon`` (the student: its
estimate of the clean O_t, in ``OBS_SCALE`` units) has the carrot placed from the position it believes true;
for the others a spoofed offset pointing backwards along the leg by more than about ``lookahead_m - step_m``
stalls the carrot until the spoof ends.

While the carrot is ahead (a far leg) the wrapped controller steers and the carrot sets the pace: the
action's horizontal part is lengthened, in the controller's own direction, to as far as one action allows,
as the plain autopilot flies a leg (``cruise``; a learned policy trained on near goals cruises at about half
that). Near the goal the horizontal action is the controller's own, except near a waypoint that more legs follow
(``pass_through``, set by whoever flies the mission): that one is flown through at the cruise pace, as an
autopilot flies through a mission's intermediate waypoints. On every leg the action is kept from
putting the setpoint more than ``floor_m`` below the goal's altitude: a learned policy that has come a long way
low may otherwise sink into the ground on the last metres to a low goal.

Every move is reported to the wrapped controller through ``goal_moved``, exactly as a waypoint switch
is, so a controller that differences successive observations keeps what it holds (the student's
GPS-offset estimate) across carrot moves and waypoint switches.

The wrapper reads nothing but O_t, so the same object serves the env, evaluate, campaigns and the
daemon.
"""

from __future__ import annotations

import numpy as np

from armor_mav import observation as oc


class Carrot:
    """``Carrot(inner, lookahead_m)`` behaves as ``inner`` (reset, act, goal_moved, attributes)."""

    def __init__(self, inner, lookahead_m: float = 15.0, step_m: float = 5.0, floor_m: float = 1.0,
                 cruise: bool = True) -> None:
        if not lookahead_m > 0.0:
            raise ValueError(f"carrot lookahead must be positive, got {lookahead_m!r}")
        if not 0.0 <= step_m < lookahead_m:
            raise ValueError(f"carrot step must be in [0, lookahead), got {step_m!r}")
        self.inner, self.lookahead_m, self.step_m = inner, float(lookahead_m), float(step_m)
        self.floor_m, self.cruise = float(floor_m), bool(cruise)
        self.name = getattr(inner, "name", "controller")
        self.reset_carrot()

    def __getattr__(self, item):  # needs_privileged, needs_evidence, student, ... of the wrapped controller
        if item == "inner":  # not set yet (a copy being built): no recursion
            raise AttributeError(item)
        return getattr(self.inner, item)

    def reset_carrot(self) -> None:
        self.offset = np.zeros(3)  # carrot minus real goal (NED m); zero: the carrot is the goal
        self._placed = False  # False: place the carrot afresh at the next step (flight start, new goal)
        self._acted = False  # the wrapped controller has seen an O_t since its reset
        self.believed_offset = np.zeros(3)  # the wrapped controller's estimate of the spoofed position offset (m)
        self.pass_through = False  # the goal is a waypoint flown through, not stopped at: cruise up to it

    def reset(self) -> None:
        self.reset_carrot()
        self.inner.reset()

    def goal_moved(self, shift_ned: np.ndarray) -> None:
        """The real goal moved (``shift_ned`` = old goal - new goal). The carrot stays where it is in the
        world, so the wrapped controller's last O_t is still right; its offset from the new goal grows by
        ``shift_ned``, and it is re-placed, towards the new goal, at the next step."""
        self.offset = self.offset + np.asarray(shift_ned, np.float64)
        self._placed = False

    def carrot_offset(self, rel: np.ndarray) -> np.ndarray:
        """Where the carrot belongs, relative to the real goal, for a vehicle at ``rel`` (vehicle - goal): at the
        goal's altitude, ``lookahead_m`` ahead horizontally (the vertical error is handed on whole, so a
        controller that sinks on a long leg keeps seeing the climb it owes)."""
        d = float(np.hypot(rel[0], rel[1]))
        if d <= self.lookahead_m:
            return np.zeros(3)
        f = 1.0 - self.lookahead_m / d
        return np.array([rel[0] * f, rel[1] * f, 0.0])

    def _update(self, rel: np.ndarray) -> None:
        """Move the carrot for a vehicle believed at ``rel`` (vehicle - goal)."""
        new = self.carrot_offset(rel)
        if self._placed and np.any(new != 0.0) and np.linalg.norm(new) > np.linalg.norm(self.offset) - self.step_m:
            new = self.offset  # it would not bring the carrot step_m nearer the goal: it stays
        if self._acted and np.any(new != self.offset):
            self.inner.goal_moved(self.offset - new)  # the O_t it saw last, re-expressed from the new carrot
        self.offset = new
        self._placed = True

    def act(self, obs: np.ndarray, privileged: np.ndarray | None = None, **kwargs):
        """The wrapped controller's act on O_t re-expressed from the carrot (other inputs passed on as given)."""
        obs = np.array(obs, dtype=np.float32)
        rel = obs[oc.OBS_POS].astype(np.float64)
        if np.all(np.isfinite(rel)):
            self._update(rel - self.believed_offset)
        obs[oc.OBS_POS] = (rel - self.offset).astype(np.float32)
        if privileged is not None:
            kwargs["privileged"] = privileged
        action, info = self.inner.act(obs, **kwargs)
        if self.cruise and (self.pass_through or np.any(self.offset != 0.0)):
            action = self.at_cruise(action)
        if np.isfinite(rel[2]):
            action = self.above_floor(action, float(rel[2]))
        self._acted = True
        self._believe(obs, info)
        return action, info

    @staticmethod
    def at_cruise(action):
        """``action`` with its horizontal part lengthened, in its own direction, until its larger component is 1:
        as far as one action allows, as the plain autopilot flies a leg."""
        a = np.array(action, dtype=np.float32)
        m = float(np.max(np.abs(a[:2])))
        if np.isfinite(m) and m > 1e-3:
            a[:2] = a[:2] / m
        return a

    def above_floor(self, action, rel_z: float):
        """``action`` with its vertical part limited so the setpoint lies at most ``floor_m`` below the goal's
        altitude, for a vehicle ``rel_z`` (m, NED down) below the goal."""
        a = np.array(action, dtype=np.float32)
        deepest = (self.floor_m - rel_z) / oc.ACTION_SCALE
        if a[2] > deepest:
            a[2] = max(-1.0, deepest)
        return a

    def _believe(self, obs: np.ndarray, info: object) -> None:
        """Keep the wrapped controller's estimate of the spoofed offset, where its act info gives one."""
        b = believed_offset(obs, info)
        if b is not None:
            self.believed_offset = b


def believed_offset(obs: np.ndarray, info: object) -> np.ndarray | None:
    """A controller's estimate of the spoofed position offset (NED m, estimate minus truth) from the act info it
    returned for O_t ``obs``: ``offset`` (m) where it reports one (pid-ekf, armor-ekf: their filter's), else what
    its ``recon`` (the student's clean O_t) implies; None where it says nothing finite."""
    if not isinstance(info, dict):
        return None
    if np.shape(info.get("offset")) == (3,):
        b = np.asarray(info["offset"], np.float64)
    elif np.shape(info.get("recon")) == (oc.OBS_DIM,):
        recon_pos = np.asarray(info["recon"], np.float64)[oc.OBS_POS] * oc.OBS_SCALE[oc.OBS_POS]
        b = np.asarray(obs, np.float64)[oc.OBS_POS] - recon_pos
    else:
        return None
    return b if np.all(np.isfinite(b)) else None


def fly_through(controller, through: bool) -> None:
    """Tell a carrot whether its goal is a waypoint flown through (more legs follow); other controllers have no
    such notion and are left alone."""
    if hasattr(controller, "pass_through"):
        controller.pass_through = through
