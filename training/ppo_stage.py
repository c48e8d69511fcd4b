"""PPO stages on Stable-Baselines3: stage I (teacher VAE + policy, jointly) and baseline-RL (raw O_t)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

from armor_mav import models
from armor_mav import observation as oc
from training import sb3_parts
from training.common import AttackTag, Curve, ScaledObs, TeacherObs, Timer, make_env, plot_curve, write_json
from training.config import EnvConfig, PpoStageConfig, TeacherConfig
from training.rollout import run_episodes


def _env_factory(env_cfg: EnvConfig, teacher: bool, extra: Callable | None):
    def make():
        env = make_env(env_cfg)
        if extra is not None:
            env = extra(env)
        env = AttackTag(env)
        return TeacherObs(env) if teacher else ScaledObs(env)
    return make


def build_vec(cfg: PpoStageConfig, teacher: bool, extra: Callable | None = None):
    fns = [_env_factory(cfg.env, teacher, extra) for _ in range(cfg.vec.n_envs)]
    vec = SubprocVecEnv(fns) if cfg.vec.kind == "subproc" else DummyVecEnv(fns)
    return VecMonitor(vec)


def new_model(cfg: PpoStageConfig, vec, teacher: bool) -> PPO:
    if teacher:
        sb3_parts.TeacherPolicy.aux_weights = asdict(cfg.aux)
    policy = sb3_parts.TeacherPolicy if teacher else "MlpPolicy"
    return PPO(policy, vec, seed=cfg.seed, device="cpu", verbose=0,
               policy_kwargs=sb3_parts.policy_kwargs(cfg.policy, teacher), **asdict(cfg.ppo))


def train_ppo(cfg: PpoStageConfig, out: Path, teacher: bool, resume: bool = False, extra: Callable | None = None,
              timesteps: int | None = None, model: PPO | None = None, curve: Curve | None = None,
              desc: str | None = None) -> tuple[PPO, Curve, float]:
    """Train (or continue) a PPO model up to ``timesteps`` total; returns model, curve, wall seconds."""
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    total = int(timesteps if timesteps is not None else cfg.timesteps)
    ckpt = out / "checkpoint.zip"
    curve = curve or Curve(out / "curve.csv")
    timer = Timer()
    fresh = model is None
    if model is None:
        vec = build_vec(cfg, teacher, extra)
        if resume and ckpt.is_file():
            if teacher:
                sb3_parts.TeacherPolicy.aux_weights = asdict(cfg.aux)
            model = PPO.load(ckpt, env=vec, device="cpu")
            print(f"resuming from {ckpt} at {model.num_timesteps} timesteps")
        else:
            if not resume:
                curve.path.unlink(missing_ok=True)
                curve = Curve(out / "curve.csv")
            model = new_model(cfg, vec, teacher)
    remaining = total - model.num_timesteps
    if remaining > 0:
        cb = sb3_parts.CurveCallback(curve, total, ckpt, cfg.checkpoint.every, desc=desc or cfg.name)
        model.learn(remaining, callback=cb, reset_num_timesteps=fresh and model.num_timesteps == 0,
                    progress_bar=False)
        model.save(ckpt)
    return model, curve, timer.elapsed


def export(model: PPO, teacher: bool) -> dict[str, torch.nn.Module]:
    """The deployable modules of a trained model (no SB3 needed to run them)."""
    if teacher:
        vae = model.policy.features_extractor.vae
        vae_copy = models.TeacherVAE(vae.hidden, vae.latent, vae.corrected)
        vae_copy.load_state_dict(vae.state_dict())
        return {"teacher": vae_copy.eval(), "policy": sb3_parts.export_policy(model.policy, 2 * vae.latent)}
    fx = model.policy.features_extractor
    if isinstance(fx, sb3_parts.ObsExtractor):
        body = models.ObsBody(fx.body.hidden, fx.body.out)
        body.load_state_dict(fx.body.state_dict())
        return {"body": body.eval(), "policy": sb3_parts.export_policy(model.policy, fx.body.out)}
    return {"policy": sb3_parts.export_policy(model.policy, oc.OBS_DIM)}


def teacher_act(mods: dict) -> Callable[[np.ndarray, dict], np.ndarray]:
    vae, pol = mods["teacher"], mods["policy"]

    def act(obs, info):
        with torch.no_grad():
            s = models.scale_state(models.as_tensor(obs)[None], models.as_tensor(info["privileged"])[None])
            return pol(vae(s))[0].clamp(-1, 1).numpy()
    return act


def obs_act(mods: dict) -> Callable[[np.ndarray, dict], np.ndarray]:
    from armor_mav.controllers import obs_policy_action

    pol, body = mods["policy"], mods.get("body")

    def act(obs, info):
        with torch.no_grad():
            return obs_policy_action(pol, body, models.scale_obs(models.as_tensor(obs)[None]))[0].clamp(-1, 1).numpy()
    return act


def final_metrics(cfg: PpoStageConfig, mods: dict, teacher: bool, curve: Curve) -> dict:
    """Last-episodes training reward and a short deterministic check in the training env."""
    act = teacher_act(mods) if teacher else obs_act(mods)
    res = run_episodes(act, cfg.env, cfg.final_eval.episodes, cfg.final_eval.seed)
    return {"train_reward_last20": curve.recent_mean(20), "check_" + "_".join(cfg.env.families or ["all"]): res}


def run_stage(cfg: PpoStageConfig | TeacherConfig, out: Path, teacher: bool, resume: bool = False) -> dict:
    """Train, export modules to ``out/model.pt`` (+ JSON), plot the curve; returns the record."""
    model, curve, wall = train_ppo(cfg, out, teacher, resume)
    mods = export(model, teacher)
    metrics = final_metrics(cfg, mods, teacher, curve)
    plot_curve(curve.path, out / "curve.png", cfg.name)
    record = {"timesteps": int(model.num_timesteps), "wall_time_s": round(wall, 1),
              "env_steps_per_s": round(int(model.num_timesteps) / max(wall, 1e-9), 1), "final_metrics": metrics}
    if teacher:
        record["aux_last"] = model.policy.aux_log[-1] if model.policy.aux_log else {}
    write_json(out / "stage.json", record)
    return {"modules": mods, "record": record, "model": model}
