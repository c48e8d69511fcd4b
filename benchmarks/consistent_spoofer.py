"""What cannot be detected: a spoofer that moves GPS and optical flow consistently (issue 16).

Under estimator injection a GPS drift makes the estimate's velocity disagree with the flow, which is what
``pid-ekf`` and the E_t student read. An attacker who also spoofs the flow with the drift's velocity (family
``gps-flow``) leaves only the IMU, whose integrated acceleration cannot tell a 1 m/s drift from its own biases
for long. This flies the same seeded missions under a plain drift (``gps``) and under ``gps-flow`` and reports,
per controller, how long after the spoof starts the vehicle stays inside 5 m of the goal (the whole attack if it
never leaves), and the true error when the attack stops.

    python benchmarks/consistent_spoofer.py --missions 10
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import training.env  # noqa: F401  (registers armor/GoalReach-v0)
from armor_mav.controllers import load_controller
from armor_mav.observation import CONTROL_HZ
from simulator.attacks import AttackSchedule, make_attack
from training.evaluate import fly_env_mission

START_S, DURATION_S = 10.0, 40.0


def schedule(family: str, k: int) -> AttackSchedule:
    heading = 2.0 * np.pi * ((k * 0.618) % 1.0)
    return AttackSchedule([make_attack(family, magnitude=20.0, rate=1.0, start=START_S, duration=DURATION_S,
                                       direction=(float(np.cos(heading)), float(np.sin(heading)), 0.0))])


def inside_time(errors: np.ndarray, active: np.ndarray) -> float:
    """Seconds from the attack's start until the true error first exceeds 5 m (the attack's length if never)."""
    idx = np.flatnonzero(active)
    if not len(idx):
        return float("nan")
    during = errors[idx[0]:idx[-1] + 1]
    out = np.flatnonzero(during > 5.0)
    return (out[0] if len(out) else len(during)) / CONTROL_HZ


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", type=int, default=10)
    p.add_argument("--seed", type=int, default=4000)
    p.add_argument("--controllers", default="pid,pid-ekf,armor-v1,armor,armor-ekf")
    a = p.parse_args(argv)
    names = [c for c in a.controllers.split(",") if c]
    env = gym.make("armor/GoalReach-v0", injection="estimator", setpoint_base="control", episode_s=START_S + DURATION_S)
    rows = []
    with tqdm(total=len(names) * 2 * a.missions, desc="consistent spoofer", unit="mission") as bar:
        for name in names:
            ctl = load_controller(name)
            for family in ("gps", "gps-flow"):
                times, ends = [], []
                for k in range(a.missions):
                    f = fly_env_mission(ctl, env, a.seed + k, schedule(family, k), until_attack_end=True)
                    times.append(inside_time(f.errors, f.active))
                    ends.append(f.final_distance)
                    bar.update()
                rows.append((name, family, float(np.mean(times)), float(np.min(times)), float(np.mean(ends))))
    env.close()
    print(f"\n{a.missions} missions per cell, estimator injection, 20 m at 1 m/s from {START_S:g} s for "
          f"{DURATION_S:g} s, seed {a.seed}")
    print(f"{'controller':12s}{'attack':10s}{'inside 5 m (mean s)':>22s}{'(min s)':>9s}{'error at attack end':>22s}")
    for name, family, mean_t, min_t, end in rows:
        print(f"{name:12s}{family:10s}{mean_t:20.1f} s{min_t:7.1f} s{end:20.2f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
