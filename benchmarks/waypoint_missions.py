"""Multi-waypoint missions under GPS spoofing: does a held offset survive the waypoint switches?

Each mission flies two waypoints, given as offsets from its final goal, before the goal itself; a waypoint is
switched to once the vehicle is truly within 5 m of it (``controller.goal_moved``, as the daemon does), and the
carrot flies through it at the cruise pace (``Carrot.pass_through``). Goals
30-60 m away, 120 s, a 15 m lookahead carrot, GPS drift from the seeded schedule, judged on ground truth when the
attack stops and at the mission's end, against the same mission flown direct.

    .venv/bin/python benchmarks/waypoint_missions.py --missions 10 --injection estimator
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from armor_mav.controllers import load_controller  # noqa: E402
from training.common import make_env  # noqa: E402
from training.evaluate import after_attack, env_settings, fly_env_mission, mission_schedule, with_carrot  # noqa: E402

WAYPOINTS = [[25.0, 25.0, 0.0], [-25.0, 25.0, 0.0]]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", type=int, default=10)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--injection", choices=("estimator", "observation"), default="estimator")
    p.add_argument("--controllers", default="pid,pid-ekf,armor,armor-ekf")
    a = p.parse_args(argv)
    names = [c for c in a.controllers.split(",") if c]
    env = make_env(env_settings(a.injection, "control", 120.0, (30.0, 60.0)))
    env.reset(seed=a.seed)
    rows = []
    with tqdm(total=len(names) * 2 * a.missions, desc="waypoint missions", unit="mission") as bar:
        for name in names:
            ctl = with_carrot(load_controller(name), 15.0, 5.0)
            for legs in ("direct", "2 waypoints"):
                judged, ends, ok = [], [], 0
                for k in range(a.missions):
                    f = fly_env_mission(ctl, env, a.seed + k, mission_schedule("gps", a.seed, k), until_attack_end=True,
                                        fly_on=True, waypoints=WAYPOINTS if legs != "direct" else None)
                    judged.append(f.final_distance)
                    ends.append(after_attack(f.errors, f.active)["error_at_mission_end"])
                    ok += f.success_5m
                    bar.update()
                rows.append((name, legs, ok, float(np.mean(judged)), float(np.mean(ends))))
    env.close()
    print(f"\n{a.missions} missions per row, {a.injection} injection, GPS drift, goals 30-60 m, seed {a.seed}")
    print(f"{'controller':12s}{'mission':14s}{'success 5 m':>12s}{'error when judged':>19s}{'at mission end':>16s}")
    for name, legs, ok, judged_m, end_m in rows:
        print(f"{name:12s}{legs:14s}{f'{ok}/{a.missions}':>12s}{judged_m:>17.2f} m{end_m:>14.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
