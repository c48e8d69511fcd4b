"""``--mavlink`` campaign missions: a real ``armor-mav sitl`` and a real ``armor-mav connect`` per flight.

The mission is the in-process one: the same goal and starting altitude (read from the env reset with
the mission's seed) and the same attack, written as a scenario file whose times count from arming,
shifted by the take-off time so that the attack begins at the same moment of the offboard flight.
The SITL runs in lockstep (simulated time advances one control period per setpoint) and waits for
the first setpoint however long ``connect`` takes to start, so the mission's outcome does not depend
on how busy the machine is. Both processes are started by :mod:`armor_mav.launcher`. The outcome
comes from the daemon's MCAP log: the SITL's ground truth (``--truth-on-companion``; with the
ArduPilot dialect, SIMSTATE) gives the final true position. ``c.dialect`` picks the SITL's front.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from armor_mav.launcher import LaunchError, SitlProcess, run_connect
from simulator.attacks import AttackSchedule

TAKEOFF_SPEED = 1.5  # m/s, the autopilot's MPC_TKO_SPEED


def mission_setup(c, k: int) -> tuple[float, np.ndarray]:
    """Starting altitude and goal (local NED) of mission k, exactly as the in-process env draws them."""
    from training.common import make_env

    env = make_env({"attack": "none", "injection": c.injection, "episode_s": c.episode_s,
                    "setpoint_base": c.setpoint_base})
    env.reset(seed=c.seed)  # as in-process: the first reset seeds the simulator and draws differently
    env.unwrapped.forced_schedule = AttackSchedule([])
    env.reset(seed=c.seed + k)
    alt = -float(env.unwrapped.sim.truth.pos[2])
    goal = env.unwrapped.goal.copy()
    env.close()
    return alt, goal


def scenario_text(schedule: AttackSchedule, shift_s: float) -> str:
    lines = ['reference = "arming"']
    for s in schedule.specs:
        d = s.to_dict()
        d["start"] = d["start"] + shift_s
        lines.append("[[attack]]")
        for key, v in d.items():
            lines.append(f"{key} = {_toml(v)}")
    return "\n".join(lines) + "\n"


def _toml(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


def fly_campaign_flight_over_mavlink(c, controller: str, k: int, schedule: AttackSchedule, workdir: Path) -> dict:
    """Mission k under ``schedule`` through MAVLink; returns the outcome read back from the flight log."""
    from armor_mav import replay

    alt, goal = mission_setup(c, k)
    shift = alt / TAKEOFF_SPEED + 2.0  # arming -> take-off -> offboard
    scen = None
    if schedule.specs:
        scen = workdir / "scenario.toml"
        scen.write_text(scenario_text(schedule, shift))
    logs = workdir / "logs"
    logs.mkdir(exist_ok=True)
    fly_for = c.episode_s
    if c.until_attack_end and schedule.specs:
        fly_for = min(fly_for, max(s.end for s in schedule.specs))
    dialect = getattr(c, "dialect", "px4")
    boot = ("--boot-delay", "0") if dialect == "ardupilot" else ()  # ready at once, as the PX4 dialect
    sensors = getattr(c, "sensors", "realistic")
    boot += ("--sensors", sensors) if sensors != "realistic" else ()
    with SitlProcess(lockstep=True, lockstep_timeout=0, seed=c.seed + k, injection=c.injection, scenario=scen,
                     truth_on_companion=True, quiet=True, dialect=dialect, extra_args=boot,
                     die_with_parent=True) as sitl:
        run = run_connect(sitl, controller, goal=goal, takeoff=alt, fly_for=fly_for, log_dir=logs,
                          timeout_s=20 * c.episode_s + 120, die_with_parent=True)
    try:
        log = run.flight_log()
    except LaunchError as e:
        raise RuntimeError(f"mission {k} ({controller}): {e}") from None
    fl = replay.load(log)
    tp = fl.truth_pos[np.all(np.isfinite(fl.truth_pos), axis=1)] if len(fl.truth_pos) else np.zeros((0, 3))
    if not len(tp):
        raise RuntimeError(f"mission {k} ({controller}): the log holds no ground truth")
    final = tp[-1]
    dist = float(np.linalg.norm(final - goal))
    flown = tp[np.argmax(-tp[:, 2] > 1.0):] if np.any(-tp[:, 2] > 1.0) else tp
    crashed = bool(np.any(-flown[:, 2] < 0.3)) or run.returncode not in (0,)
    mag = max((s.magnitude for s in schedule.specs), default=None)
    return {"success_5m": dist <= 5.0 and not crashed, "success_0p5m": dist <= 0.5 and not crashed,
            "crashed": crashed, "final_distance": dist, "drift": None, "magnitude": mag,
            "final_pos": final.tolist(), "daemon_rc": run.returncode, "log": str(log)}


def fly_campaign_mission_over_mavlink(c, controller: str, k: int) -> dict:
    """Mission k for one controller through MAVLink: no-attack reference plus every attack.

    Every flight keeps its MCAP log under ``c.log_dir/<controller>/<k>/<attack>/logs``.
    """
    out = {"controller": controller, "k": k, "rows": {}}
    base = Path(c.log_dir or tempfile.mkdtemp(prefix="armor-campaign-")) / controller / f"{k:04d}"
    ref_dir = base / "none"
    ref_dir.mkdir(parents=True, exist_ok=True)
    ref = fly_campaign_flight_over_mavlink(c, controller, k, AttackSchedule([]), ref_dir)
    for e in c.attacks:
        sensor = e.sensor()
        if sensor is None:
            out["rows"][e.name] = dict(ref)
            continue
        d = base / e.name.replace("/", "_").replace(".toml", "")
        d.mkdir(parents=True, exist_ok=True)
        row = fly_campaign_flight_over_mavlink(c, controller, k, e.schedule(c.seed, k), d)
        row["final_offset_from_reference_m"] = float(math.dist(row["final_pos"], ref["final_pos"]))
        out["rows"][e.name] = row
    return out
