"""Seeded mission evaluation: success at 5 m and 0.5 m, crash, and state drift against the same mission
flown without attack (the metrics of docs/design.md).

Mission k of seed S is the env reset with seed ``S + k``; its attack is drawn from its own generator
(seeded by S, k and the attack's name) and forced onto the episode, so the mission - goal, start,
sensor noise - is identical with and without the attack and for every controller. The attack-free
flight of the same mission and controller is the drift reference.

When the attack stops (:func:`after_attack`): the true error (distance from the true position to the
goal) at the step the last attack stops, the worst true error from then to the end of the flight, and the
true error at the end of the flight. They say something only when the flight goes on after the attack
(``fly_on``); a flight that ends at attack end has all three equal.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from armor_mav import observation as oc
from armor_mav.carrot import fly_through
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
                     max_attack_s: float | None = None, ranges: str = "paper") -> AttackSchedule:
    """The attack of mission k (the same for every controller)."""
    parsed = parse_attack(attack)
    if parsed is None:
        raise ValueError("evaluate needs an explicit attack: 'none', a family, 'a+b', or a scenario file")
    if not isinstance(parsed, list):
        return load_scenario(parsed)
    specs = []
    for fam in parsed:
        rng = np.random.default_rng([seed, k, zlib.crc32(fam.encode())])
        specs.append(sample_attack(fam, rng, attack_start, max_attack_s, ranges))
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
    errors: np.ndarray | None = None  # [T] true distance to the (final) goal per step (m)


# The "when the attack stops" metrics of one attacked flight (None where the attack never stopped in flight).
AFTER_ATTACK_KEYS = ("error_at_attack_end", "worst_error_after_attack", "error_at_mission_end")
EXCURSION_LIMIT_M = 1.0  # the worst error after the attack may exceed the error at its end by this much
SETTLED_M = 0.5  # a mission ends "inside" when its final error is at most this


def attack_end_index(active: np.ndarray) -> int | None:
    """The first step after the last attacked step (the step the attack stops), or None if the attack was
    still on at the last step (or never on)."""
    on = np.flatnonzero(active)
    if on.size == 0 or on[-1] + 1 >= len(active):
        return None
    return int(on[-1] + 1)


def after_attack(errors: np.ndarray, active: np.ndarray) -> dict:
    """:data:`AFTER_ATTACK_KEYS` of one flight from its per-step true error and attack flags."""
    i = attack_end_index(active)
    end = float(errors[-1]) if len(errors) else None
    if i is None:
        return {"error_at_attack_end": None, "worst_error_after_attack": None, "error_at_mission_end": end}
    return {"error_at_attack_end": float(errors[i]), "worst_error_after_attack": float(np.max(errors[i:])),
            "error_at_mission_end": end}


def fly_env_mission(controller, env, seed: int, schedule: AttackSchedule, until_attack_end: bool = False,
                    fly_on: bool = False, waypoints: list | None = None) -> Flight:
    """One mission; ``controller`` has reset() and act(obs[, privileged]). With ``until_attack_end`` the
    mission is judged (success, crash, final distance) when the (last) attack stops, so while the vehicle
    is still spoofed; it also ends there unless ``fly_on``, which flies it to the episode's end for the
    after-attack metrics. ``waypoints`` (NED offsets from the mission's goal, flown in order before it):
    each is switched to when the true position is within 5 m of it, with ``controller.goal_moved``."""
    env.unwrapped.forced_schedule = schedule
    env.unwrapped.with_evidence = bool(getattr(controller, "needs_evidence", False))  # E_t only for its readers
    obs, info = env.reset(seed=seed)
    controller.reset()
    legs = []
    if waypoints:
        final = env.unwrapped.goal.copy()
        legs = [final + np.asarray(w, np.float64) for w in waypoints] + [final]
        env.unwrapped.goal = legs.pop(0)
        obs = env.unwrapped._obs()
    fly_through(controller, bool(legs))
    trace, active, errors = [], [], []
    judged = None
    done = False
    while not done:
        if getattr(controller, "needs_privileged", False):
            a, _ = controller.act(obs, privileged=info["privileged"])
        elif getattr(controller, "needs_evidence", False):
            a, _ = controller.act(obs, evidence=info["evidence"])
        else:
            a, _ = controller.act(obs)
        obs, r, term, trunc, info = env.step(a)
        trace.append(_state(env))
        active.append(bool(info["attack_active"]))
        if legs and info["distance"] <= 5.0:
            old = env.unwrapped.goal.copy()
            env.unwrapped.goal = legs.pop(0)
            controller.goal_moved(old - env.unwrapped.goal)
            fly_through(controller, bool(legs))
            obs = env.unwrapped._obs()
        if waypoints:  # judged against the final goal: an unfinished mission has not succeeded
            info = {**info, **_distance_info(env, info["crashed"], legs[-1] if legs else env.unwrapped.goal)}
        errors.append(float(np.linalg.norm(trace[-1][TRACE_POS] - (legs[-1] if legs else env.unwrapped.goal))))
        stopped = until_attack_end and len(active) > 1 and active[-2] and not active[-1]
        if stopped and judged is None:
            judged = info
        done = term or trunc or (stopped and not fly_on)
    j = judged if judged is not None else info
    return Flight(bool(j["success_5m"]), bool(j["success_0p5m"]), bool(j["crashed"]),
                  float(j["distance"]), np.array(trace), np.array(active), errors=np.array(errors))


def _distance_info(env, crashed: bool, goal: np.ndarray) -> dict:
    """The distance fields of the env's info, measured to ``goal``."""
    d = float(np.linalg.norm(env.unwrapped.sim.truth.pos - goal))
    return {"distance": d, "success_5m": d <= 5.0 and not crashed, "success_0p5m": d <= 0.5 and not crashed}


def evaluate(controller_name: str, attack: str, missions: int, seed: int = 0, injection: str = "observation",
             setpoint_base: str = "control", episode_s: float = 80.0, weights_dir=None, progress: bool = True,
             controller=None, until_attack_end: bool = False, **distances) -> dict:
    """Fly ``missions`` seeded missions with and without ``attack``; returns the metrics dict.
    ``distances``: ``fly_on``, ``goal_distance``, ``carrot_m``, ``ranges`` as :func:`evaluate_suite`."""
    return evaluate_suite(controller_name, [attack], missions, seed, injection, setpoint_base, episode_s,
                          weights_dir, progress, controller, until_attack_end, **distances)[0]


def with_carrot(controller, carrot_m: float | None, carrot_step_m: float = 5.0):
    """``controller`` behind a lookahead carrot of ``carrot_m`` metres (:mod:`armor_mav.carrot`); as is for None."""
    if not carrot_m:
        return controller
    from armor_mav.carrot import Carrot

    return Carrot(controller, carrot_m, carrot_step_m)


def env_settings(injection: str, setpoint_base: str, episode_s: float, goal_distance=None) -> dict:
    """The env keyword arguments of an evaluation (``goal_distance`` only when it is not the env's default)."""
    kw = {"attack": "none", "injection": injection, "setpoint_base": setpoint_base, "episode_s": episode_s}
    if goal_distance is not None:
        kw["goal_distance"] = tuple(float(x) for x in goal_distance)
    return kw


def evaluate_suite(controller_name: str, attacks: list[str], missions: int, seed: int = 0,
                   injection: str = "observation", setpoint_base: str = "control", episode_s: float = 80.0,
                   weights_dir=None, progress: bool = True, controller=None,
                   until_attack_end: bool = False, fly_on: bool = False, goal_distance=None,
                   carrot_m: float | None = None, carrot_step_m: float = 5.0, ranges: str = "paper") -> list[dict]:
    """Several attacks on the same missions; each mission's attack-free flight is flown once and is the
    drift reference of every attack (the mission is identical, only the forced schedule differs).
    ``fly_on``: attacked missions fly to the episode's end after the attack (see :func:`fly_env_mission`);
    ``goal_distance`` (m, a range) overrides the env's; ``carrot_m`` flies behind a lookahead carrot;
    ``ranges = "extended"`` draws attack magnitudes from the extended research table."""
    import torch
    from tqdm import tqdm

    from armor_mav.controllers import load_controller

    torch.set_num_threads(1)  # tiny networks: extra threads only contend on a shared machine
    ctl = controller if controller is not None else load_controller(controller_name, weights_dir)
    ctl = with_carrot(ctl, carrot_m, carrot_step_m)
    for a in attacks:
        mission_schedule(a, seed, 0, ranges=ranges)  # refuse a bad attack before flying anything
    env = make_env(env_settings(injection, setpoint_base, episode_s, goal_distance))
    env.reset(seed=seed)  # the first reset also seeds the simulator: keep it out of the missions
    rows: dict[str, list[dict]] = {a: [] for a in attacks}
    sensors = {a: next((s.sensor for s in mission_schedule(a, seed, 0, ranges=ranges).specs), None) for a in attacks}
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
                sched = mission_schedule(a, seed, k, ranges=ranges)
                att = fly_env_mission(ctl, env, seed + k, sched, until_attack_end, fly_on)
                bar.update(1)
                mag = float(max(s.magnitude for s in sched.specs if s.sensor == sensor))
                rows[a].append(_row(att, reference(), sensor, mag))
    finally:
        bar.close()
        env.close()
    res = [summarise(controller_name, a, rows[a], sensors[a]) for a in attacks]
    for r in res:
        r["until_attack_end"] = until_attack_end
        if fly_on:
            r["fly_on"] = True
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
        if att.errors is not None:
            row.update(after_attack(att.errors, att.active))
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
        res.update(summarise_after_attack(rows))
    return res


def summarise_after_attack(rows: list[dict]) -> dict:
    """Means of :data:`AFTER_ATTACK_KEYS` over the missions whose attack stopped in flight, the excursion
    (worst error after the attack minus the error when it stopped), and how many missions kept within
    ``EXCURSION_LIMIT_M`` of that and ended within ``SETTLED_M``."""
    ended = [r for r in rows if r.get("error_at_attack_end") is not None]
    if not ended:
        return {"missions_attack_ended": 0}
    exc = [r["worst_error_after_attack"] - r["error_at_attack_end"] for r in ended]
    out = {"missions_attack_ended": len(ended)}
    for k in AFTER_ATTACK_KEYS:
        out[f"{k}_mean"] = float(np.mean([r[k] for r in ended]))
    out["excursion_mean"] = float(np.mean(exc))
    out["excursion_max"] = float(np.max(exc))
    out["no_excursion"] = sum(e <= EXCURSION_LIMIT_M for e in exc) / len(ended)
    out["mission_end_0p5m"] = sum(r["error_at_mission_end"] <= SETTLED_M for r in ended) / len(ended)
    out["per_mission_after_attack"] = [{k: r[k] for k in AFTER_ATTACK_KEYS} for r in rows]
    return out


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
    if r.get("fly_on") and r.get("missions_attack_ended"):
        lines.append(f"  after the attack ({r['missions_attack_ended']} missions whose attack stopped): error at "
                     f"attack end {r['error_at_attack_end_mean']:.2f} m, "
                     f"worst after {r['worst_error_after_attack_mean']:.2f} m, "
                     f"at mission end {r['error_at_mission_end_mean']:.2f} m; excursion <= {EXCURSION_LIMIT_M:g} m in "
                     f"{pct(r['no_excursion'])}, ended <= {SETTLED_M:g} m in {pct(r['mission_end_0p5m'])}")
    return "\n".join(lines)
