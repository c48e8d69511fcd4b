"""RARL baseline: a PPO protagonist on raw O_t alternating with an attack-choosing adversary.

The adversary is episodic (SpecGuard-style; see docs/design.md): at each reset it picks the attacked
sensor and the attack's magnitude and duration (squashed into the attack table's ranges); the other
shape parameters are drawn at random by ``simulator.attacks.sample_attack``. Its reward is minus the
protagonist's episode return (zero-sum). Phases alternate: the protagonist trains with PPO for
``timesteps / iterations`` steps against the frozen adversary, then the adversary takes policy-gradient
steps on the episodes of that phase, with the protagonist frozen. At test time the adversary is gone.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from armor_mav.observation import SENSORS
from simulator.attacks import MAGNITUDE_RANGE, MAX_DURATION, AttackSchedule, sample_attack
from training.common import Curve, plot_curve
from training.config import RarlConfig
from training.ppo_stage import export, final_metrics, train_ppo

FAMILIES = SENSORS  # the adversary attacks one sensor per episode, with that sensor's basic attack family


class Adversary(torch.nn.Module):
    """Categorical over attacked sensor x Gaussian over (magnitude, duration) pre-squash values."""

    def __init__(self, lr: float, ent_coef: float, seed: int) -> None:
        super().__init__()
        self.logits = torch.nn.Parameter(torch.zeros(len(FAMILIES)))
        self.mean = torch.nn.Parameter(torch.zeros(len(FAMILIES), 2))
        self.log_std = torch.nn.Parameter(torch.zeros(2))
        self.opt = torch.optim.Adam(self.parameters(), lr=lr)
        self.ent_coef = ent_coef
        self.rng = np.random.default_rng(seed)
        self.buffer: list[tuple[int, np.ndarray, float]] = []

    def choose(self) -> tuple[int, np.ndarray]:
        """A draw: (index of the attacked sensor in FAMILIES, pre-squash (magnitude, duration))."""
        with torch.no_grad():
            family = int(torch.distributions.Categorical(logits=self.logits).sample())
            raw = (self.mean[family] + torch.exp(self.log_std) * torch.randn(2)).numpy()
        return family, raw

    def schedule(self, family: int, raw: np.ndarray, start: tuple[float, float],
                 max_s: float | None) -> AttackSchedule:
        """The attack of a draw: magnitude and duration squashed into the attack table's ranges."""
        fam = FAMILIES[family]
        spec = sample_attack(fam, self.rng, start, max_s)
        lo, hi = MAGNITUDE_RANGE[fam]
        sig = 1.0 / (1.0 + np.exp(-raw))
        dur_hi = MAX_DURATION[fam] if max_s is None else min(max_s, MAX_DURATION[fam])
        return AttackSchedule([replace(spec, magnitude=float(lo + (hi - lo) * sig[0]),
                                       duration=float(dur_hi * (0.25 + 0.75 * sig[1])))])

    def update(self, steps: int) -> dict:
        """Policy-gradient steps on the buffered (choice, protagonist return) pairs; clears the buffer."""
        if len(self.buffer) < 4:
            return {}
        f = torch.tensor([b[0] for b in self.buffer])
        u = torch.tensor(np.array([b[1] for b in self.buffer]), dtype=torch.float32)
        ret = torch.tensor([b[2] for b in self.buffer], dtype=torch.float32)
        adv = -(ret - ret.mean()) / (ret.std() + 1e-6)  # the adversary's reward is -return
        for _ in range(steps):
            cat = torch.distributions.Categorical(logits=self.logits)
            gauss = torch.distributions.Normal(self.mean[f], torch.exp(self.log_std))
            logp = cat.log_prob(f) + gauss.log_prob(u).sum(-1)
            ent = cat.entropy() + gauss.entropy().sum(-1).mean()
            loss = -(logp * adv).mean() - self.ent_coef * ent
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
        self.buffer.clear()
        probs = torch.softmax(self.logits, 0).detach().numpy()
        return {"family_probs": dict(zip(FAMILIES, np.round(probs, 3).tolist())),
                "magnitude_frac": dict(zip(FAMILIES, np.round(1 / (1 + np.exp(-self.mean[:, 0].detach().numpy())),
                                                                3).tolist()))}


class AdversaryAttacks(gym.Wrapper):
    """Lets the adversary set each episode's attack (or none, with probability ``p_none``)."""

    def __init__(self, env: gym.Env, adversary: Adversary, p_none: float, start: tuple[float, float],
                 max_s: float | None) -> None:
        super().__init__(env)
        self.adv, self.p_none, self.start, self.max_s = adversary, p_none, start, max_s
        self._choice: tuple[int, np.ndarray] | None = None
        self._ret = 0.0

    def reset(self, **kw):
        base = self.env.unwrapped
        if self.adv.rng.random() < self.p_none:
            self._choice = None
            base.forced_schedule = AttackSchedule([])
        else:
            self._choice = self.adv.choose()
            base.forced_schedule = self.adv.schedule(*self._choice, self.start, self.max_s)
        self._ret = 0.0
        return self.env.reset(**kw)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self._ret += r
        if (term or trunc) and self._choice is not None:
            self.adv.buffer.append((self._choice[0], self._choice[1], self._ret))
        return obs, r, term, trunc, info


def run_rarl(cfg: RarlConfig, out: Path, resume: bool = False) -> dict:
    adv_cfg = cfg.adversary
    adv = Adversary(adv_cfg.lr, adv_cfg.ent_coef, cfg.seed)
    start, max_s = cfg.env.attack_start, cfg.env.max_attack_s

    def wrap(env):
        return AdversaryAttacks(env, adv, adv_cfg.p_none, start, max_s)

    total, iters = cfg.timesteps, cfg.iterations
    model, curve, wall, log = None, Curve(out / "curve.csv"), 0.0, []
    if not resume:
        curve.path.unlink(missing_ok=True)
        curve = Curve(out / "curve.csv")
    for i in range(iters):
        target = total * (i + 1) // iters
        model, curve, w = train_ppo(cfg, out, teacher=False, resume=resume and i == 0, extra=wrap,
                                    timesteps=target, model=model, curve=curve, desc=f"rarl {i + 1}/{iters}")
        wall += w
        log.append(adv.update(adv_cfg.steps_per_phase))
    mods = export(model, teacher=False)
    metrics = final_metrics(cfg, mods, False, curve)
    metrics["adversary_last"] = next((x for x in reversed(log) if x), {})
    plot_curve(curve.path, out / "curve.png", "RARL protagonist (episodes under adversary attacks)")
    record = {"timesteps": int(model.num_timesteps), "wall_time_s": round(wall, 1),
              "env_steps_per_s": round(int(model.num_timesteps) / max(wall, 1e-9), 1), "final_metrics": metrics}
    return {"modules": mods, "record": record}
