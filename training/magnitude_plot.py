"""Success against attack magnitude, from magnitude-sweep campaign results (``campaigns/magnitude_*.toml``).

    armor-mav campaign campaigns/magnitude_estimator.toml --out runs/campaign-magnitude_estimator
    armor-mav campaign campaigns/magnitude_observation.toml --out runs/campaign-magnitude_observation
    python -m training.magnitude_plot runs/campaign-magnitude_estimator runs/campaign-magnitude_observation \\
        --out docs/success_vs_magnitude.png

Each sweep's attacks are named ``SENSOR-MAGNITUDE[UNIT]`` (``gps-30m``, ``flow-0.3``); one panel per sensor and
injection, success at 5 m (95 % interval as a band) against the magnitude, one line per controller.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

NAME = re.compile(r"^(?P<sensor>[a-z]+)-(?P<magnitude>[0-9.]+)[a-z/^0-9]*$")
UNITS = {"gps": "GPS offset (m)", "flow": "flow bias (m/s)"}


def sweep_rows(results_json: Path) -> tuple[str, list[dict]]:
    """(injection, rows with sensor, magnitude, controller, success and its interval) of one campaign."""
    data = json.loads(Path(results_json).read_text())
    meta = data["meta"]
    rows = []
    for r in data["results"]:
        m = NAME.match(r["attack"])
        if m is None:
            continue
        lo, hi = r.get("success_5m_ci95", (r["success_5m"], r["success_5m"]))
        rows.append({"sensor": m["sensor"], "magnitude": float(m["magnitude"]), "controller": r["controller"],
                     "success": r["success_5m"], "lo": lo, "hi": hi})
    return str(meta.get("injection", "?")), rows


def plot(results: list[Path], png: Path) -> Path:
    sweeps = [sweep_rows(p if p.suffix == ".json" else p / "results.json") for p in results]
    sensors = sorted({r["sensor"] for _, rows in sweeps for r in rows}, key=lambda s: list(UNITS).index(s)
                     if s in UNITS else 99)
    fig, axes = plt.subplots(len(sweeps), len(sensors), figsize=(5.2 * len(sensors), 3.6 * len(sweeps)),
                             squeeze=False, sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    controllers = list(dict.fromkeys(r["controller"] for _, rows in sweeps for r in rows))
    for i, (injection, rows) in enumerate(sweeps):
        for j, sensor in enumerate(sensors):
            ax = axes[i][j]
            for k, ctl in enumerate(controllers):
                pts = sorted((r for r in rows if r["sensor"] == sensor and r["controller"] == ctl),
                             key=lambda r: r["magnitude"])
                if not pts:
                    continue
                x = [p["magnitude"] for p in pts]
                col = colours[k % len(colours)]
                ax.plot(x, [100 * p["success"] for p in pts], "o-", color=col, label=ctl)
                ax.fill_between(x, [100 * p["lo"] for p in pts], [100 * p["hi"] for p in pts], color=col, alpha=0.1)
            if sensor == "gps":
                ax.set_xscale("log")
            ax.set_xlabel(UNITS.get(sensor, sensor))
            ax.set_ylabel("success at 5 m (%)")
            ax.set_ylim(-5, 105)
            ax.set_title(f"{sensor}, {injection} injection")
            ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=8, loc="lower left")
    fig.suptitle("Success (true distance to goal at attack end within 5 m) against attack magnitude")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="+", type=Path, help="campaign output folders (or their results.json)")
    p.add_argument("--out", type=Path, default=Path("docs/success_vs_magnitude.png"))
    a = p.parse_args(argv)
    print(plot(a.results, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
