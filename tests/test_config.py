"""Typed training configs: every shipped file loads, resolves to what the untyped ``.get`` code used, and
unknown keys are refused in one line naming the key and the file."""

from __future__ import annotations

import copy
import inspect
import subprocess
import sys
from dataclasses import asdict, replace
from pathlib import Path

import pytest
import torch

from armor_mav import models
from training import config as C
from training.env import GoalReachEnv
from training.sb3_parts import ObsExtractor, TeacherExtractor, policy_kwargs
from training.student import new_student

SHIPPED = sorted(C.CONFIG_DIR.glob("*.toml"))
STAGE_OF = {p: p.stem for p in SHIPPED}


def _raw(stage: str) -> dict:
    return C.read_toml(C.config_path(stage))


def _old_table(stage: str) -> dict:
    """The file as the untyped code read it (before ``action_lags`` was renamed ``lagged_actions``)."""
    t = copy.deepcopy(_raw(stage))
    sc = t.get("student", {})
    if "lagged_actions" in sc:
        sc["action_lags"] = int(sc.pop("lagged_actions"))
    return t


# ----------------------------------------------------------------------------- the untyped code, as it was
def _old_env_kwargs(env_cfg: dict) -> dict:
    """GoalReachEnv's keyword arguments: its defaults, updated by the old ``env_kwargs``."""
    kw = {k: p.default for k, p in inspect.signature(GoalReachEnv).parameters.items()
          if k not in ("reward", "bounds")}
    given = dict(env_cfg)
    if "families" in given:
        given["families"] = tuple(given["families"])
    for k in ("attack_start", "goal_distance"):
        if k in given:
            given[k] = tuple(given[k])
    kw.update(given)
    return kw


def _old_policy_kwargs(cfg: dict, teacher: bool) -> dict:
    act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[cfg.get("activation", "tanh")]
    kw = {"net_arch": {"pi": list(cfg["pi"]), "vf": list(cfg["vf"])}, "activation_fn": act,
          "log_std_init": float(cfg.get("log_std_init", 0.0)), "ortho_init": bool(cfg.get("ortho_init", True))}
    if teacher:
        kw["features_extractor_class"] = TeacherExtractor
        kw["features_extractor_kwargs"] = {"hidden": int(cfg["encoder_hidden"]), "latent": int(cfg["latent"]),
                                           "corrected": bool(cfg.get("corrected_input", False))}
    elif cfg.get("body_hidden"):
        kw["features_extractor_class"] = ObsExtractor
        kw["features_extractor_kwargs"] = {"hidden": int(cfg["body_hidden"]), "out": int(cfg["body_out"])}
    return kw


def _old_ppo_stage(cfg: dict, teacher: bool) -> dict:
    p, vc, ev = cfg["ppo"], cfg.get("vec", {}), cfg.get("final_eval", {"episodes": 6, "seed": 10_000})
    out = {"name": cfg["name"], "seed": int(cfg["seed"]), "timesteps": int(cfg["timesteps"]),
           "n_envs": int(vc.get("n_envs", 2)), "subproc": vc.get("kind", "dummy") == "subproc",
           "ppo": {k: p[k] for k in ("learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda",
                                     "clip_range", "ent_coef", "vf_coef", "max_grad_norm")},
           "policy_kwargs": _old_policy_kwargs(cfg["policy"], teacher),
           "checkpoint_every": int(cfg.get("checkpoint", {}).get("every", 0)),
           "final_eval": (int(ev["episodes"]), int(ev["seed"])), "env": _old_env_kwargs(cfg["env"]),
           "check_name": "check_" + "_".join(cfg["env"].get("families", ["all"]))}
    if teacher:
        out["aux"] = dict(cfg["aux"])
    return out


