"""Shared pieces of every training stage: env construction, observation wrappers, curves, records."""

from __future__ import annotations

import csv
import json
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

from armor_mav import observation as oc
from training.config import EnvConfig, env_config

REPO = Path(__file__).resolve().parent.parent
RUNS_DIR = REPO / "runs"


def git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "training", "armor_mav"], cwd=REPO,
                               capture_output=True, text=True).stdout.strip()
        return rev.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def make_env(env: EnvConfig | dict, wrapper=None) -> gym.Env:
    """``armor/GoalReach-v0`` from a config's [env] section (or a dict of the same keyword arguments)."""
    import training.env  # noqa: F401  (registers armor/GoalReach-v0)

    made = gym.make("armor/GoalReach-v0", disable_env_checker=True, **env_config(env).kwargs())
    return wrapper(made) if wrapper is not None else made


class TeacherObs(gym.ObservationWrapper):
    """Observation [O_t, X_t, attack label] (raw units) so SB3 batches can carry the privileged part."""

    DIM = oc.OBS_DIM + oc.PRIV_DIM + len(oc.ATTACK_CLASSES)

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.DIM,), np.float32)
        self._info: dict = {}

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return self._cat(obs, info), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return self._cat(obs, info), r, term, trunc, info

    @staticmethod
    def _cat(obs, info) -> np.ndarray:
        return np.concatenate([obs, info["privileged"], info["attack_label"]]).astype(np.float32)

    def observation(self, observation):  # required by the base class; reset/step do the work
        return observation


class ScaledObs(gym.ObservationWrapper):
    """Raw O_t scaled by ``OBS_SCALE`` (the baselines' input)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (oc.OBS_DIM,), np.float32)

    def observation(self, observation):
        return (np.asarray(observation, np.float32) / oc.OBS_SCALE).astype(np.float32)


@dataclass
class Curve:
    """Episode rewards against timesteps, written as CSV as they arrive."""

    path: Path
    rows: list[tuple[int, float, int, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self.path.exists():
            self.path.write_text("timesteps,episode_reward,episode_length,attack\n")
        else:
            with self.path.open() as f:
                for r in list(csv.reader(f))[1:]:
                    self.rows.append((int(r[0]), float(r[1]), int(r[2]), r[3]))

    def add(self, timesteps: int, reward: float, length: int, attack: str) -> None:
        self.rows.append((timesteps, reward, length, attack))
        with self.path.open("a") as f:
            f.write(f"{timesteps},{reward:.3f},{length},{attack}\n")

    def recent_mean(self, n: int = 20) -> float:
        return float(np.mean([r[1] for r in self.rows[-n:]])) if self.rows else float("nan")


def plot_curve(csv_path: Path, png_path: Path, title: str) -> None:
    """PNG of episode reward against timesteps (raw points and a running mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, r = read_curve(csv_path)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if len(t):
        ax.plot(t, r, ".", alpha=0.25, ms=3)
        ax.plot(t, running_mean(r, 20), lw=2)
    ax.set_xlabel("timesteps")
    ax.set_ylabel("episode reward")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def read_curve(csv_path: Path, attacked: bool | None = None, per_step: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps, episode reward) from a curve CSV; ``per_step`` divides each reward by the episode's length
    (runs with different episode lengths, such as stage I's 45 s and stage II's 80 s, then compare)."""
    t, r = [], []
    with Path(csv_path).open() as f:
        for row in list(csv.reader(f))[1:]:
            if attacked is not None and (row[3] != "none") != attacked:
                continue
            t.append(int(row[0]))
            r.append(float(row[1]) / max(int(row[2]), 1) if per_step else float(row[1]))
    return np.array(t), np.array(r)


def running_mean(x: np.ndarray, n: int) -> np.ndarray:
    if len(x) == 0:
        return x
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    out = np.empty(len(x))
    for i in range(len(x)):
        lo = max(0, i + 1 - n)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


class Timer:
    def __init__(self) -> None:
        self.t0 = time.time()

    @property
    def elapsed(self) -> float:
        return time.time() - self.t0


def write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")


def episode_attack_name(env: gym.Env) -> str:
    """Families of the attacks scheduled in the current episode ('none' if none)."""
    sched = getattr(env.unwrapped, "schedule", None)
    specs = getattr(sched, "specs", []) if sched is not None else []
    return "+".join(s.family for s in specs) or "none"


class AttackTag(gym.Wrapper):
    """Adds ``info["episode_attack"]`` (the episode's scheduled attack families) to every step."""

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self._tag = episode_attack_name(self.env)
        info["episode_attack"] = self._tag
        return obs, info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        info["episode_attack"] = self._tag
        return obs, r, term, trunc, info
