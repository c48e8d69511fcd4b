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
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from armor_mav import models
from armor_mav import observation as oc
from armor_mav.controllers import HrpController, obs_policy_action
from training.common import Curve, Timer, episode_attack_name, make_env, plot_curve
from training.rollout import run_episodes


def collect(policy: models.Policy, cfg: dict, seed: int, curve: Curve,
            body: models.ObsBody | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cc = cfg["critic_data"]
    env = make_env(cfg["env"])
    rng = np.random.default_rng(seed)
    X, A, Y = [], [], []
    H, tilt_lim, away = int(cc["horizon"]), float(cc["tilt_limit"]), float(cc["away_m"])
    n_ep = int(cc["episodes"])
    steps = 0
    bar = tqdm(total=n_ep, desc="hrp critic data", unit="flight", mininterval=5.0)
    try:
        for k in range(n_ep):
            obs, info = env.reset(seed=seed + k)
            noise = float(cc["noise"][k % len(cc["noise"])])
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
                Y.append(float(y))
            X.extend(xs)
            A.extend(acts)
            bar.update(1)
    finally:
        bar.close()
        env.close()
    return np.array(X, np.float32), np.array(A, np.float32), np.array(Y, np.float32)


def fit_critic(X, A, Y, tc: dict, seed: int) -> tuple[models.SafetyCritic, dict]:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    n = len(Y)
    idx = rng.permutation(n)
    n_val = n // 5
    val, tr = idx[:n_val], idx[n_val:]
    crit = models.SafetyCritic(int(tc["hidden"]))
    opt = torch.optim.Adam(crit.parameters(), lr=float(tc["lr"]))
    Xt, At, Yt = map(torch.from_numpy, (X, A, Y))
    pos = float(Yt[tr].mean())
    pw = torch.tensor((1 - pos) / max(pos, 1e-3))
    B = int(tc["batch"])
    for _ in range(int(tc["epochs"])):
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
    thr = float(tc.get("threshold", 0.5))
    if "target_false_alarm" in tc and (~yv).any():  # Recovery RL's eps_risk, tuned on held-out flights
        thr = max(thr, float(np.quantile(p[~yv], 1.0 - float(tc["target_false_alarm"]))))
    pred = p > thr
    stats = {"samples": int(n), "unsafe_fraction": round(float(Y.mean()), 4),
             "val_accuracy": round(float((pred == yv).mean()), 4),
             "val_recall_unsafe": round(float(pred[yv].mean()) if yv.any() else float("nan"), 4),
             "val_false_alarm": round(float(pred[~yv].mean()) if (~yv).any() else float("nan"), 4),
             "threshold": round(thr, 4)}
    return crit.eval(), stats


def run_hrp(cfg: dict, out: Path, task_policy: models.Policy, body: models.ObsBody | None = None) -> dict:
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    timer = Timer()
    curve = Curve(out / "curve.csv")
    curve.path.unlink(missing_ok=True)
    curve = Curve(out / "curve.csv")
    X, A, Y = collect(task_policy, cfg, int(cfg["seed"]) * 1000, curve, body)
    crit, stats = fit_critic(X, A, Y, cfg["critic"], int(cfg["seed"]))
    sw = dict(cfg["switch"])
    if sw["threshold"] == "auto":  # the critic's held-out threshold; release at half of it
        sw["threshold"], sw["release"] = stats["threshold"], stats["threshold"] / 2
    ctl = HrpController(task_policy, crit, float(sw["threshold"]), float(sw["release"]), int(sw["hold_steps"]), body)

    def act(obs, info):
        return ctl.act(obs)[0]

    ev = cfg.get("final_eval", {"episodes": 6, "seed": 10_000})
    check = run_episodes(act, cfg["env"], int(ev["episodes"]), int(ev["seed"]), reset=ctl.reset)
    plot_curve(curve.path, out / "curve.png", "HRP critic data: task-policy flights (with action noise)")
    record = {"timesteps": int(len(Y)), "wall_time_s": round(timer.elapsed, 1),
              "env_steps_per_s": round(len(Y) / max(timer.elapsed, 1e-9), 1),
              "switch": {k: sw[k] for k in ("threshold", "release", "hold_steps")},
              "final_metrics": {"critic": stats, "check_all": check}}
    mods = {"policy": task_policy, "critic": crit}
    if body is not None:
        mods["body"] = body
    return {"modules": mods, "record": record}
