"""The GPS-spoofing demonstration: ARMOR and the plain PID flying the same attacked mission.

For each controller: start ``armor-mav sitl`` (lockstep, the GPS scenario, ground truth on the
companion link) on free loopback ports, fly it with ``armor-mav connect`` (take off, fly to the
goal, stop after a fixed time in control), then read the flight log back. Both runs use the
same seed and scenario, so the only difference is the controller. By default the SITL spoofs what
the companion reads (``--injection observation``, the setting ARMOR is trained in, the paper's);
``estimator`` spoofs the autopilot's own estimator as well, as a real GPS spoofer would. Everything a user would run
by hand, as subprocesses over real UDP; the logs and a replay PNG stay in ``out_dir``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armor_mav import replay
from armor_mav.ports import free_udp_ports

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "simulator" / "scenarios" / "gps_drift.toml"


@dataclass
class DemoResult:
    controller: str
    log: Path
    exit_code: int
    summary: dict
    true_error_end_m: float
    worst_true_error_attack_m: float
    true_error_attack_end_m: float  # when the attack stops (the end of the flight if it is still on)
    alerts: list[str]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "armor_mav.cli", *args]


def fly_one(controller: str, out_dir: Path, goal=(20.0, 0.0, -5.0), takeoff: float = 5.0, fly_for: float = 35.0,
            scenario: Path = SCENARIO, seed: int = 1, weights_dir: str | None = None, quiet: bool = True,
            timeout: float = 300.0, injection: str = "observation") -> DemoResult:
    """One SITL + connect flight; returns what the flight log says."""
    bind, remote = free_udp_ports(2)
    log_dir = out_dir / controller
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    sitl = subprocess.Popen(_cli("sitl", "--lockstep", "--scenario", str(scenario), "--seed", str(seed),
                                 "--injection", injection, "--truth-on-companion", "--api-link", f"{bind}:{remote}",
                                 "--gcs-link", "off", "--quiet"), cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        args = ["connect", f"udpin:127.0.0.1:{remote}", "--controller", controller, "--takeoff", str(takeoff),
                "--goal", ",".join(f"{v:g}" for v in goal), "--fly-for", str(fly_for), "--log-dir", str(log_dir)]
        if weights_dir:
            args += ["--weights-dir", weights_dir]
        if quiet:
            args.append("--quiet")
        p = subprocess.run(_cli(*args), cwd=REPO, env=env, timeout=timeout,
                           stdout=subprocess.DEVNULL, stderr=None if not quiet else subprocess.PIPE, text=True)
    finally:
        sitl.terminate()
        try:
            sitl.wait(10)
        except subprocess.TimeoutExpired:
            sitl.kill()
    logs = sorted(log_dir.glob("*.mcap"), key=lambda f: f.stat().st_mtime)
    if not logs:
        err = (p.stderr or "").strip().splitlines()
        raise RuntimeError(f"{controller} flight left no log ({err[-1] if err else 'no output'})")
    fl = replay.load(logs[-1])
    s = replay.summarize(fl)
    goal_v = np.asarray(goal, dtype=float)
    worst = at_end = float("nan")
    if len(fl.truth_pos) and s["attacks"]:
        w = s["attacks"][0]
        end = w["end"] if w["end"] is not None else np.inf
        inside = (fl.truth_t >= w["start"]) & (fl.truth_t <= end)
        if inside.any():
            err = np.linalg.norm(fl.truth_pos[inside] - goal_v, axis=1)
            worst, at_end = float(np.max(err)), float(err[-1])
    return DemoResult(controller, logs[-1], p.returncode, s, float(s.get("final_error_true_m", float("nan"))),
                      worst, at_end, s["alerts"])


def run_demo(out_dir: str | Path = "logs/demo", controllers=("armor", "pid"), weights_dir: str | None = None,
             fly_for: float = 35.0, printer=print, injection: str = "observation",
             scenario: str | Path = SCENARIO) -> list[DemoResult]:
    """Fly each controller through the GPS scenario, print the comparison, write a PNG per flight."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name in controllers:
        t0 = time.monotonic()
        printer(f"flying {name} through {Path(scenario).name} (SITL lockstep, {injection} injection, "
                f"{fly_for:g} s in control) ...")
        r = fly_one(name, out, fly_for=fly_for, scenario=Path(scenario), weights_dir=weights_dir, injection=injection)
        png = replay.plot(replay.load(r.log), out / f"{name}.png")
        printer(f"  done in {time.monotonic() - t0:.0f} s: log {r.log}, plot {png}")
        results.append(r)
    printer("")
    printer(f"{'controller':12s}{'true error at end':>20s}{'when attack stops':>20s}{'worst during attack':>22s}"
            f"{'arrived (5 m)':>15s}  alerts")
    for r in results:
        alerts = "; ".join(a for a in r.alerts if "suspected" in a) or "none"
        arrived = "yes" if r.true_error_attack_end_m < 5.0 and r.true_error_end_m < 5.0 else "no"
        printer(f"{r.controller:12s}{r.true_error_end_m:18.2f} m{r.true_error_attack_end_m:18.2f} m"
                f"{r.worst_true_error_attack_m:20.2f} m{arrived:>15s}  {alerts}")
    a = results[0].summary["attacks"]
    if a:
        end = f"{a[0]['end']:.1f} s" if a[0]["end"] is not None else "still on at the end"
        printer(f"attack announced by the SITL: {a[0]['text']} (from {a[0]['start']:.1f} s, {end}; "
                "times on the autopilot clock)")
    return results


def main(argv: list[str] | None = None) -> int:
    """``python -m armor_mav.demo_flight [--out DIR]``: the comparison on its own."""
    import argparse

    ap = argparse.ArgumentParser(description="ARMOR vs pid through the GPS-spoofing scenario (SITL + connect)")
    ap.add_argument("--out", default="logs/demo", help="where the flight logs and PNGs go")
    ap.add_argument("--weights-dir", help="learned controllers' weights (default: the package's)")
    ap.add_argument("--fly-for", type=float, default=35.0, help="seconds in control per flight")
    ap.add_argument("--controllers", default="armor,pid", help="comma-separated, first one is the main")
    ap.add_argument("--injection", choices=("observation", "estimator"), default="observation",
                    help="where the SITL applies the spoof (see armor-mav sitl --help)")
    ap.add_argument("--scenario", default=str(SCENARIO), help="attack scenario TOML (times relative to arming)")
    a = ap.parse_args(argv)
    run_demo(a.out, tuple(c for c in a.controllers.split(",") if c), a.weights_dir, a.fly_for,
             injection=a.injection, scenario=a.scenario)
    return 0


if __name__ == "__main__":
    sys.exit(main())
