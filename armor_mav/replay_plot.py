"""Figures of replayed flights, for a reader who did not fly them (``armor-mav replay --plot``, ``armor-mav demo``).

One flight (:func:`figure`): the top view on the left, and on the right the time panels on one shared
time axis: true and estimated distance to the goal with the spoof offset (estimate minus truth),
altitude, and, only for a controller that reports them, the attack probabilities with the alert
threshold and the alerts, and the latent sigma. The estimate and the truth keep one colour each in
every panel, and the attack windows are shaded in the time panels and drawn over the paths in the top view.

Several flights of the same attack (:func:`comparison`): true paths and true distance to the goal per
controller, on a time axis that starts at each flight's attack start.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from armor_mav.daemon.alerts import UNCERTAINTY, AlertConfig
from armor_mav.observation import ALERT_NAMES, ATTACK_CLASSES
from armor_mav.replay import Flight, alerts, attack_windows, info_column

ESTIMATE, TRUTH, OFFSET, SIGMA, GOAL = "tab:blue", "black", "tab:purple", "tab:gray", "gold"
ATTACK_SHADE = dict(color="tab:red", alpha=0.12)
ATTACK_PATH = dict(color="tab:red", alpha=0.3, lw=7, solid_capstyle="round")
CLASS_COLOURS = {"gps": "tab:orange", "gyro": "tab:brown", "accel": "tab:olive", "mag": "tab:cyan",
                 "flow": "tab:pink"}
ALERT_STYLES = ("--", ":", "-.")
COMPARE_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:grey",
                   "tab:olive", "tab:cyan")  # one per controller; red is the attack's
EPOCH_CLOCK_S = 1e8  # a tick clock past this (over 3 years since boot) is a UNIX-epoch one
ARRIVED_M = 5.0  # the success radius of the metrics (docs/design.md)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _column(fl: Flight, key: str) -> np.ndarray | None:
    """A per-tick info array (n, width), NaN where a tick lacks it; None if no tick has it."""
    return info_column(fl.ticks, key, None)


def _window_end(w: dict, fl: Flight) -> float:
    return w["end"] if w["end"] is not None else (float(fl.t[-1]) if len(fl.t) else w["start"])


def truth_at_ticks(fl: Flight) -> np.ndarray | None:
    """The true position at each tick time (n, 3), NaN outside the logged truth; None without truth."""
    ok = np.all(np.isfinite(fl.truth_pos), axis=1) if len(fl.truth_pos) else np.zeros(0, bool)
    if not ok.any() or not len(fl.t):
        return None
    tt, tp = fl.truth_t[ok], fl.truth_pos[ok]
    out = np.column_stack([np.interp(fl.t, tt, tp[:, k], left=np.nan, right=np.nan) for k in range(3)])
    return out


def true_distance(fl: Flight) -> tuple[np.ndarray, np.ndarray] | None:
    """Times and true distance to the goal the controller was flying to (m); None without truth."""
    if not len(fl.truth_pos) or not len(fl.t):
        return None
    k = np.clip(np.searchsorted(fl.t, fl.truth_t, side="right") - 1, 0, len(fl.t) - 1)
    return fl.truth_t, np.linalg.norm(fl.truth_pos - fl.goal[k], axis=1)


def _alert_threshold(fl: Flight) -> float:
    cfg = (fl.data.metadata.get("flight", {}).get("config") or {}).get("alerts") or {}
    return float(cfg.get("threshold", AlertConfig().threshold))


def _mark_path(ax: Any, t: np.ndarray, pts: np.ndarray, windows: list[dict], fl: Flight, label: str | None) -> None:
    for w in windows:
        inside = (t >= w["start"]) & (t <= _window_end(w, fl))
        if inside.any():
            ax.plot(pts[inside, 1], pts[inside, 0], label=label, **ATTACK_PATH)
            label = None


def _top_view(ax: Any, fl: Flight, windows: list[dict]) -> None:
    mark = "attack window"
    if len(fl.truth_pos):
        _mark_path(ax, fl.truth_t, fl.truth_pos, windows, fl, mark)
        mark = None
    _mark_path(ax, fl.t, fl.pos, windows, fl, mark)
    ax.plot(fl.pos[:, 1], fl.pos[:, 0], color=ESTIMATE, lw=1.2, label="estimate")
    if len(fl.truth_pos):
        ax.plot(fl.truth_pos[:, 1], fl.truth_pos[:, 0], color=TRUTH, lw=1.2, label="truth")
    if len(fl.pos):
        ax.plot([fl.pos[0, 1]], [fl.pos[0, 0]], "o", color="grey", label="control starts")
    if len(fl.goal):
        g = fl.goal[-1]
        ax.plot([g[1]], [g[0]], "*", color=GOAL, mec="k", ms=16, label="goal")
    ax.set(xlabel="east (m)", ylabel="north (m)", title="top view")
    ax.axis("equal")
    ax.legend(fontsize=8, loc="best")


def _distance_panel(ax: Any, fl: Flight) -> None:
    td = true_distance(fl)
    if td is not None:
        ax.plot(td[0], td[1], color=TRUTH, label="true distance to goal")
    if len(fl.t):
        ax.plot(fl.t, np.linalg.norm(fl.pos - fl.goal, axis=1), color=ESTIMATE, label="estimated distance to goal")
    truth = truth_at_ticks(fl)
    if truth is not None:
        ax.plot(fl.t, np.linalg.norm(fl.pos - truth, axis=1), color=OFFSET, label="spoof offset |estimate - truth|")
    ax.set(ylabel="m", title="distance to goal and spoof offset" if truth is not None
           else "distance to goal (no ground truth in the log: offset unknown)")


def _altitude_panel(ax: Any, fl: Flight) -> None:
    if len(fl.truth_pos):
        ax.plot(fl.truth_t, -fl.truth_pos[:, 2], color=TRUTH, label="truth")
    ax.plot(fl.t, -fl.pos[:, 2], color=ESTIMATE, label="estimate")
    ax.set(ylabel="altitude (m)", title="altitude")


def _alert_lines(ax: Any, alerts_: list[dict]) -> None:
    """One dashed line per raised alert; one legend entry per kind, with its times."""
    raised = [a for a in alerts_ if a.get("event") == "suspected"]
    kinds = sorted({a["kind"] for a in raised})
    for i, kind in enumerate(kinds):
        times = [a["t_boot"] for a in raised if a["kind"] == kind]
        name = "uncertainty high" if kind == UNCERTAINTY else f"{ALERT_NAMES.get(kind, kind)} suspected"
        label = f"alert '{name}' at " + ", ".join(f"{t:.1f}" for t in times) + " s"
        for j, t in enumerate(times):
            ax.axvline(t, color="k", ls=ALERT_STYLES[i % len(ALERT_STYLES)], lw=0.9, label=label if j == 0 else None)


def _probability_panel(ax: Any, fl: Flight, probs: np.ndarray, alerts_: list[dict]) -> None:
    for j, name in enumerate(ATTACK_CLASSES):
        if name != "none" and j < probs.shape[1]:
            ax.plot(fl.t, probs[:, j], color=CLASS_COLOURS.get(name), label=f"p({name})")
    ax.axhline(_alert_threshold(fl), color="grey", lw=0.9, label=f"alert threshold {_alert_threshold(fl):g}")
    _alert_lines(ax, alerts_)
    if not any(a.get("event") == "suspected" for a in alerts_):
        ax.plot([], [], " ", label="no alert raised")
    ax.set(ylabel="probability", ylim=(-0.05, 1.05), title="attack probabilities (controller's attack head)")


def _readable_clock(fl: Flight, windows: list[dict], alerts_: list[dict]) -> tuple[Flight, list[dict], list[dict], str]:
    """The autopilot's boot clock as it is; a log stamped with a UNIX-epoch clock (some imported logs) counted
    from its first tick instead. Returns the flight, windows and alerts on that clock, and the axis label."""
    if not len(fl.t) or fl.t[0] < EPOCH_CLOCK_S:
        return fl, windows, alerts_, "time (s, autopilot clock)"
    t0 = float(fl.t[0])
    moved = replace(fl, t=fl.t - t0, truth_t=fl.truth_t - t0)
    windows = [{**w, "start": w["start"] - t0, "end": None if w["end"] is None else w["end"] - t0} for w in windows]
    alerts_ = [{**a, "t_boot": a["t_boot"] - t0} for a in alerts_]
    return moved, windows, alerts_, "time since the log's first tick (s)"


def panels(fl: Flight) -> list[str]:
    """The time panels :func:`figure` draws for this flight, top to bottom."""
    out = ["distance", "altitude"]
    if _column(fl, "attack_probs") is not None:
        out.append("attack probabilities")
    if _column(fl, "sigma") is not None:
        out.append("latent sigma")
    return out


def figure(fl: Flight, title: str | None = None, windows: list[dict] | None = None,
           alerts_: list[dict] | None = None) -> Any:
    """The one-flight figure; ``windows`` default to the ones the SITL announced, ``alerts_`` to the logged ones."""
    plt = _pyplot()
    windows = attack_windows(fl) if windows is None else windows
    alerts_ = alerts(fl) if alerts_ is None else alerts_
    fl, windows, alerts_, t_label = _readable_clock(fl, windows, alerts_)
    names = panels(fl)
    fig = plt.figure(figsize=(17, 3.0 + 2.2 * len(names)))
    grid = fig.add_gridspec(len(names), 2, width_ratios=(1, 1.5))
    _top_view(fig.add_subplot(grid[:, 0]), fl, windows)
    axes: list[Any] = []
    for i, name in enumerate(names):
        ax = fig.add_subplot(grid[i, 1], sharex=axes[0] if axes else None)
        axes.append(ax)
        if name == "distance":
            _distance_panel(ax, fl)
            if "attack probabilities" not in names:  # say why there is no alert panel
                ax.plot([], [], " ", label=f"no attack head: {fl.controller or 'this controller'} raises no alerts")
        elif name == "altitude":
            _altitude_panel(ax, fl)
        elif name == "attack probabilities":
            _probability_panel(ax, fl, _column(fl, "attack_probs"), alerts_)
        else:
            sigma = _column(fl, "sigma")
            ax.plot(fl.t, np.nanmean(sigma, axis=1), color=SIGMA, label="mean latent sigma")
            ax.set(ylabel="sigma", title="latent sigma (the encoder's uncertainty)")
        for k, w in enumerate(windows):
            ax.axvspan(w["start"], _window_end(w, fl), label="attack window" if k == 0 else None, **ATTACK_SHADE)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        if i < len(names) - 1:
            ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel(t_label)
    attack = "; ".join(f"{w['text'].removeprefix('ATTACK START ')} ({w['start']:.1f}-{_window_end(w, fl):.1f} s)"
                       for w in windows) or "none announced"
    fig.suptitle((title or f"{fl.controller or 'unknown controller'} flight ({fl.data.path.name})")
                 + f"\nattack: {attack}", fontsize=11)
    fig.tight_layout()
    return fig


def plot(fl: Flight, png: str | Path, title: str | None = None, windows: list[dict] | None = None,
         alerts_: list[dict] | None = None) -> Path:
    """Write :func:`figure` to ``png``."""
    fig = figure(fl, title, windows, alerts_)
    out = Path(png)
    fig.savefig(out, dpi=90)
    _pyplot().close(fig)
    return out


def comparison(flights: list[Flight], title: str | None = None) -> Any:
    """True path and true distance to goal per controller, each flight's time counted from its attack start."""
    plt = _pyplot()
    fig, (top, dist) = plt.subplots(1, 2, figsize=(14, 6), gridspec_kw={"width_ratios": (1, 1.35)})
    colours = COMPARE_COLOURS
    longest = 0.0
    for i, fl in enumerate(flights):
        colour, name = colours[i % len(colours)], fl.controller or fl.data.path.stem
        windows = attack_windows(fl)
        t0 = windows[0]["start"] if windows else (float(fl.t[0]) if len(fl.t) else 0.0)
        if windows:
            longest = max(longest, _window_end(windows[0], fl) - t0)
        true_path = len(fl.truth_pos) > 0
        t, pts = (fl.truth_t, fl.truth_pos) if true_path else (fl.t, fl.pos)
        _mark_path(top, t, pts, windows, fl, "attack window" if i == 0 else None)
        top.plot(pts[:, 1], pts[:, 0], color=colour, label=name if true_path else f"{name} (estimate: no truth)")
        td = true_distance(fl)
        if td is not None:
            dist.plot(td[0] - t0, td[1], color=colour, label=name)
        elif len(fl.t):
            dist.plot(fl.t - t0, np.linalg.norm(fl.pos - fl.goal, axis=1), color=colour, ls="--",
                      label=f"{name} (estimate: no truth)")
    if flights and len(flights[0].goal):
        g = flights[0].goal[-1]
        top.plot([g[1]], [g[0]], "*", color=GOAL, mec="k", ms=16, label="goal")
    if longest > 0:
        dist.axvspan(0.0, longest, label="attack window", **ATTACK_SHADE)
    dist.axhline(ARRIVED_M, color="grey", ls=":", label=f"{ARRIVED_M:g} m (the success radius)")
    top.set(xlabel="east (m)", ylabel="north (m)", title="true paths (top view)")
    top.axis("equal")
    top.legend(fontsize=8)
    dist.set(xlabel="time since the attack started (s)", ylabel="m", title="true distance to goal")
    dist.legend(fontsize=8)
    fig.suptitle(title or "controllers on the same attack", fontsize=11)
    fig.tight_layout()
    return fig


def compare(flights: list[Flight], png: str | Path, title: str | None = None) -> Path:
    """Write :func:`comparison` to ``png``."""
    fig = comparison(flights, title)
    out = Path(png)
    fig.savefig(out, dpi=90)
    _pyplot().close(fig)
    return out
