"""The GPS-spoofing demonstration: ARMOR and the plain PID flying the same attacked mission.

For each controller: start ``armor-mav sitl`` (lockstep, ground truth on the companion link), fly it with
``armor-mav connect`` (take off, fly to the goal behind a lookahead carrot, stop after a fixed time in
control), both through :mod:`armor_mav.launcher`, then read the flight log back. Both runs use the same
seed and attack, so the only difference is the controller.

The default is the realistic case: the spoof acts on the autopilot's own estimator (``estimator``
injection, what a real GPS spoofer does to PX4), the goal is about 54 m away, and a scripted ground
station (:mod:`armor_mav.ground_station`) starts the spoof mid-leg with MAV_CMD_INJECT_FAILURE and ends it
later, so the flight goes on past the attack's end. With a ``scenario`` file the SITL plays that scenario
instead (times from arming). Everything a user would run by hand, as subprocesses over real UDP; the logs,
a replay PNG per flight and one figure comparing the controllers on the attack (``comparison.png``) stay in
``out_dir``.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from armor_mav import replay, replay_plot
from armor_mav.ground_station import SpoofingGroundStation, SpoofPlan
from armor_mav.launcher import SitlProcess, run_connect

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "simulator" / "scenarios" / "gps_drift.toml"
GOAL = (50.0, 20.0, -6.0)  # about 54 m from the take-off point
CARROT_M = 15.0  # lookahead: the learned controllers were trained on goals 5-20 m away
FLY_FOR_S = 60.0
GCS_PLAN = SpoofPlan(start_after_s=6.0, stop_after_s=30.0)  # the ground station's spoof, after OFFBOARD
COMPARISON_PNG = "comparison.png"


@dataclass
class DemoResult:
    controller: str
    log: Path
    exit_code: int
    summary: dict
    true_error_end_m: float
    true_error_attack_end_m: float  # when the attack stops (the end of the flight if it is still on)
    worst_true_error_after_m: float  # the worst true error after the attack stopped (nan if it never did)
    alerts: list[str]


def fly_demo_flight(controller: str, out_dir: Path, goal=GOAL, takeoff: float = 5.0, fly_for: float = FLY_FOR_S,
                    scenario: Path | None = None, seed: int = 1, weights_dir: str | None = None, quiet: bool = True,
                    timeout: float = 300.0, injection: str = "estimator", carrot_m: float | None = CARROT_M,
                    gcs_plan: SpoofPlan = GCS_PLAN) -> DemoResult:
    """One SITL + connect flight of ``controller``; returns what the flight log says. The attack: ``scenario``
    played by the SITL, or (None) the ground station's ``gcs_plan``."""
    extra = ("--carrot", f"{carrot_m:g}") if carrot_m else ()
    with SitlProcess(lockstep=True, scenario=scenario, seed=seed, injection=injection, truth_on_companion=True,
                     quiet=True, gcs_link=scenario is None) as sitl:
        gcs = SpoofingGroundStation(sitl.gcs_remote, gcs_plan) if scenario is None else contextlib.nullcontext()
        with gcs:
            run = run_connect(sitl, controller, goal=goal, takeoff=takeoff, fly_for=fly_for,
                              log_dir=Path(out_dir) / controller, weights_dir=weights_dir, quiet=quiet,
                              timeout_s=timeout, extra_args=extra)
    log = run.flight_log()
    fl = replay.load(log)
    s = replay.summarize(fl)
    goal_v = np.asarray(goal, dtype=float)
    worst_after = at_end = float("nan")
    if len(fl.truth_pos) and s["attacks"]:
        w = s["attacks"][0]
        end = w["end"] if w["end"] is not None else np.inf
        err = np.linalg.norm(fl.truth_pos - goal_v, axis=1)
        inside = (fl.truth_t >= w["start"]) & (fl.truth_t <= end)
        after = fl.truth_t > end
        if inside.any():
            at_end = float(err[inside][-1])
        if after.any():
            worst_after = float(np.max(err[after]))
    return DemoResult(controller, log, run.returncode, s, float(s.get("final_error_true_m", float("nan"))),
                      at_end, worst_after, s["alerts"])


def run_demo(out_dir: str | Path = "logs/demo", controllers=("armor-ekf", "armor", "pid-ekf", "pid"),
             weights_dir: str | None = None,
             fly_for: float = FLY_FOR_S, printer=print, injection: str = "estimator",
             scenario: str | Path | None = None, goal=GOAL) -> list[DemoResult]:
    """Fly each controller through the same attack, print the comparison, write a PNG per flight and
    :data:`COMPARISON_PNG` (true distance to goal per controller)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name in controllers:
        t0 = time.monotonic()
        attack = Path(scenario).name if scenario else (
            f"a ground station's MAV_CMD_INJECT_FAILURE (GPS) {GCS_PLAN.start_after_s:g}-{GCS_PLAN.stop_after_s:g} s "
            "after OFFBOARD")
        printer(f"flying {name} to {','.join(f'{v:g}' for v in goal)} through {attack} (SITL lockstep, {injection} "
                f"injection, {fly_for:g} s in control) ...")
        r = fly_demo_flight(name, out, goal=goal, fly_for=fly_for, scenario=Path(scenario) if scenario else None,
                            weights_dir=weights_dir, injection=injection)
        png = replay_plot.plot(replay.load(r.log), out / f"{name}.png")
        printer(f"  done in {time.monotonic() - t0:.0f} s: log {r.log}, plot {png}")
        results.append(r)
    printer("")
    printer("true distance to the goal:")
    printer(f"{'controller':12s}{'when attack stops':>20s}{'worst after it':>17s}{'at the end':>13s}"
            f"{'arrived (5 m)':>15s}  alerts")
    for r in results:
        raised = [a for a in r.alerts if "suspected" in a]
        alerts = f"{raised[0]} (x{len(raised)})" if raised else "none"
        arrived = "yes" if r.true_error_attack_end_m < 5.0 and r.true_error_end_m < 5.0 else "no"
        printer(f"{r.controller:12s}{r.true_error_attack_end_m:18.2f} m{r.worst_true_error_after_m:15.2f} m"
                f"{r.true_error_end_m:11.2f} m{arrived:>15s}  {alerts}")
    what = Path(scenario).name if scenario else "the ground station's GPS failure injection"
    png = replay_plot.compare([replay.load(r.log) for r in results], out / COMPARISON_PNG,
                              f"{', '.join(r.controller for r in results)} on the same attack "
                              f"({what}, {injection} injection)")
    printer(f"comparison plot {png}")
    a = results[0].summary["attacks"]
    if a:
        end = f"{a[0]['end']:.1f} s" if a[0]["end"] is not None else "still on at the end"
        printer(f"attack announced by the SITL: {a[0]['text']} (from {a[0]['start']:.1f} s, {end}; "
                "times on the autopilot clock)")
    return results
