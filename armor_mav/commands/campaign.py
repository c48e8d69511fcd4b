"""``armor-mav campaign FILE``: attack campaigns that reproduce the paper's tables."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="fly controllers x attacks x seeded missions; tables and plots")
    p.add_argument("file", help="campaign TOML (see campaigns/)")
    p.add_argument("--mavlink", action="store_true",
                   help="fly every mission with a real armor-mav sitl + armor-mav connect over UDP loopback")
    p.add_argument("--dialect", choices=("px4", "ardupilot"), default="px4",
                   help="with --mavlink: the SITL's MAVLink front (default px4; ardupilot: ArduCopter over TCP)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: a process pool on this machine (default); ray: one Ray task per mission")
    p.add_argument("--address", default=None,
                   help="with --engine ray: the Ray cluster to join (HOST:PORT, ray://HOST:PORT or auto; "
                        "default: start a local Ray)")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel worker processes (default: CPU count; with a local Ray, its CPUs)")
    p.add_argument("--missions", type=int, default=None, help="missions per cell (overrides the file)")
    p.add_argument("--out", default=None, help="output folder (default runs/campaign-NAME)")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign in OUT/missions.jsonl: fly only what it does not hold (or failed)")
    p.add_argument("--report-only", action="store_true",
                   help="fly nothing: rebuild the tables and figures from OUT/missions.jsonl")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from training.campaign import load_campaign
    from training.campaign_engines import check_engine, run_campaign
    from training.campaign_results import build_report

    if args.workers is not None and args.workers < 1:
        raise ValueError("--workers must be at least 1")
    if args.report_only and args.resume:
        raise ValueError("--report-only flies nothing: drop --resume")
    check_engine(args.engine, args.address)
    c = load_campaign(args.file, missions=args.missions)
    if args.dialect != "px4" and not args.mavlink:
        raise ValueError("--dialect needs --mavlink (the in-process campaign has no MAVLink front)")
    c.dialect = args.dialect
    suffix = ("-mavlink" if args.mavlink else "") + ("" if args.dialect == "px4" else f"-{args.dialect}")
    out = Path(args.out or f"runs/campaign-{c.name}{suffix}")
    if args.report_only:
        report = build_report(c, out, args.mavlink)
    else:
        try:
            report = run_campaign(c, out, workers=args.workers, mavlink=args.mavlink, progress=not args.quiet,
                                  engine=args.engine, address=args.address, resume=args.resume)
        finally:
            if args.engine == "ray":
                from training.campaign_ray import shutdown

                shutdown()
    print((out / "results.md").read_text())
    m = report["meta"]
    if m["missions_failed"] or m["missions_missing"]:
        print(f"{m['missions_failed']} missions failed, {m['missions_missing']} not flown")
    if m["wall_s"] is not None:
        print(f"{m['missions_per_minute']} flights/min ({m['mode']}, {m['engine']} engine, {m['workers']} workers); "
              f"results in {out}/")
    return 0
