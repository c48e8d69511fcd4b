"""Campaign figures: trajectories under attack (paper Fig. 4) and error over time (Fig. 5)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from armor_mav.observation import CONTROL_HZ  # noqa: E402
from training import evaluate as ev  # noqa: E402


def plot_trajectories(c, traces: dict, png: Path) -> Path:
    """Top view of the true path with and without attack, one panel per attack, one colour per controller."""
    attacks = [e for e in c.attacks if e.sensor() is not None]
    fig, axes = plt.subplots(1, len(attacks), figsize=(5 * len(attacks), 4.6), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, e in zip(axes[0], attacks):
        for i, ctl in enumerate(c.controllers):
            tr = traces.get((ctl, 0), {}).get(e.name)
            if tr is None:
                continue
            att, ref = np.array(tr["att"]), np.array(tr["ref"])
            col = colours[i % len(colours)]
            ax.plot(ref[:, 1], ref[:, 0], ls=":", color=col, alpha=0.6)
            ax.plot(att[:, 1], att[:, 0], color=col, label=f"{ctl}")
            act = np.array(tr["active"], bool)
            if act.any():
                j = int(np.argmax(act))
                ax.plot(att[j, 1], att[j, 0], "x", color=col)
            g = tr["goal"]
        ax.plot(g[1], g[0], "k*", ms=14, label="goal")
        ax.add_patch(plt.Circle((g[1], g[0]), 5.0, fill=False, ls="--", color="0.5"))
        ax.plot(0, 0, "ko", ms=4)
        ax.set_title(f"{e.name} attack (mission 0)")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
    fig.suptitle("True trajectories: solid under attack, dotted without; x = attack onset; circle = 5 m")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def plot_errors(c, traces: dict, png: Path) -> Path:
    """Deviation of the attacked quantity from the attack-free flight over time, mean over missions."""
    attacks = [e for e in c.attacks if e.sensor() is not None]
    fig, axes = plt.subplots(1, len(attacks), figsize=(5.5 * len(attacks), 3.8), squeeze=False)
    t_step = 1.0 / CONTROL_HZ
    for ax, e in zip(axes[0], attacks):
        sensor = e.sensor()
        for ctl in c.controllers:
            devs = []
            for (name, _k), tr in traces.items():
                if name != ctl or e.name not in tr:
                    continue
                a, r = np.array(tr[e.name]["att"]), np.array(tr[e.name]["ref"])
                n = min(len(a), len(r))
                devs.append(ev._deviation(sensor, ev.quantity(a[:n], sensor), ev.quantity(r[:n], sensor)))
            if not devs:
                continue
            n = min(len(d) for d in devs)
            m = np.mean([d[:n] for d in devs], axis=0)
            ax.plot(np.arange(n) * t_step, m, label=ctl)
        ax.set_title(f"{e.name}: {'position' if sensor == 'gps' else 'attitude' if sensor == 'gyro' else sensor} error")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"deviation from attack-free flight ({ev.DRIFT_UNIT[sensor]})")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
