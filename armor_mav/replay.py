"""Replay a flight log: summary, plot, and an open-loop re-run of a controller.

Times are the autopilot's clock (``time_boot_ms`` of LOCAL_POSITION_NED, in s), so a flight
flown against a faster-than-real-time SITL reads in simulated seconds. Wall-clock log times
of other messages are mapped onto that clock through the logged LOCAL_POSITION_NED messages.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from armor_mav.daemon.alerts import UNCERTAINTY, AlertConfig, AttackDetector
from armor_mav.daemon.controller_adapter import plain_info
from armor_mav.daemon.records import AlertRecord, GroundTruthRecord, SafetyRecord, StateRecord, TickRecord
from armor_mav.flightlog import FlightData, mavlink_topic, read_flight
from armor_mav.observation import ATTACK_CLASSES, CONTROL_HZ

DETECT_SLACK_S = 2.0  # an alert this long after an attack's announced end still counts as detecting it
PATH_STEP_M = 0.25


def _num(value: Any) -> float:
    """A logged number, NaN where the field is missing or not a number (a log from another writer)."""
    return float(value) if isinstance(value, (int, float)) else float("nan")


def _arr(values: Any) -> np.ndarray:
    """JSON list (null = NaN) -> float array."""
    return np.array([np.nan if v is None else v for v in values], dtype=float)


@dataclass
class Flight:
    """The parts of a log that replay uses, as arrays."""

    data: FlightData
    t: np.ndarray  # tick times (s, autopilot clock)
    pos: np.ndarray  # (n, 3) estimated position NED
    goal: np.ndarray  # (n, 3)
    obs: np.ndarray  # (n, 12)
    action: np.ndarray  # (n, 3)
    reset: np.ndarray  # (n,) bool, controller reset before this tick
    ticks: list[dict]  # the /armor/tick payloads (TickRecord fields plus the controller's info)
    truth_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    clock: tuple[np.ndarray, np.ndarray] = field(default_factory=lambda: (np.zeros(0), np.zeros(0)))

    @property
    def controller(self) -> str | None:
        return self.data.metadata.get("flight", {}).get("controller")

    @property
    def imported(self) -> dict[str, Any] | None:
        """The ``import`` metadata of a log made by ``armor-mav import`` (None for a flown log)."""
        return self.data.metadata.get("import")

    def to_boot(self, log_time_ns: float) -> float:
        """Map a wall-clock log time onto the autopilot clock."""
        wall, boot = self.clock
        if len(wall) < 2:
            return float("nan")
        return float(np.interp(log_time_ns, wall, boot))


def path_length(points: np.ndarray, step: float = PATH_STEP_M) -> float:
    """Length of a path, counting a move only once it exceeds ``step`` metres (so sensor noise on a
    hovering vehicle does not add up to metres of flight)."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) < 2:
        return 0.0
    total, anchor = 0.0, pts[0]
    for p in pts[1:]:
        d = float(np.linalg.norm(p - anchor))
        if d >= step:
            total, anchor = total + d, p
    return total + float(np.linalg.norm(pts[-1] - anchor))


RX_LOCAL = mavlink_topic("rx", "LOCAL_POSITION_NED")
RX_STATUSTEXT = mavlink_topic("rx", "STATUSTEXT")
REPLAY_TOPICS = {TickRecord.TOPIC, AlertRecord.TOPIC, StateRecord.TOPIC, SafetyRecord.TOPIC, GroundTruthRecord.TOPIC,
                 RX_LOCAL, RX_STATUSTEXT, mavlink_topic("tx", "STATUSTEXT")}


def load(path: str | Path) -> Flight:
    fd = read_flight(path, REPLAY_TOPICS)
    ticks = [m.data for m in fd.on(TickRecord.TOPIC)]
    n = len(ticks)

    def col(key: str, width: int) -> np.ndarray:
        return np.array([_arr(r.get(key) or [None] * width) for r in ticks]).reshape(n, width)

    lps = fd.on(RX_LOCAL)
    clock = (np.array([m.log_time for m in lps], dtype=float),
             np.array([_num(m.data.get("time_boot_ms")) / 1000.0 for m in lps], dtype=float))
    if not lps and "import" in fd.metadata:  # an imported log is stamped with the autopilot's clock itself
        clock = (np.array([0.0, 1e18]), np.array([0.0, 1e9]))
    missing = next((i for i, r in enumerate(ticks) if "t_boot" not in r), None)
    if missing is not None:
        raise ValueError(f"{fd.path}: tick record {missing} has no t_boot (autopilot time): "
                         "not a log written by armor-mav connect")
    t = np.array([_num(r["t_boot"]) for r in ticks], dtype=float)
    fl = Flight(fd, t, col("pos", 3), col("goal", 3),
                col("obs", 12), col("action", 3), np.array([bool(r.get("reset")) for r in ticks]), ticks,
                clock=clock)
    truth = fd.on(GroundTruthRecord.TOPIC)
    if truth:
        fl.truth_t = np.array([fl.to_boot(m.log_time) for m in truth])
        fl.truth_pos = np.array([_arr(GroundTruthRecord.from_payload(m.data).pos) for m in truth])
    return fl


