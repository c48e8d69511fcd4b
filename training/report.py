"""Results for the README: the evaluation table over all controllers and the learning-curve figures.

    .venv/bin/python -m training.report table --missions 20 [--workers 2]   # runs/eval/*.json, table.md
    .venv/bin/python -m training.report curves                              # docs/curves/*, docs/fig3_*.png
"""

from __future__ import annotations

import argparse
import json
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from training.common import RUNS_DIR, read_curve, running_mean

CONTROLLERS = ("pid", "pid-ekf", "baseline-rl", "rarl", "hrp", "armor-teacher", "armor-v1", "armor", "armor-ekf",
               "armor-zs-gps", "armor-zs-gyro")
ATTACKS = ("none", "gps", "gyro", "accel", "mag", "flow")
DOCS = Path(__file__).resolve().parent.parent / "docs"
RUN_NAMES = {"armor-teacher": "stage I teacher + policy", "armor": "stage II student (DAgger flights)",
             "baseline-rl": "baseline-RL", "rarl": "RARL protagonist", "hrp": "HRP critic data (task policy)",
             "armor-zs-gps-teacher": "zero-shot GPS: teacher", "armor-zs-gps": "zero-shot GPS: student",
             "armor-zs-gyro-teacher": "zero-shot gyro: teacher", "armor-zs-gyro": "zero-shot gyro: student"}


def _one(args: tuple) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from training.evaluate import evaluate_suite

    name, attacks, missions, seed, out, until_end = args
    res = evaluate_suite(name, list(attacks), missions, seed, until_attack_end=until_end)
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / f"{name}.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


def table(missions: int, seed: int, workers: int, out: Path, controllers=CONTROLLERS, attacks=ATTACKS,
          until_attack_end: bool = False) -> str:
    jobs = [(c, attacks, missions, seed, str(out), until_attack_end) for c in controllers]
    with ProcessPoolExecutor(max_workers=workers) as ex:
        list(ex.map(_one, jobs))
    results = [json.loads((out / f"{c}.json").read_text()) for c in CONTROLLERS if (out / f"{c}.json").is_file()]
    md = markdown(results, missions, attacks)
    (out / "table.md").write_text(md)
    return md


def markdown(results: list[list[dict]], missions: int, attacks=ATTACKS) -> str:
    def pct(x):
        return "-" if x is None else f"{100 * x:.0f}"

    lines = [f"Each cell: success at 5 m / success at 0.5 m / crash (%), state drift mean +- std; {missions} missions.",
             "", "| controller | " + " | ".join(attacks) + " |", "|---" * (len(attacks) + 1) + "|"]
    for res in results:
        by = {r["attack"]: r for r in res}
        cells = []
        for a in attacks:
            r = by.get(a)
            if r is None:
                cells.append("")
                continue
            c = f"{pct(r['success_5m'])} / {pct(r['success_0p5m'])} / {pct(r['crash'])}"
            if r["drift_mean"] is not None:
                c += f"; {r['drift_mean']:.2f} +- {r['drift_std']:.2f} {r['drift_unit']}"
            if r.get("success_5m_magnitude_over_5m") is not None:
                c += f"; >5 m: {pct(r['success_5m_magnitude_over_5m'])}% of {r['missions_magnitude_over_5m']}"
            cells.append(c)
        lines.append(f"| {res[0]['controller']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def curves(runs: Path = RUNS_DIR, docs: Path = DOCS) -> list[Path]:
    """Copy every run's curve CSV/PNG into docs/curves and draw the Fig. 3 pair."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = docs / "curves"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in RUN_NAMES:
        for ext in ("csv", "png"):
            src = runs / name / f"curve.{ext}"
            if src.is_file():
                shutil.copyfile(src, out / f"{name}.{ext}")
                written.append(out / f"{name}.{ext}")
    teacher_steps = 0
    stage = runs / "armor-teacher" / "stage.json"
    if stage.is_file():
        teacher_steps = int(json.loads(stage.read_text())["timesteps"])
    panels = {"nominal": (False, [("baseline-rl", "baseline-RL", 0), ("armor-teacher", "teacher-encoder policy", 0),
                                  ("armor", "student-encoder policy", teacher_steps)]),
              "attack": (True, [("rarl", "RARL", 0), ("armor-teacher", "teacher-encoder policy", 0),
                                ("armor", "student-encoder policy", teacher_steps)])}
    for key, (attacked, series) in panels.items():
        fig, ax = plt.subplots(figsize=(6, 3.8))
        for run, label, offset in series:
            csv = runs / run / "curve.csv"
            if not csv.is_file():
                continue
            t, r = read_curve(csv, attacked=attacked, per_step=True)
            if len(t):
                ax.plot(t + offset, running_mean(r, 20), label=label, lw=2)
        ax.set_xlabel("timesteps (student: after the teacher's)")
        ax.set_ylabel("reward per control step\n(episode reward / length, running mean of 20)")
        ax.set_title("nominal episodes (no attack)" if key == "nominal" else "episodes under attack")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        p = docs / f"fig3_{key}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m training.report")
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("table")
    t.add_argument("--missions", type=int, default=20)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--out", default=str(RUNS_DIR / "eval"))
    t.add_argument("--controllers", default=",".join(CONTROLLERS))
    t.add_argument("--until-attack-end", action="store_true", help="missions end when their attack stops")
    t.add_argument("--attacks", default=",".join(ATTACKS))
    sub.add_parser("curves")
    a = ap.parse_args()
    if a.cmd == "table":
        print(table(a.missions, a.seed, a.workers, Path(a.out), tuple(a.controllers.split(",")),
                    tuple(a.attacks.split(",")), until_attack_end=a.until_attack_end))
    else:
        for p in curves():
            print(p)


if __name__ == "__main__":
    main()