def _new_ppo_stage(cfg, teacher: bool) -> dict:
    out = {"name": cfg.name, "seed": cfg.seed, "timesteps": cfg.timesteps, "n_envs": cfg.vec.n_envs,
           "subproc": cfg.vec.kind == "subproc", "ppo": asdict(cfg.ppo),
           "policy_kwargs": policy_kwargs(cfg.policy, teacher), "checkpoint_every": cfg.checkpoint.every,
           "final_eval": (cfg.final_eval.episodes, cfg.final_eval.seed), "env": cfg.env.kwargs(),
           "check_name": "check_" + "_".join(cfg.env.families or ["all"])}
    if teacher:
        out["aux"] = asdict(cfg.aux)
    return out


def _old_student(cfg: dict) -> dict:
    sc, tc = cfg["student"], cfg["train"]
    w = tc["weights"]
    return {"seed": int(cfg["seed"]), "name": cfg["name"], "teacher_run": cfg["teacher_run"],
            "iterations": int(cfg["iterations"]), "episodes_per_iter": int(cfg["episodes_per_iter"]),
            "val_episodes": int(cfg.get("val_episodes", 4)),
            "teacher_drives_iters": int(cfg.get("teacher_drives_iters", 1)),
            "action_noise": float(cfg["action_noise"]), "episode_steps": int(cfg["env"]["episode_s"] * 30),
            "env": _old_env_kwargs(cfg["env"]),
            "kind": sc.get("kind", "lstm"), "hidden": int(sc["hidden"]), "delta_gain": float(sc["delta_gain"]),
            "use_action": bool(sc.get("use_action", False)),
            "integrate_velocity": bool(sc.get("integrate_velocity", False)),
            "lagged_actions": bool(int(sc.get("action_lags", 0))), "gps_velocity": bool(sc.get("gps_velocity", False)),
            "attack_gate": bool(sc.get("attack_gate", False)),
            "lr": float(tc["lr"]), "epochs_per_iter": int(tc["epochs_per_iter"]),
            "batch_episodes": int(tc["batch_episodes"]), "tbptt": int(tc["tbptt"]),
            "buffer_episodes": int(tc["buffer_episodes"]), "grad_clip": float(tc["grad_clip"]),
            "weights": {k: w[k] for k in ("latent", "action", "attack", "recon")}
            | {k: w.get(k, 0.0) for k in ("offset", "vel_offset", "priv", "gps_vel")}}


def _new_student(cfg) -> dict:
    sc, tc = cfg.student, cfg.train
    return {"seed": cfg.seed, "name": cfg.name, "teacher_run": cfg.teacher_run, "iterations": cfg.iterations,
            "episodes_per_iter": cfg.episodes_per_iter, "val_episodes": cfg.val_episodes,
            "teacher_drives_iters": cfg.teacher_drives_iters, "action_noise": cfg.action_noise,
            "episode_steps": int(cfg.env.episode_s * 30), "env": cfg.env.kwargs(),
            "kind": sc.kind, "hidden": sc.hidden, "delta_gain": sc.delta_gain, "use_action": sc.use_action,
            "integrate_velocity": False, "lagged_actions": sc.lagged_actions, "gps_velocity": sc.gps_velocity,
            "attack_gate": sc.attack_gate, "lr": tc.lr, "epochs_per_iter": tc.epochs_per_iter,
            "batch_episodes": tc.batch_episodes, "tbptt": tc.tbptt, "buffer_episodes": tc.buffer_episodes,
            "grad_clip": tc.grad_clip, "weights": asdict(tc.weights)}


def _old_zero_shot(stage: str) -> tuple[dict, dict]:
    """stages.run's old composition of a zero-shot run's teacher and student tables (no overrides)."""
    cfg = _old_table(stage)
    tcfg, scfg = _old_table("teacher"), _old_table("student")
    for c, part in ((tcfg, "teacher"), (scfg, "student")):
        c.update({k: v for k, v in cfg[part].items() if k != "env"})
        c["env"] = {**c["env"], **cfg["env"]}
        c["seed"] = int(cfg["seed"])
    tcfg["name"], scfg["name"], scfg["teacher_run"] = cfg["name"] + "-teacher", cfg["name"], cfg["name"] + "-teacher"
    return tcfg, scfg


