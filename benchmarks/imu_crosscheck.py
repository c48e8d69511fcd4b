"""What the IMU could tell against the consistent spoofer (issue 16): a velocity cross-check, measured.

A spoofer that moves GPS and optical flow together (``gps-flow``, see ``benchmarks/consistent_spoofer.py``) leaves
only the IMU. The natural test: over a window of ``--window`` s, the estimate's velocity change against the
specific force of E_t's IMU block, rotated to NED by the estimated attitude and integrated, less the
accelerometer's bias (the same residual's rate over the ``--bias-s`` s before the window).

This flies the consistent spoofer's missions (estimator injection, pid-ekf flying) without attack and under each
family, and prints the largest residual over the whole attack-free flight and over each attack's first seconds.
Where the two overlap, no threshold tells the spoof's onset from the IMU's and the attitude's own errors.

    .venv/bin/python benchmarks/imu_crosscheck.py --missions 10
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))

from consistent_spoofer import DURATION_S, START_S, schedule

import training.env  # noqa: E402,F401  (registers armor/GoalReach-v0)
from armor_mav import observation as oc  # noqa: E402
from armor_mav.controllers import load_controller
from armor_mav.evidence import horizontal_acceleration_ned  # noqa: E402
from simulator.attacks import AttackSchedule  # noqa: E402

_ACC = slice(oc.evidence_index("acc_x"), oc.evidence_index("acc_z") + 1)


def residuals(vel: np.ndarray, acc: np.ndarray, window: int, bias_n: int) -> np.ndarray:
    """Per step, |horizontal velocity change over ``window`` steps - integrated acceleration| less the residual's
    rate over the ``bias_n`` steps before the window; 0 until there is that much history."""
    integral = np.vstack([np.zeros(2), np.cumsum(acc, axis=0) / oc.CONTROL_HZ])[1:]
    out = np.zeros(len(vel))
    for t in range(window + bias_n, len(vel)):
        t1, t0 = t - window, t - window - bias_n
        r = (vel[t] - vel[t1]) - (integral[t] - integral[t1])
        bias = ((vel[t1] - vel[t0]) - (integral[t1] - integral[t0])) * (window / bias_n)
        out[t] = float(np.hypot(*(r - bias)))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", type=int, default=10)
    p.add_argument("--seed", type=int, default=4000)
    p.add_argument("--window", type=float, default=2.0, help="seconds the velocity change is taken over")
    p.add_argument("--bias-s", type=float, default=8.0, help="seconds before the window the bias is taken from")
    p.add_argument("--threshold", type=float, default=0.9, help="m/s: the alarm level to count against")
    a = p.parse_args(argv)
    window, bias_n = round(a.window * oc.CONTROL_HZ), round(a.bias_s * oc.CONTROL_HZ)
    env = gym.make("armor/GoalReach-v0", injection="estimator", setpoint_base="control", episode_s=START_S + DURATION_S)
    ctl = load_controller("pid-ekf")
    first_s = a.window + 2.0  # an attack's first seconds: its onset has crossed the window by then
    rows = {}
    with tqdm(total=3 * a.missions, desc="IMU cross-check", unit="mission") as bar:
        for family in ("none", "gps", "gps-flow"):
            largest = []
            for k in range(a.missions):
                u = env.unwrapped
                u.forced_schedule = AttackSchedule([]) if family == "none" else schedule(family, k)
                u.with_evidence = True
                obs, info = env.reset(seed=a.seed + k)
                ctl.reset()
                vel, acc, active = [], [], []
                done = False
                while not done:
                    action, _ = ctl.act(obs, evidence=info["evidence"])
                    obs, _, term, trunc, info = env.step(action)
                    f = tuple(float(x) for x in info["evidence"][_ACC])
                    acc.append(horizontal_acceleration_ned(f, tuple(float(x) for x in obs[oc.OBS_ATT])))
                    vel.append(np.asarray(obs[oc.OBS_VEL][:2], dtype=float))
                    active.append(bool(info["attack_active"]))
                    done = term or trunc
                r = residuals(np.array(vel), np.array(acc), window, bias_n)
                if family != "none":
                    start = int(np.flatnonzero(active)[0])
                    r = r[start:start + int(first_s * oc.CONTROL_HZ)]
                largest.append(float(r.max()))
                bar.update()
            rows[family] = np.array(largest)
    env.close()
    print(f"\n{a.missions} missions each, seed {a.seed}, window {a.window:g} s, bias from the {a.bias_s:g} s before it")
    print("largest horizontal residual (m/s), over the whole flight without attack, over the first "
          f"{first_s:g} s of an attack: median (range) over the missions")
    for family, largest in rows.items():
        print(f"  {family:10s}{np.median(largest):6.2f} ({largest.min():.2f}-{largest.max():.2f})")
    clean = rows["none"].max()
    print(f"attack-free flights above the threshold: {int(np.sum(rows['none'] > a.threshold))}/{a.missions}")
    for family in ("gps", "gps-flow"):
        print(f"{family} onsets above the threshold: {int(np.sum(rows[family] > a.threshold))}/{a.missions}, "
              f"above the largest attack-free residual ({clean:.2f} m/s): {int(np.sum(rows[family] > clean))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
