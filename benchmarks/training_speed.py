"""Training throughput against the bare env, measured in the same run.

    .venv/bin/python benchmarks/training_speed.py [--steps 8192]

(a) the env alone, flown by the plain autopilot action (no learning) - the reference;
(b) stage I PPO (teacher VAE + policy, joint loss) with DummyVecEnv(2);
(c) the same with SubprocVecEnv(2).
Prints env steps/s of each and the ratio to (a).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def bare_env(steps: int) -> float:
    from armor_mav.observation import action_towards
    from training.common import make_env
    from training.config import load_config

    env = make_env(load_config("teacher").env)
    obs, _ = env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(action_towards(obs))
        if term or trunc:
            obs, _ = env.reset()
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def ppo(steps: int, kind: str) -> float:
    from dataclasses import replace

    from training.config import CheckpointConfig, load_config
    from training.ppo_stage import train_ppo

    cfg = load_config("teacher")
    cfg = replace(cfg, vec=replace(cfg.vec, kind=kind), checkpoint=CheckpointConfig(every=0))
    with tempfile.TemporaryDirectory() as d:
        _, _, wall = train_ppo(cfg, Path(d), teacher=True, timesteps=steps, desc=f"ppo {kind}")
    return steps / wall


def main() -> None:
    import torch

    torch.set_num_threads(1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=8192)
    a = ap.parse_args()
    ref = bare_env(a.steps)
    print(f"bare env (autopilot action):      {ref:8.0f} steps/s  1.00x")
    for kind in ("dummy", "subproc"):
        r = ppo(a.steps, kind)
        print(f"stage I PPO, {kind:8s} 2 envs:   {r:8.0f} steps/s  {r / ref:.2f}x of the bare env")


if __name__ == "__main__":
    main()
