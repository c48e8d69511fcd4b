"""``armor-mav demo``: the README's main job."""

from __future__ import annotations

import argparse

from armor_mav import __version__


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("demo", help="fly a short scripted mission of the emulated autopilot")
    d.add_argument("--scenario", help="attack scenario TOML (times relative to arming)")
    d.add_argument("--airframe", default="x500")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--injection", choices=("estimator", "observation"), default="estimator")
    d.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from armor_mav.scripted_flight import fly

    r = fly(scenario=args.scenario, airframe=args.airframe, seed=args.seed, injection=args.injection)
    print(f"armor-mav {__version__} scripted flight ({args.airframe}, seed {args.seed}"
          f"{', scenario ' + args.scenario if args.scenario else ''})")
    for line in r["events"]:
        print("  " + line)
    t, e, g = r["truth_at_target"], r["estimate_at_target"], r["target_ned"]
    print(f"target       N {g[0]:7.2f}  E {g[1]:7.2f}  D {g[2]:7.2f}")
    print(f"estimate     N {e[0]:7.2f}  E {e[1]:7.2f}  D {e[2]:7.2f}")
    print(f"truth        N {t[0]:7.2f}  E {t[1]:7.2f}  D {t[2]:7.2f}")
    print(f"true error at target {r['true_error_m']:.2f} m; largest estimate error {r['max_estimate_error_m']:.2f} m")
    print(f"landed {r['landed']}, armed at end {r['armed_at_end']}, {r['sim_time_s']:.0f} s simulated")
    return 0
