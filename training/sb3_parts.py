"""Stable-Baselines3 pieces: the teacher VAE as a features extractor, its auxiliary loss, callbacks.

Joint training (stage I): SB3's ``PPO.train`` computes the PPO loss on a minibatch, calls
``backward`` and then ``optimizer.step()``. :class:`TeacherPolicy` remembers the minibatch it was last
asked to evaluate, and a step pre-hook on the policy's optimiser adds the VAE's
recon + KL + attack loss on that same minibatch (``backward`` accumulates into the same gradients), so
both losses move the encoder in one optimiser step.
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from tqdm import tqdm

from armor_mav import models
from armor_mav import observation as oc
from training.common import Curve
from training.config import PolicyConfig

N_O, N_X = oc.OBS_DIM, oc.PRIV_DIM


class TeacherExtractor(BaseFeaturesExtractor):
    """[O_t, X_t, label] -> teacher latent l = (mu, sigma); the label is only for the auxiliary loss."""

    def __init__(self, observation_space, hidden: int = 128, latent: int = models.LATENT_DIM,
                 corrected: bool = False) -> None:
        super().__init__(observation_space, features_dim=2 * latent)
        self.vae = models.TeacherVAE(hidden, latent, corrected)

    @staticmethod
    def split(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return models.scale_state(obs[:, :N_O], obs[:, N_O:N_O + N_X]), obs[:, N_O + N_X:]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.vae(self.split(obs)[0])


class ObsExtractor(BaseFeaturesExtractor):
    """baseline-RL's feature MLP on scaled O_t (see :class:`armor_mav.models.ObsBody`)."""

    def __init__(self, observation_space, hidden: int = 128, out: int = 2 * models.LATENT_DIM) -> None:
        super().__init__(observation_space, features_dim=out)
        self.body = models.ObsBody(hidden, out)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(obs)


class TeacherPolicy(ActorCriticPolicy):
    """ActorCriticPolicy whose optimiser step also applies the teacher VAE's loss."""

    aux_weights = {"recon": 1.0, "kl": 1e-3, "attack": 1.0}

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._batch: torch.Tensor | None = None
        self.aux_log: list[dict[str, float]] = []
        self.optimizer.register_step_pre_hook(self._aux_step)

    def evaluate_actions(self, obs, actions):
        self._batch = obs
        return super().evaluate_actions(obs, actions)

    def _aux_step(self, optimizer, args, kwargs) -> None:
        if self._batch is None:
            return
        s, label = TeacherExtractor.split(self._batch)
        parts = self.features_extractor.vae.losses(s, label, self.aux_weights["kl"])
        loss = self.aux_weights["recon"] * parts["recon"] + parts["kl"] + self.aux_weights["attack"] * parts["attack"]
        loss.backward()
        self.aux_log.append({k: float(v.detach()) for k, v in parts.items()})
        self._batch = None


class CurveCallback(BaseCallback):
    """Episode rewards into a :class:`Curve`, a tqdm bar over timesteps, periodic checkpoints."""

    def __init__(self, curve: Curve, total: int, ckpt_path=None, ckpt_every: int = 0, desc: str = "train") -> None:
        super().__init__()
        self.curve, self.total, self.desc = curve, total, desc
        self.ckpt_path, self.ckpt_every = ckpt_path, ckpt_every
        self._bar: tqdm | None = None
        self._last_ckpt = 0

    def _on_training_start(self) -> None:
        self._bar = tqdm(total=self.total, initial=min(self.num_timesteps, self.total), desc=self.desc,
                         unit="step", mininterval=5.0)
        self._last_ckpt = self.num_timesteps

    def _on_step(self) -> bool:
        n_env = self.training_env.num_envs
        for info in self.locals["infos"]:
            ep = info.get("episode")
            if ep is not None:
                self.curve.add(self.num_timesteps, float(ep["r"]), int(ep["l"]), info.get("episode_attack", "?"))
        if self._bar is not None:
            self._bar.update(n_env)
            if self.n_calls % 200 == 0:
                self._bar.set_postfix(reward=f"{self.curve.recent_mean():.0f}")
        if self.ckpt_every and self.num_timesteps - self._last_ckpt >= self.ckpt_every:
            self.model.save(self.ckpt_path)
            self._last_ckpt = self.num_timesteps
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()


def export_policy(sb3_policy: ActorCriticPolicy, in_dim: int) -> models.Policy:
    """Copy the SB3 actor (policy_net + action_net) into a :class:`armor_mav.models.Policy`."""
    pol_net = sb3_policy.mlp_extractor.policy_net
    linears = [m for m in pol_net if isinstance(m, torch.nn.Linear)]
    hidden = linears[0].out_features
    p = models.Policy(in_dim, hidden)
    targets = [m for m in p.net if isinstance(m, torch.nn.Linear)]
    for dst, src in zip(targets, linears + [sb3_policy.action_net]):
        dst.load_state_dict(src.state_dict())
    return p.eval()


def policy_kwargs(cfg: PolicyConfig, teacher: bool) -> dict:
    """SB3's ``policy_kwargs`` from a config's [policy] (a TeacherPolicyConfig for stage I)."""
    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[cfg.activation]
    kw = {"net_arch": {"pi": list(cfg.pi), "vf": list(cfg.vf)}, "activation_fn": act,
          "log_std_init": cfg.log_std_init, "ortho_init": cfg.ortho_init}
    if teacher:
        kw["features_extractor_class"] = TeacherExtractor
        kw["features_extractor_kwargs"] = {"hidden": cfg.encoder_hidden, "latent": cfg.latent,
                                           "corrected": cfg.corrected_input}
    elif cfg.body_hidden:
        kw["features_extractor_class"] = ObsExtractor
        kw["features_extractor_kwargs"] = {"hidden": cfg.body_hidden, "out": cfg.body_out}
    return kw


def deterministic_actions(sb3_policy: ActorCriticPolicy, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return sb3_policy.predict(obs, deterministic=True)[0]
