"""What a log reader hands over (:class:`Source`) and the writer that turns it into an MCAP flight log.

Ticks run at the contract's ``CONTROL_HZ``. Where the log's local position comes at least that often, each tick
is one logged sample (decimated, values exact); a sparser log is resampled onto a ``CONTROL_HZ`` grid by linear
interpolation of position and velocity, and the metadata says so. Attitude, rates and every E_t source are
held from their latest sample at or before the tick (as the daemon holds its latest message), with the
sample's age in E_t. Nothing missing is filled in: an absent source is absent in E_t and named in the metadata.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from armor_mav.daemon.records import GroundTruthRecord, TickRecord
from armor_mav.flightlog import LOG_DEBUG, LOG_ERROR, LOG_INFO, LOG_WARNING, FlightLog
from armor_mav.observation import CONTROL_HZ, EVIDENCE_SOURCES, EVIDENCE_VALID, build_evidence, build_observation

DECIMATE_MIN_RATIO = 0.9  # a local-position rate at least this share of CONTROL_HZ is decimated, not resampled


@dataclass
class Series:
    """Samples of one quantity: times (s, the log's clock) and values (n, k), from ``topic``."""

    t: np.ndarray
    v: np.ndarray
    topic: str

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float)
        self.v = np.asarray(self.v, dtype=float).reshape(len(self.t), -1)
        order = np.argsort(self.t, kind="stable")
        self.t, self.v = self.t[order], self.v[order]

    @property
    def rate_hz(self) -> float:
        """Median sample rate."""
        if len(self.t) < 2:
            return 0.0
        dt = float(np.median(np.diff(self.t)))
        return 1.0 / dt if dt > 0 else math.inf

    def latest(self, t: np.ndarray) -> np.ndarray:
        """Index of the latest sample at or before each time (-1: none yet)."""
        return np.searchsorted(self.t, t, side="right") - 1


@dataclass
class Source:
    """A log's content as time series; a reader fills what the log has and lists what it lacks in ``missing``."""

    fmt: str  # "ulog" or "tlog"
    path: Path
    local: Series  # x, y, z, vx, vy, vz (local NED, m, m/s)
    attitude: Series  # roll, pitch, yaw (rad)
    rates: Series | None = None  # p, q, r (rad/s)
    evidence: dict[str, Series] = field(default_factory=dict)  # per E_t source, values in EVIDENCE_VALUES order
    truth: Series | None = None  # n, e, d, vn, ve, vd, roll, pitch, yaw, lat, lon, alt (NaN where not logged)
    fix: Series | None = None  # lat (deg), lon (deg), alt (m AMSL) of the GPS fixes
    texts: list[tuple[float, int, str]] = field(default_factory=list)  # (t, foxglove.Log level, text)
    info: dict[str, Any] = field(default_factory=dict)  # autopilot, version, vehicle type ...
    parameters: dict[str, Any] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)  # what the log lacks, in words (topic or message names)
    # a reader that decided the ticks itself (tlog: the daemon's own pairing): local, attitude and rates are one
    # sample per tick, and E_t per tick is given here instead of built from ``evidence``
    tick_evidence: np.ndarray | None = None


def syslog_level(level: int) -> int:
    """foxglove.Log level of a syslog severity (0 emergency ... 7 debug), as ULog and STATUSTEXT use."""
    if level <= 3:
        return LOG_ERROR
    if level == 4:
        return LOG_WARNING
    return LOG_INFO if level <= 6 else LOG_DEBUG


