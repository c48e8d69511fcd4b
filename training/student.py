"""Stage II: distil the teacher's latent into the LSTM student (DAgger on teacher-labelled rollouts).

Each iteration flies episodes with the *student's* latent driving the frozen policy (the first
iteration lets the teacher drive, so the buffer starts with good flights), stores O_t, X_t and the
attack label, then trains the student on the buffer with the paper's Eq. 3:

    ||l - l_bar||^2 + ||pi(l) - pi(l_bar)||^2 + L_attack   (+ a reconstruction term)

where l_bar = teacher(O_t, X_t). The reconstruction head is trained on the *true* O_t (the
simulator's clean state), not the spoofed one it reads: it is the student's estimate of what the
spoofing hides, and an auxiliary target that pushes the LSTM to track the offset.
With ``kind = "tracking"`` (:class:`armor_mav.models.TrackingStudent`, the shipped one) the student
estimates X_t itself and its latent is the frozen teacher's on (O_t, X_hat_t); more terms train that
estimate against the true X_t: ``offset`` (the GPS position offset, its running sum), ``vel_offset`` (the
velocity offset), ``gps_vel`` (the velocity offset while GPS is attacked) and ``priv`` (all of X_t).
The student runs over whole flights with truncated back-propagation
(state carried between chunks), exactly as it is stepped at deployment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from armor_mav import models
from armor_mav import observation as oc
from armor_mav.evidence import evidence_features
from armor_mav.inference import NumpyStudent
from training.common import Curve, Timer, episode_attack_name, make_env, plot_curve, write_json
from training.config import StudentConfig, StudentStageConfig, StudentTrainConfig

_GPS = oc.SENSOR_MASK_SLICE.start + oc.SENSORS.index("gps")
GPS_ATTACKED = slice(_GPS, _GPS + 1)  # X_t's sensor-mask entry for GPS
# The per-step arrays of a stored flight (and of a training batch).
EPISODE_KEYS = ("obs", "priv", "label", "prev_act", "true", "evid")


def _features(student, obs: np.ndarray, info: dict) -> np.ndarray:
    """The student's E_t features for one step (zeros for a student that does not read E_t)."""
    return evidence_features(obs, info.get("evidence")) if getattr(student, "evidence", False) \
        else np.zeros(0, np.float32)


def collect(env, teacher, student, policy, episodes: int, teacher_drives: bool, noise: float,
            rng: np.random.Generator, seed: int, bar: tqdm, curve: Curve, t0: int) -> tuple[list[dict], float, int]:
    """Fly ``episodes`` flights; returns the episodes, the on-policy latent error and the step count."""
    deployed = NumpyStudent(student)  # the deployed single-step path, a copy of the current weights
    env.unwrapped.with_evidence = bool(getattr(student, "evidence", False))
    data, err, n_err, steps = [], 0.0, 0, 0
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        deployed.reset()
        tag = episode_attack_name(env)
        flight = {"obs": [obs], "priv": [info["privileged"]], "label": [info["attack_label"]],
                  "prev_act": [np.zeros(3)], "true": [info["true_obs"]], "evid": [_features(student, obs, info)]}
        prev_a = np.zeros(3, np.float32)
        total, done = 0.0, False
        while not done:
            with torch.no_grad():
                l_bar = teacher(models.scale_state(models.as_tensor(obs), models.as_tensor(info["privileged"])))
                feats = flight["evid"][-1] if deployed.evidence else None
                l_stu = torch.from_numpy(deployed.step(obs, prev_a, feats)["features"])
                err += float(torch.sum((l_stu - l_bar) ** 2))
                n_err += 1
                a = policy(l_bar if teacher_drives else l_stu).numpy()
            a = np.clip(a + noise * rng.standard_normal(3), -1.0, 1.0)
            prev_a = a.astype(np.float32)
            obs, r, term, trunc, info = env.step(a)
            total += r
            steps += 1
            done = term or trunc
            if not done:
                for key, value in zip(EPISODE_KEYS, (obs, info["privileged"], info["attack_label"], a,
                                                     info["true_obs"], _features(student, obs, info))):
                    flight[key].append(value)
        n = len(flight["obs"])
        bar.update(n)
        curve.add(t0 + steps, total, n, tag)
        data.append({key: np.array(flight[key], np.float32) for key in EPISODE_KEYS})
    return data, err / max(n_err, 1), steps


def _batch(eps: list[dict]) -> dict[str, torch.Tensor]:
    T = max(len(e["obs"]) for e in eps)
    B = len(eps)
    out = {k: torch.zeros(B, T, eps[0][k].shape[1]) for k in EPISODE_KEYS}
    mask = torch.zeros(B, T)
    for i, e in enumerate(eps):
        n = len(e["obs"])
        for k in EPISODE_KEYS:
            out[k][i, :n] = torch.from_numpy(e[k])
        mask[i, :n] = 1.0
    out["mask"] = mask
    return out


