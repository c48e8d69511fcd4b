"""The control tick, without sockets or I/O: telemetry in, setpoint out, then what to report.

A tick is split where the setpoint leaves, so nothing but the controller stands between the
telemetry and the setpoint: :meth:`ControlTick.decide` builds O_t, runs the controller and the
safety layer and returns the setpoint to send; the caller sends it; :meth:`ControlTick.conclude`
then does the bookkeeping (alerts, waypoints, the tick record) and returns what to report, log and
whether to stop. :class:`TickTrigger` says when a tick is due. Per-tick timings are kept in
:class:`TickStats`, whose memory does not grow with the flight.

E_t (the sensor evidence) comes from an ``evidence(t_s)`` callable: before the controller for one that
reads it (``needs_evidence``), otherwise after the setpoint is out, for the tick record and the
evidence geofence (:mod:`.fence_evidence`), whose verdict the next tick's safety check applies.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from armor_mav.carrot import believed_offset, fly_through
from armor_mav.daemon.alerts import Alert, AttackDetector
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.controller_adapter import plain_info
from armor_mav.daemon.fence_evidence import EvidenceFence
from armor_mav.daemon.phases import EXIT_ERROR, EXIT_OK
from armor_mav.daemon.records import AlertRecord, Record, SafetyRecord, TickRecord
from armor_mav.daemon.safety import SafetyLayer, SafetyVerdict
from armor_mav.observation import OBS_DIM, observation_from_mavlink, setpoint_from_action

ATTITUDE_SLACK_MS = 2  # an ATTITUDE this much older than the LOCAL_POSITION_NED is of the same instant
EARLY_MS = 2  # a tick due this much later still runs now (the autopilot's ms clock jitters)
_NO_TICK: tuple = ()
RECENT_TICKS = 8192  # per-tick samples kept exactly (the latest); older ones live on in a histogram
HIST_BINS_PER_DECADE = 200  # the histogram's resolution: about 1.2 % of the value
HIST_DECADES = 8  # 1 us .. 100 s


class TickStats:
    """Per-tick samples (us) in bounded memory: the latest ``keep`` exactly, every one in a log histogram.

    Percentiles are exact while the flight has no more than ``keep`` samples (numpy's linear
    interpolation over them), and read from the histogram (within its bin width) after that.
    """

    def __init__(self, keep: int = RECENT_TICKS) -> None:
        self._recent: deque[float] = deque(maxlen=keep)
        self._hist = np.zeros(HIST_BINS_PER_DECADE * HIST_DECADES + 2, dtype=np.int64)  # + under, over
        self.count = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, value: float) -> None:
        self._recent.append(value)
        self.count += 1
        if math.isfinite(value):
            self.total += value
            self.max = max(self.max, value)
        self._hist[self._bin(value)] += 1

    @staticmethod
    def _bin(value: float) -> int:
        if not value >= 1.0:  # below 1 us, or NaN
            return 0
        k = int(math.log10(value) * HIST_BINS_PER_DECADE) + 1
        return min(k, HIST_BINS_PER_DECADE * HIST_DECADES + 1)

    def recent(self) -> list[float]:
        """The latest samples, oldest first (all of them while there are no more than ``keep``)."""
        return list(self._recent)

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0..100) of every sample so far; 0.0 when there is none."""
        if self.count == 0:
            return 0.0
        if self.count <= len(self._recent):
            return float(np.percentile(np.asarray(self._recent), q))
        rank = q / 100.0 * (self.count - 1)
        k = int(np.searchsorted(np.cumsum(self._hist), rank, side="right"))
        if k == 0:
            return 1.0
        return float(10 ** (min(k, HIST_BINS_PER_DECADE * HIST_DECADES) / HIST_BINS_PER_DECADE))  # the bin's top


