"""``armor-mav evaluate``: fly N seeded missions in-process and print success, crash and state drift."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from armor_mav.registry import NAMES

    e = sub.add_parser("evaluate", help="fly seeded missions with a controller under an attack, print the metrics",
                       description="Success at 5 m and 0.5 m, crash rate and state drift (paired against the same "
                                   "seeded mission without attack) of one controller under one attack.")
    e.add_argument("--controller", required=True, choices=NAMES)
    e.add_argument("--attack", required=True,
                   help="'none', a family (gps, gyro, accel, mag, flow, gps-ramp, gps-stair), 'a+b', or a scenario")
    e.add_argument("--missions", type=int, default=20)
    e.add_argument("--seed", type=int, default=0, help="mission k uses seed SEED+k (same for every controller)")
    e.add_argument("--json", help="write the result object to this file")
    e.add_argument("--injection", choices=("observation", "estimator"), default="observation",
                   help="where attacks act (default: observation, the setting the shipped models were trained in)")
    e.add_argument("--setpoint-base", choices=("control", "telemetry"), default="control",
                   help="setpoint = offset from the autopilot's own estimate (control, as trained) or from telemetry")
    e.add_argument("--episode-s", type=float, default=80.0, help="mission length in seconds (default 80)")
    e.add_argument("--until-attack-end", action="store_true",
                   help="end each mission when its attack stops (success judged under attack)")
    e.add_argument("--fly-on", action="store_true",
                   help="with --until-attack-end: judge at attack end, then fly on to the end of the episode and "
                        "report the error at attack end, the worst error after it and the error at mission end")
    e.add_argument("--goal-distance", metavar="MIN,MAX", help="goal distance range in metres (default 5,20)")
    e.add_argument("--carrot", type=float, metavar="M",
                   help="fly behind a lookahead carrot at most M metres ahead (armor_mav/carrot.py)")
    e.add_argument("--ranges", choices=("paper", "extended"), default="paper",
                   help="attack magnitudes from the paper's table (default) or the extended research range")
    e.add_argument("--weights-dir", help="load weights from this folder instead of the package's")
    e.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from armor_mav.cli import UserError

    if args.missions <= 0:
        raise UserError(f"--missions must be positive, got {args.missions}")
    if args.episode_s <= 0:
        raise UserError(f"--episode-s must be positive, got {args.episode_s}")
    if args.fly_on and not args.until_attack_end:
        raise UserError("--fly-on goes with --until-attack-end")
    if args.carrot is not None and not args.carrot > 0:
        raise UserError(f"--carrot must be a positive distance in metres, got {args.carrot}")
    goal_distance = None
    if args.goal_distance:
        try:
            lo, hi = (float(v) for v in args.goal_distance.split(","))
        except ValueError:
            raise UserError(f"--goal-distance takes MIN,MAX in metres, got {args.goal_distance!r}") from None
        if not 0 < lo <= hi:
            raise UserError(f"--goal-distance needs 0 < MIN <= MAX, got {args.goal_distance!r}")
        goal_distance = (lo, hi)
    from training.evaluate import evaluate, format_result

    r = evaluate(args.controller, args.attack, args.missions, seed=args.seed, injection=args.injection,
                 setpoint_base=args.setpoint_base, episode_s=args.episode_s, weights_dir=args.weights_dir,
                 until_attack_end=args.until_attack_end, fly_on=args.fly_on, goal_distance=goal_distance,
                 carrot_m=args.carrot, ranges=args.ranges)
    print(format_result(r))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    return 0
