"""Env steps/s of the whole pipeline against a bare PyBullet loop measured in the same run.

    .venv/bin/python benchmarks/env_speed.py [--seconds 4] [--attacks none,gps,gyro@observation]

(a) bare PyBullet: one rigid body in DIRECT mode, applyExternalForce + stepSimulation at
    240 Hz, 8 physics steps per "env step" - the floor any PyBullet simulator pays;
(b) ``gymnasium.make("armor/GoalReach-v0", attack=...)`` - physics, sensors, attacks,
    estimator, autopilot, observation and reward - at 30 Hz control (8 physics steps
    per env step), random actions and the plain "head for the goal" action, resets
    included. An attack setting is a family, ``a+b``, ``none`` or ``sampled`` (the env's
    default mix), optionally ``@observation`` for the paper's injection (the autopilot
    flies on a clean second estimator; training uses it) instead of ``@estimator``.

Each row times (a) and (b) in alternating windows, ``--repeats`` of each, and keeps the
best window of each (the machine is shared: the best window is the least disturbed one),
so their ratio compares like with like. Rates are wall-clock env steps/s; beside them,
steps per second of this process's CPU time, less sensitive to other processes.
The gym-pybullet-drones HoverAviary figure is QUOTED (``HOVER_AVIARY_PID_QUOTED``), not
measured here.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

PHYSICS_PER_STEP = 8  # 240 Hz physics, 30 Hz control
# QUOTED, not measured in this run: gym-pybullet-drones HoverAviary, PID actions,
# PYB physics, 240/30 Hz, resets included, measured once on a 2-vCPU Xeon.
HOVER_AVIARY_PID_QUOTED = 1530.0
TARGET_FACTOR = 3.0


class _Clock:
    """Wall-clock and process-CPU time of one timed window."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def rates(self, n: int) -> tuple[float, float]:
        return n / (time.perf_counter() - self.wall), n / (time.process_time() - self.cpu)


def bare_pybullet(seconds: float) -> tuple[float, float]:
    """Env steps/s (wall, CPU) of a bare loop: 8 x (applyExternalForce + stepSimulation)."""
    from simulator.airframe import GRAVITY
    from simulator.quiet_pybullet import pybullet as p

    c = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setTimeStep(1.0 / 240.0, physicsClientId=c)
        p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
        shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.3, height=0.12, physicsClientId=c)
        body = p.createMultiBody(2.0, shape, basePosition=[0, 0, 5], physicsClientId=c)
        hover = [0.0, 0.0, 2.0 * GRAVITY]
        n = 0
        clock = _Clock()
        deadline = clock.wall + seconds
        while True:
            for _ in range(PHYSICS_PER_STEP):
                p.applyExternalForce(body, -1, hover, (0.0, 0.0, 0.0), p.LINK_FRAME, physicsClientId=c)
                p.stepSimulation(physicsClientId=c)
            n += 1
            if n % 2400 == 0:  # an "episode" of 80 s, like the env's
                p.resetBasePositionAndOrientation(body, [0, 0, 5], [0, 0, 0, 1], physicsClientId=c)
            if n % 64 == 0 and time.perf_counter() >= deadline:
                break
        return clock.rates(n)
    finally:
        p.disconnect(c)


def whole_env(attack: str | list[str] | None, injection: str, policy: str, seconds: float,
              seed: int = 0) -> tuple[float, float]:
    """Env steps/s (wall, CPU) of armor/GoalReach-v0, resets included."""
    import gymnasium as gym

    import training  # noqa: F401  (registers the env)
    from armor_mav.observation import action_towards

    env = gym.make("armor/GoalReach-v0", attack=attack, injection=injection)
    try:
        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        n = 0
        clock = _Clock()
        deadline = clock.wall + seconds
        while True:
            if policy == "random":
                a = rng.uniform(-1.0, 1.0, 3).astype(np.float32)
            else:
                a = action_towards(obs).astype(np.float32)
            obs, _, term, trunc, _ = env.step(a)
            n += 1
            if term or trunc:
                obs, _ = env.reset()
            if n % 32 == 0 and time.perf_counter() >= deadline:
                break
        return clock.rates(n)
    finally:
        env.close()


