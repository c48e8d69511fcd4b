"""Fly a controller through seeded episodes of the env and summarise them (training-time checks)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from training.common import make_env
from training.config import EnvConfig

ActFn = Callable[[np.ndarray, dict], np.ndarray]


def run_episodes(act: ActFn, env_cfg: EnvConfig | dict, episodes: int, seed: int,
                 reset: Callable[[], None] | None = None) -> dict:
    """Mean return, success (5 m) and crash rate of ``act(obs, info)`` over ``episodes`` seeded episodes."""
    env = make_env(env_cfg)
    rets, succ, crash = [], [], []
    try:
        for k in range(episodes):
            obs, info = env.reset(seed=seed + k)
            if reset is not None:
                reset()
            total, done = 0.0, False
            while not done:
                obs, r, term, trunc, info = env.step(act(obs, info))
                total += r
                done = term or trunc
            rets.append(total)
            succ.append(bool(info["success_5m"]))
            crash.append(bool(info["crashed"]))
    finally:
        env.close()
    return {"return_mean": float(np.mean(rets)), "success_5m": float(np.mean(succ)),
            "crash": float(np.mean(crash)), "episodes": episodes}


def random_policy(seed: int = 0) -> ActFn:
    rng = np.random.default_rng(seed)
    return lambda obs, info: rng.uniform(-1.0, 1.0, 3)
