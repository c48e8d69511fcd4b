"""``armor-mav replay``: summary, plot and open-loop re-run of a flight log."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="summarise, plot and re-run a flight log (MCAP)")
    p.add_argument("file", help="flight log written by armor-mav connect")
    p.add_argument("--plot", metavar="PNG", help="write a figure: top view, altitude, attack probabilities, sigma")
    p.add_argument("--controller", help="re-run this controller open loop over the recorded observations "
                                        "('flown' = the one that flew)")
    p.add_argument("--weights-dir", help="weights for --controller (default: the package's)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from armor_mav import replay

    fl = replay.load(args.file)
    s = replay.summarize(fl)
    if args.controller:
        from armor_mav.daemon.controller_adapter import load

        name = fl.controller if args.controller == "flown" else args.controller
        if not name:
            raise ValueError("the log does not say which controller flew; name one with --controller")
        if not len(fl.t):
            raise ValueError(f"{args.file} has no control ticks: nothing to re-run")
        wdir = args.weights_dir
        flown_file = fl.data.metadata.get("flight", {}).get("weights_file")
        if wdir is None and name == fl.controller and flown_file and Path(flown_file).is_file():
            wdir = Path(flown_file).parent  # the weights that flew
        r = replay.rerun(fl, load(name, wdir))
        r.pop("actions")
        r["controller"] = name
        r["same_as_flown"] = name == fl.controller
        s["rerun"] = r
    if args.plot:
        s["plot"] = str(replay.plot(fl, args.plot))
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    print(replay.format_summary(s))
    if "rerun" in s:
        r = s["rerun"]
        verdict = "reproduces the logged actions exactly" if r["exact"] else \
            f"differs from the logged actions (max |da| {r['max_abs_diff']:.3g}, {r['mismatched_ticks']} ticks)"
        print(f"re-run       {r['controller']} over {r['ticks']} ticks {verdict}")
    if "plot" in s:
        print(f"plot         {s['plot']}")
    return 0
