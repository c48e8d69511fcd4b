"""``armor-mav demo``: the README's main job.

By default: start ``armor-mav sitl`` in estimator injection (the spoof fools the autopilot's own
estimator, as a real GPS spoofer does), fly the shipped ARMOR to a goal about 54 m away with
``armor-mav connect`` while a scripted ground station spoofs GPS mid-leg with MAV_CMD_INJECT_FAILURE
and later ends it, then the classical pid-ekf and the plain PID through the same attack, and print the outcomes
(:mod:`armor_mav.demo_flight`); the MCAP logs and replay PNGs stay in ``--out``. ``--scripted`` flies the
emulated autopilot alone in-process (no MAVLink, no learned controller).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from armor_mav import __version__


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("demo", help="ARMOR vs PID through a GPS spoof of the autopilot's estimator (or --scripted)")
    d.add_argument("--out", default="logs/demo", help="where the flight logs and plots go (default logs/demo)")
    d.add_argument("--controllers", default="armor-ekf,armor,pid-ekf,pid",
                   help="comma-separated, flown in this order (default: ARMOR on the classical offset filter, the "
                        "ARMOR student alone, the classical pid-ekf, the plain PID)")
    d.add_argument("--fly-for", type=float, default=None, help="seconds in control per flight (default 60)")
    d.add_argument("--scripted", action="store_true",
                   help="instead: a scripted in-process flight of the emulated autopilot")
    d.add_argument("--scenario", help="attack scenario TOML played by the SITL, times relative to arming, instead "
                                      "of the ground station's failure injection (e.g. "
                                      "simulator/scenarios/gps_drift.toml; --scripted: none)")
    d.add_argument("--weights-dir", help="learned controllers' weights (default: the package's)")
    d.add_argument("--airframe", default="x500", help="--scripted: airframe")
    d.add_argument("--seed", type=int, default=0, help="--scripted: seed")
    d.add_argument("--injection", choices=("estimator", "observation"), default=None,
                   help="where attacks act (default estimator: the autopilot's own estimator is spoofed; observation: "
                        "only what the companion reads, the paper's setting)")
    d.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.scripted:
        return _scripted(args)
    from armor_mav.demo_flight import FLY_FOR_S, run_demo
    from armor_mav.launcher import LaunchError

    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not names:
        raise ValueError("--controllers needs at least one name")
    fly_for = FLY_FOR_S if args.fly_for is None else args.fly_for
    if not fly_for > 0:
        raise ValueError(f"--fly-for {args.fly_for} must be positive")
    check_before_flying(names, args.weights_dir, args.scenario)
    print(f"armor-mav {__version__} demo: GPS spoofing in the SITL, controllers {', '.join(names)}")
    try:
        run_demo(args.out, controllers=names, weights_dir=args.weights_dir, fly_for=fly_for,
                 injection=args.injection or "estimator", scenario=args.scenario)
    except LaunchError as e:
        print(f"armor-mav: error: demo flight failed: {e}", file=sys.stderr)
        return 1
    return 0


def check_before_flying(names: list[str], weights_dir: str | None, scenario: str | Path | None) -> None:
    """Load every controller and the scenario as the flights will: ValueError (one line) before anything flies."""
    from armor_mav.daemon.controller_adapter import load
    from simulator.attacks import load_scenario

    if scenario is not None:
        if not Path(scenario).is_file():
            raise ValueError(f"no such scenario file: {scenario}")
        load_scenario(scenario)  # ScenarioError is a ValueError naming the file and the attack
    for name in names:
        load(name, weights_dir)


def _scripted(args: argparse.Namespace) -> int:
    r = fly_scripted_autopilot_demo(scenario=args.scenario, airframe=args.airframe, seed=args.seed,
                                    injection=args.injection or "estimator")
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


def fly_scripted_autopilot_demo(scenario: str | None = None, airframe: str = "x500", seed: int = 0,
                                injection: str = "estimator", north: float = 10.0, alt: float = 5.0) -> dict:
    """The emulated autopilot alone, in-process: arm, take off, ``north`` m in OFFBOARD, hold, land.

    Optionally under an attack scenario; returns the autopilot's events and the estimate against the truth.
    """
    import numpy as np

    from simulator.attacks import load_scenario
    from simulator.autopilot import Mode, PositionTarget
    from simulator.world import Simulation

    sim = Simulation(airframe, seed=seed, injection=injection)
    schedule = load_scenario(scenario) if scenario else None
    sim.reset(schedule=schedule)
    ap = sim.autopilot
    ap.params = type(ap.params)(**{**ap.params.__dict__, "takeoff_alt": alt})
    log: list[str] = []
    max_err = 0.0

    def run(seconds: float, target: np.ndarray | None = None) -> None:
        nonlocal max_err
        for i in range(int(seconds * 240)):
            if target is not None and i % 8 == 0:
                ap.set_target(PositionTarget(pos=target))
            sim.step(1)
            max_err = max(max_err, float(np.linalg.norm(sim.estimate.pos - sim.truth.pos)))
            while ap.events:
                log.append(f"{sim.time:6.1f}s  {ap.events.popleft()}")

    ap.arm(sim.estimate)
    ap.set_mode(Mode.TAKEOFF, sim.estimate)
    run(8.0)
    target = sim.estimate.pos + np.array([north, 0.0, 0.0])
    ap.set_target(PositionTarget(pos=target))
    ap.set_mode(Mode.OFFBOARD, sim.estimate)
    run(15.0, target)
    reached_est = sim.estimate.pos.copy()
    reached_true = sim.truth.pos.copy()
    ap.set_mode(Mode.HOLD, sim.estimate)
    run(2.0)
    ap.set_mode(Mode.LAND, sim.estimate)
    run(15.0)
    result = {
        "events": log,
        "target_ned": target.tolist(),
        "estimate_at_target": reached_est.tolist(),
        "truth_at_target": reached_true.tolist(),
        "true_error_m": float(np.linalg.norm(reached_true - target)),
        "max_estimate_error_m": max_err,
        "armed_at_end": ap.armed,
        "landed": ap.landed,
        "sim_time_s": sim.time,
    }
    sim.close()
    return result