class TickTrigger:
    """Pairs LOCAL_POSITION_NED with the ATTITUDE of the same autopilot instant and rate-limits the ticks
    on the autopilot clock. Each ``on_*`` call returns the LOCAL_POSITION_NED messages due for a tick."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ms = 1000.0 / rate_hz
        self._next_ms = -math.inf
        self._pending: Any = None

    def on_local(self, lp: Any, attitude: Any) -> tuple:
        stale, self._pending = self._pending, lp
        # a LOCAL_POSITION_NED whose ATTITUDE never came ticks on the attitude we have
        first = (stale,) if stale is not None and self._due(stale.time_boot_ms) else _NO_TICK
        return first + self.on_attitude(attitude)

    def on_attitude(self, attitude: Any) -> tuple:
        lp = self._pending
        if lp is None or attitude is None or attitude.time_boot_ms + ATTITUDE_SLACK_MS < lp.time_boot_ms:
            return _NO_TICK
        self._pending = None
        return (lp,) if self._due(lp.time_boot_ms) else _NO_TICK

    def _due(self, t: int) -> bool:
        if self._next_ms - t > 1000:  # autopilot clock went backwards (restart)
            self._next_ms = -math.inf
        if t + EARLY_MS < self._next_ms:
            return False
        self._next_ms = self._next_ms + self.period_ms if t - self._next_ms < self.period_ms else t + self.period_ms
        return True


@dataclass
class Decision:
    """What :meth:`ControlTick.decide` worked out; ``verdict.setpoint`` is what to send."""

    t_s: float  # autopilot time of the telemetry
    pos: np.ndarray
    goal: np.ndarray
    obs: np.ndarray
    reset: bool
    action: np.ndarray
    info: dict
    error: str  # the controller's exception, "" if it ran
    compute_s: float
    setpoint: np.ndarray  # what the action asks for
    verdict: SafetyVerdict
    evidence: np.ndarray | None = None  # E_t, when the controller read it


@dataclass
class TickOutcome:
    """What to do once the setpoint is out, in order: send ``texts``, log ``records`` then ``record``."""

    record: TickRecord
    texts: list[tuple[str, str]] = field(default_factory=list)  # (STATUSTEXT, severity)
    records: list[Record] = field(default_factory=list)  # safety holds and alerts
    alerts: list[Alert] = field(default_factory=list)
    stops: list[tuple[int, str]] = field(default_factory=list)  # (exit code, reason)
    notes: list[str] = field(default_factory=list)  # progress lines for the console
    error: str = ""  # an internal error to report
    distance: float = 0.0  # distance from the believed position to the tick's goal (m)


class ControlTick:
    """One control tick at a time: controller, safety layer, attack detector and waypoint progress."""

    def __init__(self, controller: Any, cfg: DaemonConfig,
                 act: Callable[[np.ndarray], tuple[np.ndarray, dict]] | None = None,
                 evidence: Callable[[float], np.ndarray] | None = None) -> None:
        self.ctrl = controller
        self._act = act or controller.act
        self._evidence = evidence
        self._reads_evidence = evidence is not None and bool(getattr(controller, "needs_evidence", False))
        if hasattr(controller, "set_rate"):  # a controller that integrates over its step (pid-ekf)
            controller.set_rate(cfg.rate_hz)
        self.cfg = cfg
        self.safety = SafetyLayer(cfg.safety)
        self.fence = EvidenceFence(cfg.safety, cfg.rate_hz)
        self.detector = AttackDetector(cfg.alerts)
        self.wp = 0
        self.ticks = 0
        self.latency = TickStats()  # telemetry read -> setpoint sent (us)
        self.compute = TickStats()  # the controller alone (us)
        self.alerts: list[Alert] = []
        self.mission_done = False
        self._reset_pending = False
        self._last_reason = ""
        self._settle_since: float | None = None
        self._active_since: float | None = None

    @property
    def latencies_us(self) -> list[float]:
        """The latest tick latencies (us), at most ``RECENT_TICKS``; :attr:`latency` has the whole flight."""
        return self.latency.recent()

    @property
    def compute_us(self) -> list[float]:
        """The latest controller compute times (us), at most ``RECENT_TICKS``."""
        return self.compute.recent()

    @property
    def goal(self) -> np.ndarray:
        wps = self.cfg.waypoints
        return np.asarray(wps[min(self.wp, len(wps) - 1)], dtype=float)

    def request_reset(self) -> None:
        """Reset the controller before the next tick (control starts)."""
        self._reset_pending = True

    def hold(self, position: np.ndarray | None) -> np.ndarray:
        """The hold setpoint (last accepted setpoint, else ``position``)."""
        return self.safety.hold(position)

    def decide(self, lp: Any, att: Any) -> Decision:
        """O_t from LOCAL_POSITION_NED + ATTITUDE (None: O_t is NaN), the controller, the safety layer."""
        pos = np.array([lp.x, lp.y, lp.z], dtype=float)
        goal = self.goal
        reset = self._reset_pending
        if reset:
            self.ctrl.reset()
            self.fence.reset()
            self._reset_pending = False
        if att is None:
            obs = np.full(OBS_DIM, np.nan, dtype=np.float32)
            att_age = math.inf
        else:
            obs = observation_from_mavlink(lp, att, goal)
            att_age = abs(lp.time_boot_ms - att.time_boot_ms) / 1000.0
        t_s = lp.time_boot_ms / 1000.0
        fly_through(self.ctrl, self.wp < len(self.cfg.waypoints) - 1)  # every waypoint but the last
        c0 = time.perf_counter()
        error = ""
        evidence = None
        try:
            if self._reads_evidence:
                evidence = self._evidence(t_s)
                action, info = self.ctrl.act(obs, evidence=evidence)
            else:
                action, info = self._act(obs)
            action = np.asarray(action, dtype=np.float64).reshape(3)
        except Exception as e:
            action, info, error = np.full(3, np.nan), {}, f"{type(e).__name__}: {e}"
        compute_s = time.perf_counter() - c0
        sp = setpoint_from_action(pos, action) if np.all(np.isfinite(action)) else np.full(3, np.nan)
        verdict = self.safety.check(sp, obs, pos, att_age, compute_s, t_s, self.fence.reason)
        return Decision(t_s, pos, goal, obs, reset, action, info, error, compute_s, sp, verdict, evidence)

    def conclude(self, d: Decision, latency_us: float) -> TickOutcome:
        """After the setpoint went out: alerts, the tick record, waypoint progress, stop conditions."""
        self.ticks += 1
        self.latency.add(latency_us)
        self.compute.add(d.compute_s * 1e6)
        v = d.verdict
        texts: list[tuple[str, str]] = []
        records: list[Record] = []
        stops: list[tuple[int, str]] = []
        error = ""
        if d.error:
            error = f"controller failed: {d.error}"
            texts.append(("ARMOR: controller error, holding", "error"))
            stops.append((EXIT_ERROR, error))
        if not v.ok and v.reason != self._last_reason:
            texts.append((f"ARMOR hold: {v.reason}"[:50], "warning"))
            records.append(SafetyRecord(v.reason, hold=v.setpoint.tolist()))
        self._last_reason = v.reason
        info = plain_info(d.info)
        alerts = self.detector.update(d.t_s, info.get("attack_probs"), info.get("sigma"))
        for a in alerts:
            texts.append((a.text, "warning" if a.event == "suspected" else "info"))
            records.append(AlertRecord(a.t, d.t_s, a.kind, a.event, a.p, a.sigma_ratio, a.text))
        self.alerts += alerts
        if d.evidence is None and self._evidence is not None:
            d.evidence = self._evidence(d.t_s)
        if d.evidence is not None:
            info["evidence"] = d.evidence.tolist()  # logged beside the controller's info (TickRecord.INFO_SCHEMA)
        self.fence.update(d.pos, d.obs, d.evidence)
        record = TickRecord(self.ticks, d.t_s, self.wp, d.goal.tolist(), d.pos.tolist(), d.obs.tolist(), d.reset,
                            d.action.tolist(), d.setpoint.tolist(), v.setpoint.tolist(), v.ok, v.reason,
                            d.compute_s * 1e6, latency_us, sorted(self.detector.active), info)
        out = TickOutcome(record, texts, records, alerts, stops, error=error)
        out.distance = self._progress(self._believed_position(d), d.t_s, out)
        if self._active_since is None:
            self._active_since = d.t_s
        elif self.cfg.fly_for_s is not None and d.t_s - self._active_since >= self.cfg.fly_for_s:
            out.stops.append((EXIT_OK, f"flew for {self.cfg.fly_for_s:g} s"))
        return out

    def _believed_position(self, d: Decision) -> np.ndarray:
        """Where the controller believes the vehicle truly is: the estimate less the spoofed offset it measures (a
        carrot's is kept in the carrot's own O_t). Waypoints are judged there: a controller that holds a spoofed
        offset parks the estimate that far from the goal it flies the vehicle to."""
        held = getattr(self.ctrl, "believed_offset", None)
        off = held if held is not None else believed_offset(d.obs, d.info)
        return d.pos if off is None else d.pos - np.asarray(off, dtype=float)

    def _progress(self, pos: np.ndarray, t_s: float, out: TickOutcome) -> float:
        """Move on to the next waypoint after ``settle_s`` with the believed position (:meth:`_believed_position`)
        inside the acceptance radius; returns its distance to the goal."""
        dist = float(np.linalg.norm(pos - self.goal))
        if dist > self.cfg.acceptance_radius:
            self._settle_since = None
            return dist
        if self._settle_since is None:
            self._settle_since = t_s
        if t_s - self._settle_since >= self.cfg.settle_s:
            self._settle_since = None
            if self.wp < len(self.cfg.waypoints) - 1:
                old_goal = self.goal
                self.wp += 1
                self.ctrl.goal_moved(old_goal - self.goal)
                out.notes.append(f"waypoint {self.wp} reached, next {tuple(self.goal)}")
            elif not self.mission_done:
                self.mission_done = True
                out.texts.append(("ARMOR: goal reached", "info"))
                if self.cfg.exit_at_goal:
                    out.stops.append((EXIT_OK, "goal reached"))
        return dist
