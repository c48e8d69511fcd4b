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
    p.add_argument("--workers", type=int, default=None, help="parallel worker processes (default: CPU count)")
    p.add_argument("--missions", type=int, default=None, help="missions per cell (overrides the file)")
    p.add_argument("--out", default=None, help="output folder (default runs/campaign-NAME)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from training.campaign import load_campaign, run_campaign

    if args.workers is not None and args.workers < 1:
        raise ValueError("--workers must be at least 1")
    c = load_campaign(args.file, missions=args.missions)
    if args.dialect != "px4" and not args.mavlink:
        raise ValueError("--dialect needs --mavlink (the in-process campaign has no MAVLink front)")
    c.dialect = args.dialect
    suffix = ("-mavlink" if args.mavlink else "") + ("" if args.dialect == "px4" else f"-{args.dialect}")
    out = Path(args.out or f"runs/campaign-{c.name}{suffix}")
    report = run_campaign(c, out, workers=args.workers, mavlink=args.mavlink, progress=not args.quiet)
    print((out / "results.md").read_text())
    m = report["meta"]
    print(f"{m['missions_per_minute']} flights/min ({m['mode']}, {m['workers']} workers); results in {out}/")
    return 0