# ----------------------------------------------------------------------------- tests
def test_every_shipped_config_loads_typed():
    assert {p.stem for p in SHIPPED} == set(C.STAGE_CONFIGS)
    for p in SHIPPED:
        cfg = C.load_config(p.stem)
        assert isinstance(cfg, C.STAGE_CONFIGS[p.stem]), p.name


@pytest.mark.parametrize("stage,teacher", [("teacher", True), ("baseline-rl", False), ("rarl", False)])
def test_ppo_stages_resolve_to_the_untyped_values(stage, teacher):
    old, new = _old_table(stage), C.load_config(stage)
    assert _new_ppo_stage(new, teacher) == _old_ppo_stage(old, teacher)
    if stage == "rarl":
        ac = old["adversary"]
        assert (new.iterations, new.adversary.lr, new.adversary.ent_coef, new.adversary.steps_per_phase,
                new.adversary.p_none) == (int(old["iterations"]), float(ac["lr"]), float(ac["ent_coef"]),
                                          int(ac["steps_per_phase"]), float(ac["p_none"]))
        assert (new.env.attack_start, new.env.max_attack_s) == (
            tuple(old["env"].get("attack_start", (2.0, 10.0))), old["env"].get("max_attack_s"))


def test_student_resolves_to_the_untyped_values_and_builds_the_same_network():
    old, new = _old_table("student"), C.load_config("student")
    assert _new_student(new) == _old_student(old)
    teacher = models.TeacherVAE(128, corrected=True)
    sc = old["student"]
    torch.manual_seed(5)
    before = models.TrackingStudent(int(sc["hidden"]), teacher.latent, float(sc["delta_gain"]), teacher.hidden,
                                    lagged_actions=bool(sc.get("action_lags", 0)),
                                    gps_velocity=bool(sc.get("gps_velocity", False)),
                                    attack_gate=bool(sc.get("attack_gate", False)),
                                    evidence=bool(sc.get("evidence", False)))
    torch.manual_seed(5)
    after = new_student(new.student, teacher)
    assert after.arch() == before.arch()
    a, b = after.state_dict(), before.state_dict()
    assert set(a) == set(b)
    for k in a:
        if not k.startswith("teacher."):  # the frozen copy of the teacher is loaded from it
            torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)


def test_hrp_resolves_to_the_untyped_values():
    old, new = _old_table("hrp"), C.load_config("hrp")
    cc, tc, sw = old["critic_data"], old["critic"], old["switch"]
    ev = old.get("final_eval", {"episodes": 6, "seed": 10_000})
    assert (new.name, new.seed, new.task_run) == (old["name"], int(old["seed"]), old["task_run"])
    assert new.env.kwargs() == _old_env_kwargs(old["env"])
    assert (new.critic_data.episodes, new.critic_data.horizon, new.critic_data.tilt_limit, new.critic_data.away_m,
            new.critic_data.noise) == (int(cc["episodes"]), int(cc["horizon"]), float(cc["tilt_limit"]),
                                       float(cc["away_m"]), tuple(float(x) for x in cc["noise"]))
    assert (new.critic.hidden, new.critic.lr, new.critic.epochs, new.critic.batch, new.critic.threshold) == (
        int(tc["hidden"]), float(tc["lr"]), int(tc["epochs"]), int(tc["batch"]), float(tc.get("threshold", 0.5)))
    assert new.critic.target_false_alarm == (float(tc["target_false_alarm"]) if "target_false_alarm" in tc else None)
    assert asdict(new.switch) == dict(sw)
    assert (new.final_eval.episodes, new.final_eval.seed) == (int(ev["episodes"]), int(ev["seed"]))


@pytest.mark.parametrize("stage", ["zs-gps", "zs-gyro"])
def test_zero_shot_stages_resolve_to_the_untyped_composition(stage):
    old_t, old_s = _old_zero_shot(stage)
    new_t, new_s = C.zero_shot_configs(C.load_config(stage), f"{stage}.toml")
    assert _new_ppo_stage(new_t, True) == _old_ppo_stage(old_t, True)
    assert _new_student(new_s) == _old_student(old_s)


