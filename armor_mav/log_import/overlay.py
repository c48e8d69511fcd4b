"""Offline attack overlay: a GPS offset added to a logged flight before a controller re-runs it open loop.

An approximation, stated wherever its numbers are reported: the vehicle does not react (it flew the logged
path), and the estimator is not re-run. The raw GPS in E_t gets the whole offset (and its rate, as a consistent
spoofer sends); the fused position in O_t follows it as an EKF follows a drift slow enough to pass its
innovation gate: a first-order lag with time constant ``EKF_FOLLOW_TAU_S``, its rate added to the fused velocity.
The innovation test ratios in E_t are left as logged.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from armor_mav.observation import EVIDENCE_BLOCKS, EVIDENCE_VALID, OBS_POS, OBS_SCALE, OBS_VEL

EKF_FOLLOW_TAU_S = 1.0  # the fused position's lag behind a slow GPS drift (s)
GPS_N = EVIDENCE_BLOCKS["gps"].start  # gps_n, gps_e, gps_d, gps_vn, gps_ve


def ekf_follow(t: np.ndarray, offset: np.ndarray, tau: float = EKF_FOLLOW_TAU_S) -> np.ndarray:
    """The fused estimate's share of a GPS offset: ``offset`` through a first-order lag (exact for a step hold)."""
    out = np.zeros_like(offset)
    for i in range(1, len(t)):
        k = 1.0 - math.exp(-max(0.0, t[i] - t[i - 1]) / tau) if tau > 0 else 1.0
        out[i] = out[i - 1] + k * (offset[i - 1] - out[i - 1])  # the offset held over the interval
    return out


def apply_gps_offset(fl: Any, gps_pos: np.ndarray, gps_vel: np.ndarray, tau: float = EKF_FOLLOW_TAU_S) -> Any:
    """A copy of a replay :class:`~armor_mav.replay.Flight` with the GPS offset (per tick, local NED) overlaid;
    the copy's ``overlay_fused`` is the injected estimate-minus-truth offset per tick."""
    out = copy.copy(fl)
    fused = ekf_follow(fl.t, np.asarray(gps_pos, dtype=float), tau)
    fused_rate = np.gradient(fused, fl.t, axis=0) if len(fl.t) > 1 else np.zeros_like(fused)
    out.obs = fl.obs.copy()
    out.obs[:, OBS_POS] += fused
    out.obs[:, OBS_VEL] += fused_rate
    out.pos = fl.pos + fused
    out.ticks = []
    for i, tick in enumerate(fl.ticks):
        tick = dict(tick)
        e = tick.get("evidence")
        if e is not None and e[EVIDENCE_VALID["gps"]]:
            e = list(e)
            for k in range(3):
                e[GPS_N + k] += float(gps_pos[i, k])
            for k in range(2):
                e[GPS_N + 3 + k] += float(gps_vel[i, k])
            tick["evidence"] = e
        tick["obs"] = out.obs[i].tolist()
        out.ticks.append(tick)
    out.overlay_fused = fused
    return out


def estimated_offset(r: dict[str, Any], obs: np.ndarray) -> np.ndarray | None:
    """A re-run's estimated position offset (estimate minus truth, local NED m) per tick: pid-ekf's ``offset``,
    or the student's reconstructed bias (O_t minus its reconstruction ``recon``, in metres); None for neither."""
    if r.get("offset") is not None:
        return r["offset"]
    recon = r.get("recon")
    if recon is not None and recon.shape[1] >= 3:
        return obs[: len(recon), OBS_POS] - recon[:, OBS_POS] * OBS_SCALE[OBS_POS]
    return None


def overlay_report(t: np.ndarray, fused: np.ndarray, windows: list[dict[str, Any]], alerts: list[dict[str, Any]],
                   est: np.ndarray | None, slack_s: float) -> list[dict[str, Any]]:
    """Per overlaid attack window: detected, detection delay, the injected and estimated horizontal offsets
    (at the end of the window) and their error."""
    out = []
    for w in windows:
        end = w["end"]
        hits = [a for a in alerts if a["event"] == "suspected" and a["kind"] == w["sensor"]
                and w["start"] <= a["t_boot"] <= end + slack_s]
        row = {**w, "detected": bool(hits),
               "detection_delay_s": float(hits[0]["t_boot"] - w["start"]) if hits else None}
        inside = np.flatnonzero((t >= w["start"]) & (t <= end))
        if len(inside):
            j = inside[-1]
            row["injected_offset_m"] = float(np.hypot(*fused[j, :2]))
            if est is not None and np.all(np.isfinite(est[j, :2])):
                row["estimated_offset_m"] = float(np.hypot(*est[j, :2]))
                row["offset_error_m"] = float(np.hypot(*(est[j, :2] - fused[j, :2])))
        out.append(row)
    return out
