"""``armor-mav train STAGE``: ARMOR's two stages, the baselines and the zero-shot variants."""

from __future__ import annotations

import argparse
import sys

STAGES = ("teacher", "student", "baseline-rl", "rarl", "hrp", "zs-gps", "zs-gyro")
WITH_ITERATIONS = ("student", "rarl", "zs-gps", "zs-gyro")  # the stages whose config has ``iterations``


def register(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("train", help="train a stage (teacher, student, baselines, zero-shot variants)",
                       description="Train one stage from training/configs/STAGE.toml (or --config). "
                                   "Outputs go to runs/<name>/ (checkpoints, curve.csv, curve.png, model.pt).")
    t.add_argument("stage", choices=STAGES)
    t.add_argument("--config", help="TOML config (default: training/configs/STAGE.toml)")
    t.add_argument("--runs", help="output folder for runs (default: ./runs in the repository)")
    t.add_argument("--timesteps", type=int, help="override the config's training budget (env steps)")
    t.add_argument("--iterations", type=int,
                   help="student and zero-shot stages: DAgger iterations; rarl: protagonist/adversary alternations "
                        "(overrides the config)")
    t.add_argument("--resume", action="store_true", help="continue from the run's last checkpoint")
    t.add_argument("--ship", action="store_true", help="copy the result into armor_mav/weights/")
    t.add_argument("--weights-dir", help="where --ship writes (default: the package's weights folder)")
    t.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from armor_mav.cli import UserError

    if args.timesteps is not None and args.timesteps <= 0:
        raise UserError(f"--timesteps must be positive, got {args.timesteps}")
    if args.iterations is not None and args.iterations <= 0:
        raise UserError(f"--iterations must be positive, got {args.iterations}")
    if args.iterations is not None and args.stage not in WITH_ITERATIONS:
        raise UserError(f"--iterations applies to {', '.join(WITH_ITERATIONS)}, not {args.stage}")
    from training import stages

    command = "armor-mav " + " ".join(sys.argv[1:])  # recorded in the weights' JSON record
    r = stages.run(args.stage, command, config=args.config, runs_dir=Path(args.runs) if args.runs else None,
                   resume=args.resume, timesteps=args.timesteps,
                   ship_to=Path(args.weights_dir) if args.weights_dir else None, do_ship=args.ship,
                   overrides={"iterations": args.iterations} if args.iterations else None)
    rec = r["record"]
    print(f"{args.stage}: {rec.get('timesteps')} timesteps in {rec.get('wall_time_s')} s -> {r['model_path']}")
    if r["shipped"]:
        print(f"shipped {r['shipped']}")
    return 0
