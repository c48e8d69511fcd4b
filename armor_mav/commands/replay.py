"""``armor-mav replay``: summary, plot and open-loop re-run of a flight log (flown or imported), with an optional
offline attack overlay."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="summarise, plot and re-run a flight log (MCAP)")
    p.add_argument("file", help="flight log written by armor-mav connect or armor-mav import")
    p.add_argument("--plot", metavar="PNG", help="write a figure: top view, distance to goal and spoof offset, "
                                                 "altitude, and attack probabilities and sigma where there are any")
    p.add_argument("--controller", help="re-run this controller open loop over the recorded observations "
                                        "('flown' = the one that flew)")
    p.add_argument("--weights-dir", help="weights for --controller (default: the package's)")
    p.add_argument("--overlay", metavar="SCENARIO.toml",
                   help="add the scenario's GPS attacks to the logged GPS and fused position before the re-run "
                        "(an approximation: the vehicle does not react); times from the first tick")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def _gps_overlay(path: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """The scenario's raw GPS offset and its rate at each tick time, and its attack windows (autopilot clock)."""
    from armor_mav.cli import UserError
    from simulator.attacks import ScenarioError, load_scenario

    try:
        sched = load_scenario(path)
    except ScenarioError as e:
        raise UserError(str(e)) from None
    other = sorted({s.sensor for s in sched.specs} - {"gps"})
    if other:
        raise UserError(f"--overlay adds GPS attacks only; {Path(path).name} also attacks {', '.join(other)}")
    t0 = float(t[0])
    pos, vel = np.zeros((len(t), 3)), np.zeros((len(t), 3))
    for i, ti in enumerate(t):
        st = sched.evaluate(float(ti) - t0)
        pos[i], vel[i] = st.gps_pos, st.gps_vel
    windows = [{"sensor": "gps", "start": t0 + s.start, "end": t0 + s.end, "magnitude_m": s.magnitude,
                "text": f"overlay gps {s.pattern} {s.magnitude:g} m from {s.start:g} s"} for s in sched.specs]
    return pos, vel, windows


def run(args: argparse.Namespace) -> int:
    from armor_mav import replay
    from armor_mav.cli import UserError

    fl = replay.load(args.file)
    s = replay.summarize(fl)
    if fl.imported:
        s["imported"] = {k: fl.imported.get(k) for k in ("format", "source_file", "autopilot", "version",
                                                         "vehicle_type", "resampling", "missing")}
    if args.overlay and not args.controller:
        raise UserError("--overlay needs --controller (the controller whose detection it measures)")
    windows: list[dict[str, Any]] = []
    if args.overlay:
        if not len(fl.t):
            raise UserError(f"{args.file} has no control ticks: nothing to overlay")
        from armor_mav.log_import import overlay

        pos, vel, windows = _gps_overlay(args.overlay, fl.t)
        fl = overlay.apply_gps_offset(fl, pos, vel)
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
        found = replay.rerun_alerts(fl, r)
        probs = r.get("attack_probs")
        if probs is not None:
            from armor_mav.observation import ATTACK_CLASSES

            r["max_attack_probs"] = {c: float(np.nanmax(probs[:, j])) for j, c in enumerate(ATTACK_CLASSES)}
            if args.plot and fl.imported:  # the plot shows the re-run's probabilities (an imported log has none)
                fl.ticks = [{**tk, "attack_probs": probs[i].tolist(),
                             **({"sigma": r["sigma"][i].tolist()} if r.get("sigma") is not None else {})}
                            for i, tk in enumerate(fl.ticks)]
        if args.overlay:
            from armor_mav.log_import import overlay

            est = overlay.estimated_offset(r, fl.obs)
            s["overlay"] = {"scenario": args.overlay, "ekf_follow_tau_s": overlay.EKF_FOLLOW_TAU_S,
                            "approximation": "open loop: the vehicle does not react; the EKF is not re-run",
                            "attacks": overlay.overlay_report(fl.t, fl.overlay_fused, windows, found, est,
                                                              replay.DETECT_SLACK_S)}
        for key in ("actions", "attack_probs", "sigma", "offset", "recon"):
            r.pop(key, None)
        r["controller"] = name
        r["same_as_flown"] = name == fl.controller
        r["alerts"] = found
        if not windows and not s["attacks"]:  # a flight taken as clean: every alert is a false one
            r["false_alerts"] = replay.false_alert_rate(fl, found)
        s["rerun"] = r
    if args.plot:
        title = None
        if fl.imported:
            im = fl.imported
            title = (f"{im.get('source_file')} ({im.get('autopilot')} {im.get('version') or ''}, imported)"
                     + (f", re-run open loop: {s['rerun']['controller']}" if "rerun" in s else "")
                     + (", GPS overlay" if args.overlay else ""))
        from armor_mav.replay_plot import plot

        shown = s["rerun"]["alerts"] if "rerun" in s and fl.imported else None  # an imported log logged none
        s["plot"] = str(plot(fl, args.plot, title, windows if args.overlay else None, shown))
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    print(replay.format_summary(s))
    if "imported" in s:
        im = s["imported"]
        print(f"imported     from {im['source_file']} ({im['format']}, {im['autopilot']} {im['version'] or ''}, "
              f"{im['vehicle_type']}); {im['resampling']}")
        for m in im["missing"] or ():
            print(f"  missing: {m}")
    if "rerun" in s:
        _print_rerun(s)
    if "plot" in s:
        print(f"plot         {s['plot']}")
    return 0


def _print_rerun(s: dict[str, Any]) -> None:
    r = s["rerun"]
    if not r.get("compared", True):
        verdict = "(the log has no actions to compare with)"
    elif r["exact"]:
        verdict = "reproduces the logged actions exactly"
    else:
        verdict = f"differs from the logged actions (max |da| {r['max_abs_diff']:.3g}, {r['mismatched_ticks']} ticks)"
    print(f"re-run       {r['controller']} over {r['ticks']} ticks {verdict}")
    if "max_attack_probs" in r:
        print("  max p      " + ", ".join(f"{c} {p:.2f}" for c, p in r["max_attack_probs"].items() if c != "none"))
    raised = [a for a in r["alerts"] if a["event"] == "suspected"]
    print(f"  would alert {len(raised)} times" + "".join(f"\n    {a['t_boot']:.1f} s (+{a['t']:.1f} s): {a['text']}"
                                                                for a in raised))
    fa = r.get("false_alerts")
    if fa is not None:
        per_h = fa["attack_alerts_per_hour"]
        print(f"  false alerts (a clean flight): {fa['attack_alerts']} attack, {fa['uncertainty_alerts']} uncertainty "
              f"over {fa['flight_hours'] * 3600:.0f} s" + (f" = {per_h:.0f} attack alerts per flight hour"
                                                             if per_h is not None else ""))
    for w in s.get("overlay", {}).get("attacks", ()):
        det = f"detected after {w['detection_delay_s']:.1f} s" if w["detected"] else "not detected"
        off = (f"; offset at window end {w['injected_offset_m']:.1f} m injected (fused), "
               + (f"{w['estimated_offset_m']:.1f} m estimated (error {w['offset_error_m']:.1f} m)"
                  if "estimated_offset_m" in w else "no estimate")) if "injected_offset_m" in w else ""
        print(f"  overlay    {w['text']}: {det}{off}")
    if "overlay" in s:
        print(f"  ({s['overlay']['approximation']})")