def _setting(text: str) -> tuple[str | list[str] | None, str]:
    """``family[+family][@injection]`` -> (env attack argument, injection)."""
    attack, _, injection = text.partition("@")
    injection = injection or "estimator"
    if injection not in ("estimator", "observation"):
        raise ValueError(f"unknown injection {injection!r} in {text!r} (use @estimator or @observation)")
    if attack == "sampled":
        return None, injection
    return (attack.split("+") if "+" in attack else attack), injection


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="length of each timed window")
    ap.add_argument("--repeats", type=int, default=2, help="timed windows per figure (best is kept)")
    ap.add_argument("--attacks", default="none,gps,gyro,mag+flow,sampled,none@observation,gyro@observation",
                    help="comma-separated settings: family, a+b, 'none' or 'sampled', optionally @observation")
    ap.add_argument("--policies", default="random,towards", help="random and/or towards (head for the goal)")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.repeats < 1:
        print("error: --seconds must be > 0 and --repeats >= 1", file=sys.stderr)
        return 2
    policies, attacks = args.policies.split(","), args.attacks.split(",")
    bad = [x for x in policies if x not in ("random", "towards")]
    if bad:
        print(f"error: unknown policy {bad[0]!r} (use random, towards)", file=sys.stderr)
        return 2
    from training.env import parse_attack

    try:
        for attack in attacks:
            parse_attack(_setting(attack)[0])
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass

    from tqdm import tqdm

    def best(runs: list[tuple[float, float]]) -> tuple[float, float]:
        return max(r[0] for r in runs), max(r[1] for r in runs)

    target = TARGET_FACTOR * HOVER_AVIARY_PID_QUOTED
    print(f"HoverAviary PID 240/30 Hz (QUOTED, not measured here): "
          f"{HOVER_AVIARY_PID_QUOTED:.0f} steps/s; target {TARGET_FACTOR:g}x = {target:.0f} steps/s")
    print("bare = 8 x (applyExternalForce + stepSimulation) per env step, measured beside each row")
    print(f"{'attack':>18} {'policy':>8} {'steps/s':>8} {'bare':>7} {'env/bare':>9} {'vs quoted':>10} "
          f"{'per CPU-s':>10}")
    rows = [(a, p) for a in attacks for p in policies]
    worst = worst_cpu = float("inf")
    bare_all = 0.0
    # progress goes to stderr and advances only between timed windows
    with tqdm(total=len(rows) * args.repeats, desc="windows", unit="win", leave=False) as bar:
        for attack, policy in rows:
            env_runs, bare_runs = [], []
            for k in range(args.repeats):
                bare_runs.append(bare_pybullet(args.seconds / 2))
                env_runs.append(whole_env(*_setting(attack), policy, args.seconds, seed=k))
                bar.update()
            (rate, cpu), (bare, _) = best(env_runs), best(bare_runs)
            worst, worst_cpu, bare_all = min(worst, rate), min(worst_cpu, cpu), max(bare_all, bare)
            tqdm.write(f"{attack:>18} {policy:>8} {rate:8.0f} {bare:7.0f} {rate / bare:9.3f} "
                       f"{rate / HOVER_AVIARY_PID_QUOTED:9.2f}x {cpu:10.0f}")
    print(f"bare PyBullet loop, best window: {bare_all:.0f} env steps/s ({bare_all * PHYSICS_PER_STEP:.0f} "
          f"physics steps/s)")
    print(f"slowest setting: {worst:.0f} env steps/s ({worst_cpu:.0f} per CPU-second) = "
          f"{worst / HOVER_AVIARY_PID_QUOTED:.2f}x the quoted HoverAviary figure "
          f"({'meets' if worst >= target else 'below'} the {target:.0f} target)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
