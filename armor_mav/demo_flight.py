"""The GPS-spoofing demonstration: ARMOR and the plain PID flying the same attacked mission.

For each controller: start ``armor-mav sitl`` (lockstep, the GPS scenario, ground truth on the
companion link), fly it with ``armor-mav connect`` (take off, fly to the goal, stop after a fixed
time in control), both through :mod:`armor_mav.launcher`, then read the flight log back. Both runs
use the same seed and scenario, so the only difference is the controller. By default the SITL
spoofs what the companion reads (``--injection observation``, the setting ARMOR is trained in);
``estimator`` spoofs the autopilot's own estimator as well, as a real GPS spoofer would. Everything
a user would run by hand, as subprocesses over real UDP; the logs, a replay PNG per flight and one
figure comparing the controllers on the attack (``comparison.png``) stay in ``out_dir``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armor_mav import replay, replay_plot
from armor_mav.launcher import SitlProcess, run_connect

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "simulator" / "scenarios" / "gps_drift.toml"
COMPARISON_PNG = "comparison.png"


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


def fly_demo_flight(controller: str, out_dir: Path, goal=(20.0, 0.0, -5.0), takeoff: float = 5.0,
                    fly_for: float = 35.0, scenario: Path = SCENARIO, seed: int = 1, weights_dir: str | None = None,
                    quiet: bool = True, timeout: float = 300.0, injection: str = "observation") -> DemoResult:
    """One SITL + connect flight of ``controller`` through ``scenario``; returns what the flight log says.

    The SITL keeps its default lockstep timeout: it free-runs on the ground while ``connect`` starts,
    as when a user starts both by hand, and the demo's timing (the attack ends as the flight does) is
    set for that; with ``lockstep_timeout=0`` the flight runs on past the attack's end.
    """
    with SitlProcess(lockstep=True, scenario=scenario, seed=seed, injection=injection, truth_on_companion=True,
                     quiet=True) as sitl:
        run = run_connect(sitl, controller, goal=goal, takeoff=takeoff, fly_for=fly_for,
                          log_dir=Path(out_dir) / controller, weights_dir=weights_dir, quiet=quiet, timeout_s=timeout)
    log = run.flight_log()
    fl = replay.load(log)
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
    return DemoResult(controller, log, run.returncode, s, float(s.get("final_error_true_m", float("nan"))),
                      worst, at_end, s["alerts"])


def run_demo(out_dir: str | Path = "logs/demo", controllers=("armor", "pid"), weights_dir: str | None = None,
             fly_for: float = 35.0, printer=print, injection: str = "observation",
             scenario: str | Path = SCENARIO) -> list[DemoResult]:
    """Fly each controller through the GPS scenario, print the comparison, write a PNG per flight and
    :data:`COMPARISON_PNG` (true distance to goal per controller)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name in controllers:
        t0 = time.monotonic()
        printer(f"flying {name} through {Path(scenario).name} (SITL lockstep, {injection} injection, "
                f"{fly_for:g} s in control) ...")
        r = fly_demo_flight(name, out, fly_for=fly_for, scenario=Path(scenario), weights_dir=weights_dir,
                            injection=injection)
        png = replay_plot.plot(replay.load(r.log), out / f"{name}.png")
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
    png = replay_plot.compare([replay.load(r.log) for r in results], out / COMPARISON_PNG,
                              f"{', '.join(r.controller for r in results)} on the same attack "
                              f"({Path(scenario).name}, {injection} injection)")
    printer(f"comparison plot {png}")
    a = results[0].summary["attacks"]
    if a:
        end = f"{a[0]['end']:.1f} s" if a[0]["end"] is not None else "still on at the end"
        printer(f"attack announced by the SITL: {a[0]['text']} (from {a[0]['start']:.1f} s, {end}; "
                "times on the autopilot clock)")
    return results