def _step_input(student, b: dict[str, torch.Tensor], prev: torch.Tensor) -> torch.Tensor:
    if getattr(student, "evidence", False):
        return student.step_input(b["obs"], prev, b["prev_act"], b["evid"])
    return student.step_input(b["obs"], prev, b["prev_act"])


def latent_error(buffer: list[dict], teacher, student) -> float:
    """Mean ||l - l_bar||^2 over held-out flights, the student stepped over each whole flight."""
    b = _batch(buffer)
    with torch.no_grad():
        prev = torch.cat([b["obs"][:, :1], b["obs"][:, :-1]], dim=1)
        out, _ = student(_step_input(student, b, prev))
        l_bar = teacher(models.scale_state(b["obs"], b["priv"]))
        err = ((out["features"] - l_bar) ** 2).sum(-1)
    return float((err * b["mask"]).sum() / b["mask"].sum())


def train_on(buffer: list[dict], teacher, student, policy, opt, tc: StudentTrainConfig,
             rng: np.random.Generator) -> dict:
    """A few epochs of Eq. 3 over the buffer; returns the mean loss terms of the last epoch."""
    w = tc.weights
    B, chunk = tc.batch_episodes, tc.tbptt
    logs: dict[str, list[float]] = {}
    for _ in range(tc.epochs_per_iter):
        logs = {k: [] for k in ("latent", "action", "attack", "recon")}
        order = rng.permutation(len(buffer))
        for i in range(0, len(order), B):
            b = _batch([buffer[j] for j in order[i:i + B]])
            obs, mask = b["obs"], b["mask"]
            prev = torch.cat([obs[:, :1], obs[:, :-1]], dim=1)
            x = _step_input(student, b, prev)
            with torch.no_grad():
                l_bar = teacher(models.scale_state(obs, b["priv"]))
                a_bar = policy(l_bar)
            state = None
            for s in range(0, obs.shape[1], chunk):
                sl = slice(s, s + chunk)
                m = mask[:, sl]
                if m.sum() == 0:
                    break
                out, state = student(x[:, sl], state)
                state = tuple(t.detach() for t in state)
                n = m.sum()
                lat = (((out["features"] - l_bar[:, sl]) ** 2).sum(-1) * m).sum() / n
                act = (((policy(out["features"]) - a_bar[:, sl]) ** 2).sum(-1) * m).sum() / n
                att = (torch.nn.functional.binary_cross_entropy_with_logits(
                    out["attack"], b["label"][:, sl], reduction="none").mean(-1) * m).sum() / n
                rec = (((out["recon"] - models.scale_obs(b["true"][:, sl])) ** 2).mean(-1) * m).sum() / n
                loss = w.latent * lat + w.action * act + w.attack * att + w.recon * rec
                terms = {"latent": lat, "action": act, "attack": att, "recon": rec}
                if "priv" in out:  # TrackingStudent: its estimate of X_t, the GPS offset weighted apart
                    err = (out["priv"] - b["priv"][:, sl] / models.PRIV_SCALE_T) ** 2
                    if "offset" in out:  # gated X_hat: train the running sum behind the gate as well
                        true_offset = b["priv"][:, sl, oc.BIAS_POS_SLICE] / models.OBS_SCALE_T[oc.OBS_POS]
                        off_err = (out["offset"] - true_offset) ** 2
                        terms["offset"] = ((err[..., oc.BIAS_POS_SLICE] + off_err).mean(-1) * m).sum() / n
                    else:
                        terms["offset"] = (err[..., oc.BIAS_POS_SLICE].mean(-1) * m).sum() / n
                    terms["vel_offset"] = (err[..., oc.BIAS_VEL_SLICE].mean(-1) * m).sum() / n
                    if "gps_vel" in out:  # target: the velocity offset while GPS is attacked
                        pr = b["priv"][:, sl]
                        target = pr[..., oc.BIAS_VEL_SLICE] * pr[..., GPS_ATTACKED] / models.OBS_SCALE_T[oc.OBS_VEL]
                        terms["gps_vel"] = (((out["gps_vel"] - target) ** 2).mean(-1) * m).sum() / n
                    terms["priv"] = (err.mean(-1) * m).sum() / n
                    extra = ("offset", "vel_offset", "priv", "gps_vel")
                    loss = loss + sum(getattr(w, key) * terms[key] for key in extra if key in terms)
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(student.parameters(), tc.grad_clip)
                opt.step()
                for k, v in terms.items():
                    logs.setdefault(k, []).append(float(v.detach()))
    return {k: float(np.mean(v)) for k, v in logs.items() if v}