def euler_from_quaternion(w: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad, (n, 3)) of body FRD in NED from Hamilton quaternions (PX4's ``q``)."""
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def tick_times(local: Series, hz: float = CONTROL_HZ) -> tuple[np.ndarray, bool]:
    """Tick times and whether they are resampled (True) or a decimation of the logged samples (False)."""
    t = local.t
    if len(t) < 2:
        return t.copy(), False
    if local.rate_hz >= DECIMATE_MIN_RATIO * hz:
        keep, next_t = [], t[0]
        for i, ti in enumerate(t):
            if ti >= next_t - 0.1 / hz:  # a tenth of a period's jitter still counts as on time
                keep.append(i)
                next_t = max(next_t + 1.0 / hz, ti + 0.5 / hz)  # after a gap, no burst of catch-up ticks
        return t[keep], False
    n = int(math.floor((t[-1] - t[0]) * hz + 1e-9)) + 1
    return t[0] + np.arange(n) / hz, True


def _held(series: Series, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values held from the latest sample and their ages (NaN before the first sample)."""
    idx = series.latest(t)
    vals = np.full((len(t), series.v.shape[1]), np.nan)
    ok = idx >= 0
    vals[ok] = series.v[idx[ok]]
    age = np.where(ok, t - series.t[np.maximum(idx, 0)], np.nan)
    return vals, age


def _json_safe(v: Any) -> Any:
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    return v


def write_mcap(src: Source, out: str | Path, goal: np.ndarray | None = None, hz: float = CONTROL_HZ) -> dict[str, Any]:
    """Write ``src`` as an MCAP flight log at ``out``; returns what was written (also stored as metadata
    ``import``). ``goal`` (local NED) defaults to the last logged position."""
    given = src.tick_evidence is not None
    if given:
        t, resampled, pv, att = src.local.t, False, src.local.v, src.attitude.v
        if not len(t):
            raise ValueError(f"{src.path}: no control tick (LOCAL_POSITION_NED with ATTITUDE): nothing to import")
    else:
        t, resampled = tick_times(src.local, hz)
        start = max(src.local.t[0] if len(src.local.t) else 0.0,
                    src.attitude.t[0] if len(src.attitude.t) else math.inf)
        t = t[t >= start]
        if not len(t):
            raise ValueError(f"{src.path}: no local position after the first attitude sample: nothing to import")
        if resampled:
            pv = np.stack([np.interp(t, src.local.t, src.local.v[:, k]) for k in range(6)], axis=1)
        else:
            pv = src.local.v[np.searchsorted(src.local.t, t)]
        att = _held(src.attitude, t)[0]
    rates = _held(src.rates, t)[0] if src.rates is not None else np.full((len(t), 3), np.nan)
    ev = {name: _held(s, t) for name, s in src.evidence.items()}
    goal_src = "given" if goal is not None else "last logged position"
    g = np.asarray(goal if goal is not None else src.local.v[-1, :3], dtype=float)
    present = src.evidence if not given else {s for s in EVIDENCE_SOURCES
                                              if np.any(src.tick_evidence[:, EVIDENCE_VALID[s]] > 0)}
    missing = list(src.missing) + [f"E_t source {s}" for s in EVIDENCE_SOURCES if s not in present]
    if src.rates is None:
        missing.append("body rates (O_t p, q, r are NaN)")
    meta: dict[str, Any] = {
        "format": src.fmt, "source_file": src.path.name, **{k: _json_safe(v) for k, v in src.info.items()},
        "tick_hz": hz, "ticks": len(t), "local_position_hz": round(src.local.rate_hz, 2),
        "resampled": resampled,
        "resampling": ("ticks paired and rate-limited as the daemon does (TickTrigger), E_t as the daemon builds it"
                       if given else
                       f"local position logged at {src.local.rate_hz:.1f} Hz, resampled to {hz:g} Hz by linear "
                       "interpolation" if resampled else
                       f"local position decimated to at most {hz:g} Hz (exact samples)"),
        "held": "attitude, rates and E_t sources held from their latest sample (age in E_t)",
        "goal": g.tolist(), "goal_source": goal_src, "missing": missing,
        "evidence_sources": sorted(present), "ground_truth": src.truth is not None,
        "duration_s": float(t[-1] - t[0]),
    }
    log = FlightLog(out, metadata={"imported": True, "flown_by": src.info.get("autopilot", "unknown"),
                                   "log_format": src.fmt})
    try:
        log.metadata("import", meta)
        if src.parameters:
            log.metadata("parameters", {k: _json_safe(v) for k, v in src.parameters.items()})
        nan3 = [math.nan] * 3
        for i, ti in enumerate(t):
            ns = int(round(ti * 1e9))
            obs = build_observation(pv[i, :3], pv[i, 3:6], att[i], rates[i], g)
            e = src.tick_evidence[i] if given else build_evidence(
                **{name: (tuple(vals[i]), float(age[i])) for name, (vals, age) in ev.items() if math.isfinite(age[i])})
            log.record(TickRecord(tick=i + 1, t_boot=float(ti), wp=0, goal=g.tolist(), pos=pv[i, :3].tolist(),
                                  obs=obs.tolist(), reset=i == 0, action=nan3, setpoint=nan3, sent=nan3, ok=True,
                                  reason="", compute_us=math.nan, latency_us=math.nan, alerts_active=[],
                                  info={"evidence": e.tolist()}), ns)
            if np.all(np.isfinite(pv[i, :3])) and np.all(np.isfinite(att[i])):
                log.pose(pv[i, :3], att[i], ns)
        if src.fix is not None:
            for ti, (lat, lon, alt) in zip(src.fix.t, src.fix.v, strict=True):
                if math.isfinite(lat) and math.isfinite(lon):
                    log.location(float(lat), float(lon), float(alt), int(round(ti * 1e9)))
        if src.truth is not None:
            for ti, v in zip(src.truth.t, src.truth.v, strict=True):
                ns = int(round(ti * 1e9))
                log.record(GroundTruthRecord(source=src.truth.topic, pos=v[0:3].tolist(), vel=v[3:6].tolist(),
                                             euler=v[6:9].tolist(), lat=float(v[9]), lon=float(v[10]),
                                             alt=float(v[11])), ns)
                if np.all(np.isfinite(v[0:3])):
                    euler = v[6:9] if np.all(np.isfinite(v[6:9])) else np.zeros(3)
                    log.pose(v[0:3], euler, ns, truth=True)
        for ti, level, text in sorted(src.texts):
            log.text(text, level, name=src.info.get("autopilot", src.fmt), t_ns=int(round(ti * 1e9)))
    finally:
        log.close()
    return meta

