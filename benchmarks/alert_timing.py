"""When does a controller's attack alert fire, and how often does it fire with no attack?

Flies evaluate's seeded missions in-process and feeds each controller's attack probabilities to the
daemon's own alert logic (``AttackDetector``), as ``armor-mav connect`` would:

- attacked missions: the first time the estimate's horizontal error passes 3 m, and whether a
  "suspected" alert came no later than 5 s after it;
- missions without attack: the share with any alert (false alerts).

    .venv/bin/python benchmarks/alert_timing.py --controller pid-ekf --missions 50 --seed 1000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from armor_mav import observation as oc  # noqa: E402
from armor_mav.controllers import load_controller  # noqa: E402
from armor_mav.daemon.alerts import AttackDetector  # noqa: E402
from armor_mav.daemon.controller_adapter import plain_info  # noqa: E402
from simulator.attacks import AttackSchedule  # noqa: E402
from training.common import make_env  # noqa: E402
from training.evaluate import mission_schedule  # noqa: E402

ERROR_M, WITHIN_S = 3.0, 5.0


def fly(ctl, env, seed: int, schedule: AttackSchedule, stop_at_attack_end: bool) -> dict:
    """One mission: alert times, the time the estimate error first passes ERROR_M, success."""
    env.unwrapped.forced_schedule = schedule
    env.unwrapped.with_evidence = bool(getattr(ctl, "needs_evidence", False))
    obs, info = env.reset(seed=seed)
    ctl.reset()
    sim, det = env.unwrapped.sim, AttackDetector()
    n, t_alert, t_err, was_on = 0, None, None, False
    while True:
        evidence = info["evidence"] if getattr(ctl, "needs_evidence", False) else None
        a, ci = ctl.act(obs, evidence=evidence) if evidence is not None else ctl.act(obs)
        t = n / oc.CONTROL_HZ
        probs = plain_info(ci).get("attack_probs")
        if any(x.event == "suspected" for x in det.update(t, probs)) and t_alert is None:
            t_alert = t
        obs, _, term, trunc, info = env.step(a)
        n += 1
        err = float(np.hypot(*(sim.estimate.pos[:2] - sim.truth.pos[:2])))
        if t_err is None and err > ERROR_M:
            t_err = t
        on = bool(info["attack_active"])
        if term or trunc or (stop_at_attack_end and was_on and not on):
            return {"t_alert": t_alert, "t_err": t_err, "success_5m": bool(info["success_5m"])}
        was_on = was_on or on


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="pid-ekf")
    p.add_argument("--attack", default="gps")
    p.add_argument("--injection", default="estimator", choices=("estimator", "observation"))
    p.add_argument("--missions", type=int, default=50)
    p.add_argument("--seed", type=int, default=1000)
    args = p.parse_args()
    ctl = load_controller(args.controller)
    env = make_env({"attack": "none", "injection": args.injection, "setpoint_base": "control", "episode_s": 80.0})
    crossed, in_time, delays = 0, 0, []
    for k in tqdm(range(args.missions), desc=f"{args.controller} under {args.attack}"):
        r = fly(ctl, env, args.seed + k, mission_schedule(args.attack, args.seed, k), stop_at_attack_end=True)
        if r["t_err"] is None:
            continue
        crossed += 1
        in_time += r["t_alert"] is not None and r["t_alert"] <= r["t_err"] + WITHIN_S
        delays.append(r["t_alert"] - r["t_err"] if r["t_alert"] is not None else float("inf"))
    false_alerts = 0
    for k in tqdm(range(args.missions), desc=f"{args.controller} without attack"):
        r = fly(ctl, env, args.seed + k, AttackSchedule([]), stop_at_attack_end=False)
        false_alerts += r["t_alert"] is not None
    med = f"{np.median(delays):.2f}" if delays else "-"
    print(f"{args.controller}, {args.attack} ({args.injection} injection), {args.missions} missions, seed {args.seed}:")
    print(f"  estimate error passed {ERROR_M:g} m in {crossed}; alert within {WITHIN_S:g} s of that in "
          f"{in_time}/{crossed}; alert minus crossing median {med} s")
    print(f"  no attack: missions with an alert {false_alerts}/{args.missions}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
