"""HRP baseline: RL task policy + the autopilot's PID hold, switched by a learned safety critic.

The task policy is baseline-RL's (PPO on raw O_t). The safety critic (Recovery-RL's Q_risk, here a
Monte-Carlo classifier rather than a bootstrapped Q) predicts from (O_t, proposed action) whether an
unsafe event happens within ``horizon`` steps: a crash, a true tilt above ``tilt_limit``, or the true
distance to the goal growing by more than ``away_m`` over the horizon. Data: flights of the task policy
(with and without action noise) under the training attack mix. At run time
:class:`armor_mav.controllers.HrpController` holds (action 0) while the risk exceeds ``threshold`` and
hands back after ``hold_steps`` steps below ``release``.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from armor_mav import models
from armor_mav import observation as oc
from armor_mav.controllers import HrpController, obs_policy_action
from training.common import Curve, Timer, episode_attack_name, make_env, plot_curve
from training.config import CriticConfig, HrpConfig
from training.rollout import run_episodes


def collect(policy: models.Policy, cfg: HrpConfig, seed: int, curve: Curve,
            body: models.ObsBody | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flights of the task policy: (scaled O_t, action, unsafe within the horizon) per step."""
    data_cfg = cfg.critic_data
    env = make_env(cfg.env)
    rng = np.random.default_rng(seed)
    obs_scaled, actions, unsafe_soon = [], [], []
    H, tilt_lim, away = data_cfg.horizon, data_cfg.tilt_limit, data_cfg.away_m
    n_ep = data_cfg.episodes
    steps = 0
    bar = tqdm(total=n_ep, desc="hrp critic data", unit="flight", mininterval=5.0)
    try:
        for k in range(n_ep):
            obs, info = env.reset(seed=seed + k)
            noise = data_cfg.noise[k % len(data_cfg.noise)]
            xs, acts, unsafe_now, dist = [], [], [], []
            done, total = False, 0.0
            while not done:
                with torch.no_grad():
                    a = obs_policy_action(policy, body, models.scale_obs(models.as_tensor(obs))).numpy()
                a = np.clip(a + noise * rng.standard_normal(3), -1, 1)
                xs.append(obs / oc.OBS_SCALE)
                acts.append(a)
                obs, r, term, trunc, info = env.step(a)
                total += r
                rot22 = env.unwrapped.sim.truth.rot[2, 2]
                tilt = math.acos(max(-1.0, min(1.0, rot22)))
                unsafe_now.append(bool(info["crashed"]) or tilt > tilt_lim)
                dist.append(info["distance"])
                done = term or trunc
            steps += len(xs)
            curve.add(steps, total, len(xs), episode_attack_name(env))
            u, d = np.array(unsafe_now), np.array(dist)
            n = len(u)
            for t in range(n):
                hi = min(n, t + H)
                y = u[t:hi].any() or (d[hi - 1] - d[t] > away)
                unsafe_soon.append(float(y))
            obs_scaled.extend(xs)
            actions.extend(acts)
            bar.update(1)
    finally:
        bar.close()
        env.close()
    return np.array(obs_scaled, np.float32), np.array(actions, np.float32), np.array(unsafe_soon, np.float32)


def fit_critic(X, A, Y, tc: CriticConfig, seed: int) -> tuple[models.SafetyCritic, dict]:
    """The safety critic fitted to (scaled O_t ``X``, action ``A``) -> unsafe ``Y``, and its held-out stats."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    n = len(Y)
    idx = rng.permutation(n)
    n_val = n // 5
    val, tr = idx[:n_val], idx[n_val:]
    crit = models.SafetyCritic(hidden=tc.hidden)
    opt = torch.optim.Adam(crit.parameters(), lr=tc.lr)
    Xt, At, Yt = map(torch.from_numpy, (X, A, Y))
    pos = float(Yt[tr].mean())
    pw = torch.tensor((1 - pos) / max(pos, 1e-3))
    B = tc.batch
    for _ in range(tc.epochs):
        perm = torch.from_numpy(rng.permutation(tr))
        for i in range(0, len(perm), B):
            j = perm[i:i + B]
            loss = torch.nn.functional.binary_cross_entropy_with_logits(crit(Xt[j], At[j]), Yt[j], pos_weight=pw)
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        p = torch.sigmoid(crit(Xt[val], At[val])).numpy()
    yv = Y[val] > 0.5
    thr = tc.threshold
    if tc.target_false_alarm is not None and (~yv).any():  # Recovery RL's eps_risk, tuned on held-out flights
        thr = max(thr, float(np.quantile(p[~yv], 1.0 - tc.target_false_alarm)))
    pred = p > thr
    stats = {"samples": int(n), "unsafe_fraction": round(float(Y.mean()), 4),
             "val_accuracy": round(float((pred == yv).mean()), 4),
             "val_recall_unsafe": round(float(pred[yv].mean()) if yv.any() else float("nan"), 4),
             "val_false_alarm": round(float(pred[~yv].mean()) if (~yv).any() else float("nan"), 4),
             "threshold": round(thr, 4)}
    return crit.eval(), stats


def run_hrp(cfg: HrpConfig, out: Path, task_policy: models.Policy, body: models.ObsBody | None = None) -> dict:
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    timer = Timer()
    curve = Curve(out / "curve.csv")
    curve.path.unlink(missing_ok=True)
    curve = Curve(out / "curve.csv")
    X, A, Y = collect(task_policy, cfg, cfg.seed * 1000, curve, body)
    crit, stats = fit_critic(X, A, Y, cfg.critic, cfg.seed)
    sw = asdict(cfg.switch)
    if sw["threshold"] == "auto":  # the critic's held-out threshold; release at half of it
        sw["threshold"], sw["release"] = stats["threshold"], stats["threshold"] / 2
    ctl = HrpController(task_policy, crit, threshold=sw["threshold"], release=sw["release"],
                        hold_steps=sw["hold_steps"], body=body)

    def act(obs, info):
        return ctl.act(obs)[0]

    check = run_episodes(act, cfg.env, cfg.final_eval.episodes, cfg.final_eval.seed, reset=ctl.reset)
    plot_curve(curve.path, out / "curve.png", "HRP critic data: task-policy flights (with action noise)")
    record = {"timesteps": int(len(Y)), "wall_time_s": round(timer.elapsed, 1),
              "env_steps_per_s": round(len(Y) / max(timer.elapsed, 1e-9), 1),
              "switch": {k: sw[k] for k in ("threshold", "release", "hold_steps")},
              "final_metrics": {"critic": stats, "check_all": check}}
    mods = {"policy": task_policy, "critic": crit}
    if body is not None:
        mods["body"] = body
    return {"modules": mods, "record": record}