def test_env_config_defaults_are_the_envs():
    sig = inspect.signature(GoalReachEnv).parameters
    assert C.EnvConfig().kwargs() == {k: sig[k].default for k in C.settings(C.EnvConfig)}
    assert set(sig) - C.settings(C.EnvConfig) == {"reward", "bounds"}  # not settable from TOML


def _refusal(stage: str, table: dict) -> str:
    with pytest.raises(C.ConfigError) as e:
        C.stage_config(stage, table, f"{stage}.toml")
    assert "\n" not in str(e.value)
    return str(e.value)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_unknown_keys_are_refused_naming_key_and_file(path):
    stage = path.stem
    table = _raw(stage)
    msg = _refusal(stage, {**table, "timestepz": 1})
    assert path.name in msg and "'timestepz'" in msg
    section = next(k for k, v in table.items() if isinstance(v, dict))
    nested = copy.deepcopy(table)
    nested[section]["hiden"] = 1
    msg = _refusal(stage, nested)
    assert f"{path.name} [{section}]" in msg and "'hiden'" in msg


def test_refusals_name_what_is_wrong():
    t = _raw("student")
    t["student"]["action_lags"] = 1
    assert "renamed: lagged_actions" in _refusal("student", t)
    t = _raw("student")
    t["train"]["weights"]["gps_vell"] = 1.0
    assert "student.toml [train.weights]: unknown key 'gps_vell'" in _refusal("student", t)
    t = _raw("student")
    del t["student"]["hidden"]
    assert "missing key 'hidden'" in _refusal("student", t)
    t = _raw("teacher")
    t["ppo"]["n_steps"] = "1024"
    assert "n_steps must be int" in _refusal("teacher", t)
    t = _raw("teacher")
    t["vec"]["kind"] = "subprocess"
    assert "kind must be one of 'dummy', 'subproc'" in _refusal("teacher", t)
    t = _raw("student")
    t["student"]["lagged_actions"] = False
    assert "gps_velocity needs lagged_actions" in _refusal("student", t)
    t = _raw("zs-gps")
    t["student"]["iteration"] = 3
    assert "zs-gps.toml [student]: unknown key 'iteration'" in _refusal("zs-gps", t)


def test_overrides_are_checked_and_win_in_zero_shot_stages():
    with pytest.raises(C.ConfigError, match="'ppo'"):
        C.load_config("student", overrides={"ppo": {"n_steps": 8}})
    zs = C.load_config("zs-gps")
    t, s = C.zero_shot_configs(zs, "zs-gps.toml", {"iterations": 5, "ppo": {"n_steps": 8}, "env": {"episode_s": 9.0}})
    assert s.iterations == 5 and t.ppo.n_steps == 8 and t.env.episode_s == s.env.episode_s == 9.0
    assert t.env.families == s.env.families == ("gps",)
    with pytest.raises(C.ConfigError, match="'bogus'"):
        C.zero_shot_configs(zs, "zs-gps.toml", {"bogus": 1})


def test_env_settings_from_a_dict_are_checked():
    assert C.env_config({"attack": "none", "episode_s": 5}) == replace(C.EnvConfig(), attack="none", episode_s=5.0)
    with pytest.raises(C.ConfigError, match="'episode_len'"):
        C.env_config({"episode_len": 5})


def test_cli_refuses_a_misspelt_config_in_one_line(tmp_path):
    bad = tmp_path / "teacher.toml"
    bad.write_text(C.config_path("teacher").read_text().replace("n_epochs", "n_epoch"))
    r = subprocess.run([str(Path(sys.executable).parent / "armor-mav"), "train", "teacher", "--config", str(bad),
                        "--runs", str(tmp_path / "runs")], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "teacher.toml [ppo]: unknown key 'n_epoch'" in lines[0]
    assert not (tmp_path / "runs").exists()
    r = subprocess.run([str(Path(sys.executable).parent / "armor-mav"), "train", "teacher", "--iterations", "3",
                        "--runs", str(tmp_path / "runs")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--iterations applies to" in r.stderr
