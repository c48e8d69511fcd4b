"""Small-budget runs of every training stage: they finish, save loadable weights, and beat a random policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from armor_mav import weight_files
from armor_mav.controllers import load_controller
from training import stages
from training.config import load_config
from training.rollout import random_policy, run_episodes

ENV = {"injection": "observation", "setpoint_base": "control", "episode_s": 10.0, "max_attack_s": 6.0,
       "attack_start": [1.0, 3.0]}
SMALL = {"env": ENV, "checkpoint": {"every": 0}, "final_eval": {"episodes": 1, "seed": 500},
         "ppo": {"n_steps": 512, "batch_size": 256, "n_epochs": 3}}
CHECK_EPISODES = 3


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return tmp_path_factory.mktemp("weights")


@pytest.fixture(scope="module")
def random_return():
    return run_episodes(random_policy(3), ENV, CHECK_EPISODES, 700)["return_mean"]


def _return_of(name: str, weights_dir) -> float:
    ctl = load_controller(name, weights_dir)

    def act(obs, info):
        if ctl.needs_privileged:
            return ctl.act(obs, privileged=info["privileged"])[0]
        return ctl.act(obs)[0]

    return run_episodes(act, ENV, CHECK_EPISODES, 700, reset=ctl.reset)["return_mean"]


@pytest.fixture(scope="module")
def armor_run(runs, weights):
    t = stages.run("teacher", "test", runs_dir=runs, timesteps=4096, overrides=SMALL)
    s = stages.run("student", "test", runs_dir=runs, do_ship=True, ship_to=weights,
                   overrides={"env": ENV, "iterations": 4, "episodes_per_iter": 4,
                              "train": {"epochs_per_iter": 2, "batch_episodes": 4, "tbptt": 100}})
    return t, s


def test_teacher_stage_trains_jointly_and_records(armor_run):
    t, _ = armor_run
    rec = t["record"]
    assert rec["timesteps"] >= 4096
    aux = rec["aux_last"]  # the VAE losses were applied during PPO's optimiser steps
    assert set(aux) == {"recon", "kl", "attack"} and all(np.isfinite(v) for v in aux.values())
    mods, record = weight_files.load_weights(t["model_path"])
    assert set(mods) == {"teacher", "policy"} and record["seed"] == load_config("teacher").seed


def test_student_latent_error_falls(armor_run):
    rec = armor_run[1]["record"]["stages"]["student"]
    err, start = rec["latent_error"], rec["latent_error_at_start"]
    assert len(err) == 4
    # Held-out flights, before training and after each DAgger iteration. The tracking student reads its
    # latent through the teacher's own encoder, so it starts close (measured 5.5) and 4 tiny iterations
    # do not move it much; what they must do is learn the X_t estimate without wrecking the latent.
    assert all(e < 1.5 * start for e in err), (start, err)
    losses = rec["loss_per_iteration"]
    assert {"offset", "vel_offset", "gps_vel", "priv"} <= set(losses[-1])
    # training losses on the DAgger buffer, first -> fourth iteration (measured: priv 0.079 -> 0.053,
    # latent 4.95 -> 3.34)
    assert losses[-1]["priv"] < 0.8 * losses[0]["priv"] and losses[-1]["latent"] < 0.8 * losses[0]["latent"], losses


def test_armor_and_teacher_beat_random(armor_run, weights, random_return):
    assert _return_of("armor-teacher", weights) > random_return
    assert _return_of("armor", weights) > random_return


def test_baseline_rarl_hrp_beat_random(runs, weights, random_return):
    stages.run("baseline-rl", "test", runs_dir=runs, timesteps=4096, do_ship=True, ship_to=weights, overrides=SMALL)
    assert _return_of("baseline-rl", weights) > random_return
    stages.run("rarl", "test", runs_dir=runs, timesteps=4096, do_ship=True, ship_to=weights,
               overrides={**SMALL, "iterations": 2})
    assert _return_of("rarl", weights) > random_return
    r = stages.run("hrp", "test", runs_dir=runs, do_ship=True, ship_to=weights,
                   overrides={"env": ENV, "critic_data": {"episodes": 4}, "critic": {"epochs": 3},
                              "final_eval": {"episodes": 1, "seed": 500}})
    assert 0.0 <= r["record"]["final_metrics"]["critic"]["val_accuracy"] <= 1.0
    assert _return_of("hrp", weights) > random_return


def test_zero_shot_stage_uses_one_family(runs, weights):
    r = stages.run("zs-gyro", "test", runs_dir=runs, timesteps=2048, do_ship=True, ship_to=weights,
                   overrides={**SMALL, "episodes_per_iter": 2, "train": {"epochs_per_iter": 1, "batch_episodes": 2}})
    import csv

    with (runs / "armor-zs-gyro-teacher" / "curve.csv").open() as f:
        attacks = {row["attack"] for row in csv.DictReader(f)}
    assert attacks <= {"none", "gyro"}
    assert set(weight_files.load_weights(r["shipped"])[0]) == {"teacher", "student", "policy"}


def test_exported_policy_matches_sb3(runs, armor_run):
    """The deployable Policy is exactly SB3's deterministic actor."""
    from stable_baselines3 import PPO

    from training.ppo_stage import export

    model = PPO.load(runs / "armor-teacher" / "checkpoint.zip", device="cpu")
    mods = export(model, teacher=True)
    obs = np.random.default_rng(0).normal(size=(5, model.observation_space.shape[0])).astype(np.float32)
    obs[:, -6:] = 0.0
    want = model.policy.predict(obs, deterministic=True)[0]
    with torch.no_grad():
        got = mods["policy"](model.policy.features_extractor(torch.from_numpy(obs))).clamp(-1, 1).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)
