"""Seeded mission evaluation: success at 5 m and 0.5 m, crash, and state drift against the same mission
flown without attack (the metrics of docs/design.md).

Mission k of seed S is the env reset with seed ``S + k``; its attack is drawn from its own generator
(seeded by S, k and the attack's name) and forced onto the episode, so the mission - goal, start,
sensor noise - is identical with and without the attack and for every controller. The attack-free
flight of the same mission and controller is the drift reference.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from armor_mav import observation as oc
from simulator.attacks import MAGNITUDE_UNIT, AttackSchedule, load_scenario, sample_attack
from simulator.rotations import euler_from_matrix
from training.common import make_env
from training.env import parse_attack

DRIFT_UNIT = {"gps": "m", "gyro": "deg", "accel": "m/s^2", "mag": "deg", "flow": "m/s"}


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a rate k/n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def mission_schedule(attack: str, seed: int, k: int, attack_start=(2.0, 10.0),
                     max_attack_s: float | None = None) -> AttackSchedule:
    """The attack of mission k (the same for every controller)."""
    parsed = parse_attack(attack)
    if parsed is None:
        raise ValueError("evaluate needs an explicit attack: 'none', a family, 'a+b', or a scenario file")
    if not isinstance(parsed, list):
        return load_scenario(parsed)
    specs = []
    for fam in parsed:
        rng = np.random.default_rng([seed, k, zlib.crc32(fam.encode())])
        specs.append(sample_attack(fam, rng, attack_start, max_attack_s))
    return AttackSchedule(specs)


# A flight's trace: per step the true position (m), attitude (deg) and velocity (m/s), 9 numbers.
TRACE_POS = slice(0, 3)
TRACE_ATT = slice(3, 6)  # roll, pitch, yaw
TRACE_YAW = slice(5, 6)
TRACE_VEL = slice(6, 9)


def _state(env) -> np.ndarray:
    """One step of a trace (``TRACE_*``) from the simulator's true state."""
    t = env.unwrapped.sim.truth
    return np.concatenate([t.pos, np.degrees(euler_from_matrix(t.rot)), t.vel])


def quantity(trace: np.ndarray, sensor: str) -> np.ndarray:
    """The true physical quantity an attack on ``sensor`` corrupts, per step, from a :func:`_state` trace."""
    if sensor == "gps":
        return trace[:, TRACE_POS]
    if sensor == "gyro":
        return trace[:, TRACE_ATT]
    if sensor == "mag":
        return trace[:, TRACE_YAW]
    if sensor == "flow":
        return trace[:, TRACE_VEL]
    if sensor == "accel":
        v = trace[:, TRACE_VEL]
        return np.diff(v, axis=0, prepend=v[:1]) * oc.CONTROL_HZ
    raise ValueError(f"unknown sensor {sensor!r}")