def attack_windows(fl: Flight) -> list[dict]:
    """Attack windows the SITL announced (STATUSTEXT ``ATTACK START ...`` / ``ATTACK END ...``)."""
    out: list[dict] = []
    open_: dict[str, dict] = {}
    for m in fl.data.on(RX_STATUSTEXT):
        text = str(m.data.get("text", "")).strip("\0 ")
        words = text.split()
        if len(words) < 3 or words[0] != "ATTACK":
            continue
        sensor, t = words[2], fl.to_boot(m.log_time)
        if words[1] == "START":
            w = {"sensor": sensor, "start": t, "end": None, "text": text}
            open_[sensor] = w
            out.append(w)
        elif words[1] == "END" and sensor in open_:
            open_.pop(sensor)["end"] = t
    return out


def alerts(fl: Flight) -> list[dict]:
    """The logged alerts (AlertRecord payloads), each with its autopilot time ``t_boot``."""
    out = []
    for m in fl.data.on(AlertRecord.TOPIC):
        a = AlertRecord.from_payload(m.data)
        if a.t_boot is None:
            a.t_boot = fl.to_boot(m.log_time)
        out.append(a.payload())
    return out


def summarize(fl: Flight) -> dict[str, Any]:
    """Duration, path length, attacks announced vs detected, final errors."""
    s: dict[str, Any] = {"file": str(fl.data.path), "complete": fl.data.complete, "controller": fl.controller,
                         "ticks": len(fl.t)}
    if fl.data.error:
        s["read_stopped"] = fl.data.error
    if len(fl.t):
        s["duration_s"] = float(fl.t[-1] - fl.t[0])
        s["path_length_m"] = path_length(fl.pos)
        s["goal"] = fl.goal[-1].tolist()
        s["final_error_est_m"] = float(np.linalg.norm(fl.pos[-1] - fl.goal[-1]))
        s["safety_holds"] = int(sum(1 for r in fl.ticks if not r.get("ok", True)))
        lat = np.array([_num(r.get("latency_us")) for r in fl.ticks], dtype=float)
        known = lat[np.isfinite(lat)]
        s["tick_latency_p50_us"] = float(np.percentile(known, 50)) if len(known) else float("nan")
        s["tick_latency_p99_us"] = float(np.percentile(known, 99)) if len(known) else float("nan")
    if len(fl.truth_pos):
        tp = fl.truth_pos[np.all(np.isfinite(fl.truth_pos), axis=1)]
        if len(tp):
            if len(fl.t):  # over the same (controlled) part of the flight as the estimate
                inside = (fl.truth_t >= fl.t[0]) & (fl.truth_t <= fl.t[-1])
                s["true_path_length_m"] = path_length(fl.truth_pos[inside])
            if len(fl.t):
                s["final_error_true_m"] = float(np.linalg.norm(tp[-1] - fl.goal[-1]))
    al = alerts(fl)
    s["alerts"] = [a.get("text") for a in al]
    windows = attack_windows(fl)
    for w in windows:
        end = w["end"] if w["end"] is not None else np.inf
        hits = [a for a in al if a.get("event") == "suspected" and a.get("kind") == w["sensor"]
                and w["start"] <= a["t_boot"] <= end + DETECT_SLACK_S]
        w["detected"] = bool(hits)
        w["detection_delay_s"] = float(hits[0]["t_boot"] - w["start"]) if hits else None
    s["attacks"] = windows
    s["attacks_announced"] = len(windows)
    s["attacks_detected"] = sum(1 for w in windows if w["detected"])
    res = fl.data.metadata.get("result")
    if res:
        s["daemon_exit"] = {"code": res.get("exit_code"), "reason": res.get("reason")}
    return s


def rerun(fl: Flight, controller: Any) -> dict[str, Any]:
    """Feed the logged observations to ``controller`` open loop; compare with the logged actions."""
    if not len(fl.t):
        return {"ticks": 0, "exact": False, "max_abs_diff": None}
    actions = np.zeros_like(fl.action)
    infos: list[dict[str, Any]] = []
    if fl.imported and hasattr(controller, "set_rate"):  # a controller that integrates over its step (pid-ekf)
        controller.set_rate(float(fl.imported.get("tick_hz", CONTROL_HZ)))
    controller.reset()
    for i in range(len(fl.t)):
        if fl.reset[i] and i > 0:
            controller.reset()
        elif i > 0 and len(fl.goal) == len(fl.t) and np.any(fl.goal[i] != fl.goal[i - 1]):
            controller.goal_moved(fl.goal[i - 1] - fl.goal[i])
        evidence = fl.ticks[i].get("evidence") if getattr(controller, "needs_evidence", False) else None
        if evidence is None:
            a, info = controller.act(fl.obs[i].astype(np.float32))
        else:  # a controller that reads E_t gets the logged E_t of the same tick
            a, info = controller.act(fl.obs[i].astype(np.float32), evidence=np.asarray(evidence, dtype=np.float32))
        actions[i] = np.asarray(a, dtype=np.float64).reshape(3)
        infos.append(plain_info(info or {}))
    both = np.isfinite(actions) & np.isfinite(fl.action)
    diff = np.abs(actions - fl.action)[both]
    same_nan = np.array_equal(np.isnan(actions), np.isnan(fl.action))
    return {"ticks": int(len(fl.t)), "exact": bool(same_nan and np.array_equal(actions[both], fl.action[both])),
            "max_abs_diff": float(diff.max()) if diff.size else 0.0,
            "mismatched_ticks": int(np.sum(np.any(np.abs(actions - fl.action) > 0, axis=1) & np.all(both, axis=1))),
            "compared": bool(np.any(np.isfinite(fl.action))), "actions": actions,
            "attack_probs": info_column(infos, "attack_probs", len(ATTACK_CLASSES)),
            "sigma": info_column(infos, "sigma", None), "offset": info_column(infos, "offset", 3),
            "recon": info_column(infos, "recon", None)}


