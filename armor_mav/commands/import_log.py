"""``armor-mav import``: a PX4 ULog or a MAVLink tlog -> an MCAP flight log that ``replay`` and Foxglove read."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import", help="convert a PX4 ULog (.ulg) or MAVLink tlog (.tlog) into an MCAP flight log")
    p.add_argument("file", help="the log: FILE.ulg (needs pyulog: pip install 'armor-mav[logs]') or FILE.tlog")
    p.add_argument("--out", help="the MCAP to write (default: FILE.mcap beside the log; never overwritten)")
    p.add_argument("--goal", help="goal N,E,D (local NED, m) that O_t is relative to (default: last logged position)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from armor_mav.cli import UserError
    from armor_mav.log_import import common

    path = Path(args.file)
    if not path.is_file():
        raise UserError(f"no such log: {path}")
    out = Path(args.out) if args.out else path.with_suffix(".mcap")
    if out.exists():
        raise UserError(f"{out} exists; name another with --out")
    goal = None
    if args.goal:
        try:
            goal = [float(v) for v in args.goal.split(",")]
        except ValueError:
            goal = []
        if len(goal) != 3:
            raise UserError(f"--goal takes N,E,D, got {args.goal!r}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".ulg":
            from armor_mav.log_import import ulog

            src = ulog.read(path)
        elif suffix == ".tlog":
            from armor_mav.log_import import tlog

            src = tlog.read(path)
        else:
            raise UserError(f"{path.name}: expected a .ulg (PX4 ULog) or .tlog (MAVLink telemetry log)")
        meta = common.write_mcap(src, out, goal)
    except ValueError as e:
        raise UserError(str(e)) from None
    except ModuleNotFoundError as e:
        if e.name != "pyulog":
            raise
        raise UserError(str(e)) from None
    print(f"imported     {path} ({src.fmt}, {meta.get('autopilot')} {meta.get('version') or ''}, "
          f"{meta.get('vehicle_type')})")
    print(f"wrote        {out}: {meta['ticks']} ticks over {meta['duration_s']:.1f} s; {meta['resampling']}")
    print(f"E_t sources  {', '.join(meta['evidence_sources']) or 'none'}; ground truth "
          f"{'yes' if meta['ground_truth'] else 'no'}")
    for m in meta["missing"]:
        print(f"missing      {m}")
    return 0