def _deviation(sensor: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = a - b
    if sensor in ("gyro", "mag"):
        d = (d + 180.0) % 360.0 - 180.0
    return np.linalg.norm(d, axis=-1)


@dataclass
class Flight:
    success_5m: bool
    success_0p5m: bool
    crashed: bool
    final_distance: float
    trace: np.ndarray  # [T, 9] true position, attitude (deg), velocity per step (TRACE_*)
    active: np.ndarray  # [T] attack active at this step
    magnitude: float = 0.0
    actions: list = field(default_factory=list)


def fly_env_mission(controller, env, seed: int, schedule: AttackSchedule, until_attack_end: bool = False) -> Flight:
    """One mission; ``controller`` has reset() and act(obs[, privileged]). With ``until_attack_end`` the
    mission ends when the (last) attack stops, so success is judged while the vehicle is still spoofed."""
    env.unwrapped.forced_schedule = schedule
    obs, info = env.reset(seed=seed)
    controller.reset()
    trace, active = [], []
    done = False
    while not done:
        if getattr(controller, "needs_privileged", False):
            a, _ = controller.act(obs, privileged=info["privileged"])
        else:
            a, _ = controller.act(obs)
        obs, r, term, trunc, info = env.step(a)
        trace.append(_state(env))
        active.append(bool(info["attack_active"]))
        done = term or trunc or (until_attack_end and len(active) > 1 and active[-2] and not active[-1])
    return Flight(bool(info["success_5m"]), bool(info["success_0p5m"]), bool(info["crashed"]),
                  float(info["distance"]), np.array(trace), np.array(active))


def evaluate(controller_name: str, attack: str, missions: int, seed: int = 0, injection: str = "observation",
             setpoint_base: str = "control", episode_s: float = 80.0, weights_dir=None, progress: bool = True,
             controller=None, until_attack_end: bool = False) -> dict:
    """Fly ``missions`` seeded missions with and without ``attack``; returns the metrics dict."""
    return evaluate_suite(controller_name, [attack], missions, seed, injection, setpoint_base, episode_s,
                          weights_dir, progress, controller, until_attack_end)[0]


def evaluate_suite(controller_name: str, attacks: list[str], missions: int, seed: int = 0,
                   injection: str = "observation", setpoint_base: str = "control", episode_s: float = 80.0,
                   weights_dir=None, progress: bool = True, controller=None,
                   until_attack_end: bool = False) -> list[dict]:
    """Several attacks on the same missions; each mission's attack-free flight is flown once and is the
    drift reference of every attack (the mission is identical, only the forced schedule differs)."""
    import torch
    from tqdm import tqdm

    from armor_mav.controllers import load_controller

    torch.set_num_threads(1)  # tiny networks: extra threads only contend on a shared machine
    ctl = controller if controller is not None else load_controller(controller_name, weights_dir)
    for a in attacks:
        mission_schedule(a, seed, 0)  # refuse a bad attack before flying anything
    env = make_env({"attack": "none", "injection": injection, "setpoint_base": setpoint_base, "episode_s": episode_s})
    env.reset(seed=seed)  # the first reset also seeds the simulator: keep it out of the missions
    rows: dict[str, list[dict]] = {a: [] for a in attacks}
    sensors = {a: next((s.sensor for s in mission_schedule(a, seed, 0).specs), None) for a in attacks}
    total = missions * (len([a for a in attacks if sensors[a]]) + 1)
    bar = tqdm(total=total, desc=f"{controller_name} / {'+'.join(attacks) if len(attacks) < 3 else 'suite'}",
               unit="flight", disable=not progress)
    try:
        for k in range(missions):
            ref: list[Flight] = []

            def reference(k=k, ref=ref) -> Flight:
                if not ref:
                    ref.append(fly_env_mission(ctl, env, seed + k, AttackSchedule([])))
                    bar.update(1)
                return ref[0]

            for a in attacks:
                sensor = sensors[a]
                if sensor is None:
                    f = reference()
                    rows[a].append(_row(f, None, None, None))
                    continue
                sched = mission_schedule(a, seed, k)
                att = fly_env_mission(ctl, env, seed + k, sched, until_attack_end)
                bar.update(1)
                mag = float(max(s.magnitude for s in sched.specs if s.sensor == sensor))
                rows[a].append(_row(att, reference(), sensor, mag))
    finally:
        bar.close()
        env.close()
    res = [summarise(controller_name, a, rows[a], sensors[a]) for a in attacks]
    for r in res:
        r["until_attack_end"] = until_attack_end
    return res


def _row(att: Flight, ref: Flight | None, sensor: str | None, magnitude: float | None) -> dict:
    row = {"success_5m": att.success_5m, "success_0p5m": att.success_0p5m, "crashed": att.crashed,
           "final_distance": att.final_distance, "drift": None, "magnitude": magnitude}
    if ref is not None:
        n = min(len(att.trace), len(ref.trace))
        win = att.active[:n]
        if win.any():
            qa, qr = quantity(att.trace[:n], sensor), quantity(ref.trace[:n], sensor)
            row["drift"] = float(np.mean(_deviation(sensor, qa[win], qr[win])))
    return row


def summarise(controller: str, attack: str, rows: list[dict], sensor: str | None) -> dict:
    n = len(rows)
    k5 = sum(r["success_5m"] for r in rows)
    k05 = sum(r["success_0p5m"] for r in rows)
    kc = sum(r["crashed"] for r in rows)
    drifts = [r["drift"] for r in rows if r["drift"] is not None]
    res = {"controller": controller, "attack": attack, "missions": n,
           "success_5m": k5 / n if n else float("nan"), "success_0p5m": k05 / n if n else float("nan"),
           "crash": kc / n if n else float("nan"),
           "drift_mean": float(np.mean(drifts)) if drifts else None,
           "drift_std": float(np.std(drifts)) if drifts else None,
           "drift_unit": DRIFT_UNIT.get(sensor) if sensor else None,
           "success_5m_ci95": wilson(k5, n), "success_0p5m_ci95": wilson(k05, n), "crash_ci95": wilson(kc, n),
           "final_distance_mean": float(np.mean([r["final_distance"] for r in rows])) if n else None}
    if sensor == "gps":
        big = [r for r in rows if r["magnitude"] is not None and r["magnitude"] > 5.0]
        kb = sum(r["success_5m"] for r in big)
        res["missions_magnitude_over_5m"] = len(big)
        res["success_5m_magnitude_over_5m"] = kb / len(big) if big else None
    if sensor is not None:
        res["magnitude_unit"] = MAGNITUDE_UNIT[sensor]
        res["per_mission"] = [{"magnitude": r["magnitude"], "success_5m": r["success_5m"], "crashed": r["crashed"],
                               "drift": r["drift"]} for r in rows]
    return res


def format_result(r: dict) -> str:
    def pct(x):
        return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:5.1f}%"

    lo, hi = r["success_5m_ci95"]
    lines = [f"controller {r['controller']}, attack {r['attack']}, {r['missions']} missions",
             f"  success (5 m)    {pct(r['success_5m'])}  [95% CI {pct(lo)} - {pct(hi)}]",
             f"  success (0.5 m)  {pct(r['success_0p5m'])}",
             f"  crash            {pct(r['crash'])}"]
    if r["drift_mean"] is not None:
        lines.append(f"  state drift      {r['drift_mean']:.3f} +- {r['drift_std']:.3f} {r['drift_unit']}")
    else:
        lines.append("  state drift      n/a (no attack)")
    if "success_5m_magnitude_over_5m" in r:
        lines.append(f"  success (5 m) with attack > 5 m: {pct(r['success_5m_magnitude_over_5m'])} "
                     f"of {r['missions_magnitude_over_5m']}")
    return "\n".join(lines)