def new_student(sc: StudentConfig, teacher: models.TeacherVAE) -> models.StudentLSTM | models.TrackingStudent:
    """A fresh student network of the config's kind, sized to the teacher (a tracking student gets a
    frozen copy of the teacher's encoder)."""
    if sc.kind == "lstm":
        return models.StudentLSTM(hidden=sc.hidden, latent=teacher.latent, delta_gain=sc.delta_gain,
                                  use_action=sc.use_action)
    if not teacher.corrected:
        raise ValueError("a tracking student reads its latent through the teacher's encoder on (O_t, X_hat): "
                         "it needs a teacher trained with corrected_input = true")
    student = models.TrackingStudent(hidden=sc.hidden, latent=teacher.latent, delta_gain=sc.delta_gain,
                                     teacher_hidden=teacher.hidden, lagged_actions=sc.lagged_actions,
                                     gps_velocity=sc.gps_velocity, attack_gate=sc.attack_gate,
                                     evidence=sc.evidence)
    student.teacher.load_state_dict(teacher.state_dict())  # frozen copy: the latent is read through it
    return student


def run_student(cfg: StudentStageConfig, out: Path, teacher_mods: dict, resume: bool = False) -> dict:
    """Train the student; writes ``out/student.pt`` checkpoints, curve and latent-error log."""
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    teacher, policy = teacher_mods["teacher"].eval(), teacher_mods["policy"].eval()
    for p in list(teacher.parameters()) + list(policy.parameters()):
        p.requires_grad_(False)
    tc = cfg.train
    student = new_student(cfg.student, teacher)
    opt = torch.optim.Adam([p for p in student.parameters() if p.requires_grad], lr=tc.lr)
    ckpt = out / "student_checkpoint.pt"
    start, history, steps, buffer, logs = 0, [], 0, [], {}
    curve = Curve(out / "curve.csv")
    if resume and ckpt.is_file():
        st = torch.load(ckpt, map_location="cpu", weights_only=True)
        student.load_state_dict(st["student"])
        opt.load_state_dict(st["opt"])
        start, steps = int(st["iteration"]), int(st["steps"])
        history = [dict(zip(("iteration", "latent_error", "steps", "onpolicy"), map(float, r)))
                   for r in st["history"].tolist()]
        print(f"resuming student at iteration {start} ({steps} steps); the DAgger buffer restarts empty")
    else:
        curve.path.unlink(missing_ok=True)
        curve = Curve(out / "curve.csv")
    env = make_env(cfg.env)
    iters, per, n_val = cfg.iterations, cfg.episodes_per_iter, cfg.val_episodes
    timer = Timer()
    bar = tqdm(total=(iters * per + n_val) * int(cfg.env.episode_s * oc.CONTROL_HZ), initial=steps,
               desc=cfg.name + " (student)", unit="step", mininterval=5.0)
    try:
        # held-out flights (teacher-driven, fixed seeds) on which the latent error is tracked
        val, _, _ = collect(env, teacher, student, policy, n_val, True, 0.0, rng, 9_000_000, bar,
                            Curve(out / "val_curve.csv"), 0)
        untrained = latent_error(val, teacher, student)  # this run's starting point (resumed: the checkpoint)
        loss_log: list[dict] = []
        for it in range(start, iters):
            drives = it < cfg.teacher_drives_iters
            data, err, n = collect(env, teacher, student, policy, per, drives, cfg.action_noise, rng,
                                   cfg.seed * 100_000 + it * per, bar, curve, steps)
            steps += n
            buffer = (buffer + data)[-tc.buffer_episodes:]
            logs = train_on(buffer, teacher, student, policy, opt, tc, rng)
            loss_log.append({k: round(v, 5) for k, v in logs.items()})
            v_err = latent_error(val, teacher, student)
            history.append({"iteration": it, "latent_error": v_err, "steps": steps, "onpolicy": err})
            bar.set_postfix(val_latent_err=f"{v_err:.3f}", onpolicy_err=f"{err:.3f}")
            torch.save({"student": student.state_dict(), "opt": opt.state_dict(), "iteration": it + 1,
                        "steps": steps, "history": torch.tensor([[h["iteration"], h["latent_error"], h["steps"],
                                                                  h["onpolicy"]] for h in history])}, ckpt)
    finally:
        bar.close()
        env.close()
    plot_curve(curve.path, out / "curve.png", cfg.name + " student (DAgger rollouts)")
    record = {"timesteps": steps, "wall_time_s": round(timer.elapsed, 1),
              "env_steps_per_s": round(steps / max(timer.elapsed, 1e-9), 1),
              "latent_error_at_start": round(untrained, 4),
              "loss_per_iteration": loss_log,
              "latent_error": [round(h["latent_error"], 4) for h in history],
              "latent_error_onpolicy": [round(h["onpolicy"], 4) for h in history], "last_losses": logs}
    write_json(out / "student.json", record)
    return {"modules": {"teacher": teacher, "student": student.eval(), "policy": policy}, "record": record}