def info_column(infos: list[dict[str, Any]], key: str, width: int | None) -> np.ndarray | None:
    """One info key over the ticks as an (n, width) array (NaN where a tick lacks it); None if no tick has it."""
    rows = [info.get(key) for info in infos]
    if all(r is None for r in rows):
        return None
    width = width or max(len(r) for r in rows if r is not None)
    return np.array([_arr(r) if r is not None else np.full(width, np.nan) for r in rows]).reshape(len(rows), width)


def rerun_alerts(fl: Flight, r: dict[str, Any], cfg: AlertConfig | None = None) -> list[dict[str, Any]]:
    """The alerts the daemon's :class:`AttackDetector` would have raised from a re-run's attack probabilities and
    sigma, each with its autopilot time ``t_boot``."""
    det, out = AttackDetector(cfg or AlertConfig()), []
    probs, sigma = r.get("attack_probs"), r.get("sigma")
    for i, t in enumerate(fl.t[:r["ticks"]]):
        for a in det.update(float(t), None if probs is None else probs[i], None if sigma is None else sigma[i]):
            out.append({"t_boot": float(t), "t": a.t, "kind": a.kind, "event": a.event, "p": a.p, "text": a.text})
    return out


def false_alert_rate(fl: Flight, alerts_: list[dict[str, Any]]) -> dict[str, Any]:
    """Alerts raised ("suspected") on a flight taken as clean, per flight hour of ticks; the attack-class alerts and
    the uncertainty alerts counted apart."""
    hours = float(fl.t[-1] - fl.t[0]) / 3600.0 if len(fl.t) > 1 else 0.0
    raised = [a for a in alerts_ if a["event"] == "suspected"]
    attack = [a for a in raised if a["kind"] != UNCERTAINTY]
    n_attack, n_sigma = len(attack), len(raised) - len(attack)
    return {"flight_hours": hours, "attack_alerts": n_attack, "uncertainty_alerts": n_sigma,
            "attack_alerts_per_hour": n_attack / hours if hours > 0 else None,
            "uncertainty_alerts_per_hour": n_sigma / hours if hours > 0 else None}


def format_summary(s: dict[str, Any]) -> str:
    lines = [f"flight log   {s['file']}{'' if s['complete'] else ' (cut short; read up to the last whole chunk)'}",
             f"controller   {s.get('controller')}   ticks {s['ticks']}"]
    if "duration_s" in s:
        lines.append(f"duration     {s['duration_s']:.1f} s   path {s['path_length_m']:.1f} m (estimated)"
                     + (f", {s['true_path_length_m']:.1f} m (true)" if "true_path_length_m" in s else ""))
        g = s["goal"]
        lines.append(f"goal         N {g[0]:.1f} E {g[1]:.1f} D {g[2]:.1f}; final error {s['final_error_est_m']:.2f} m "
                     "(estimate)" + (f", {s['final_error_true_m']:.2f} m (truth)" if "final_error_true_m" in s else ""))
        if np.isfinite(s["tick_latency_p50_us"]):  # an imported log has no tick latencies
            lines.append(f"safety holds {s['safety_holds']} ticks; tick latency p50 {s['tick_latency_p50_us']:.0f} "
                         f"us, p99 {s['tick_latency_p99_us']:.0f} us")
    lines.append(f"attacks      {s['attacks_announced']} announced, {s['attacks_detected']} detected")
    for w in s["attacks"]:
        end = f"{w['end']:.1f}" if w["end"] is not None else "open"
        det = f"detected after {w['detection_delay_s']:.1f} s" if w["detected"] else "not detected"
        lines.append(f"  {w['sensor']:6s} {w['start']:.1f}-{end} s: {det}   ({w['text']})")
    for a in s["alerts"]:
        lines.append(f"  alert: {a}")
    if "daemon_exit" in s:
        lines.append(f"daemon exit  {s['daemon_exit']['code']} ({s['daemon_exit']['reason']})")
    return "\n".join(lines)
