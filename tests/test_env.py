"""The gymnasium env: registration, checker, contract, attacks, vectorisation."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import training  # noqa: F401  (registers armor/GoalReach-v0)
from armor_mav import observation as oc
from simulator.attacks import ScenarioError
from training.env import GoalReachEnv


def test_env_checker_passes():
    env = gym.make("armor/GoalReach-v0")
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_observation_contract_and_info():
    env = gym.make("armor/GoalReach-v0", attack="gps", attack_start=(0.5, 0.6))
    obs, info = env.reset(seed=1)
    assert obs.shape == (oc.OBS_DIM,) and obs.dtype == np.float32
    goal = env.unwrapped.goal
    assert np.allclose(obs[:3], env.unwrapped.sim.estimate.pos - goal, atol=1e-5)
    for _ in range(150):
        obs, r, term, trunc, info = env.step(np.zeros(3, np.float32))
    x = info["privileged"]
    assert x.shape == (oc.PRIV_DIM,)
    mask = x[oc.SENSOR_MASK_SLICE]
    assert mask[oc.SENSORS.index("gps")] == 1.0 and mask.sum() == 1.0  # GPS is the attacked sensor
    assert np.all(x[oc.CORRUPTED_SLICE][:6] == 1.0)  # position and velocity corrupted
    sim = env.unwrapped.sim
    # estimator injection: X_t's bias is the estimate error the spoof caused (estimate minus truth)
    assert np.allclose(x[oc.BIAS_POS_SLICE], sim.estimate.pos - sim.truth.pos, atol=1e-5)
    assert np.allclose(x[oc.BIAS_VEL_SLICE], sim.estimate.vel - sim.truth.vel, atol=1e-5)
    assert np.linalg.norm(x[oc.BIAS_POS_SLICE]) > 0.5  # metres
    assert x[oc.ELAPSED_INDEX] > 0 and x[oc.REMAINING_INDEX] > 0  # elapsed and remaining time
    assert info["attack_label"][oc.ATTACK_CLASSES.index("gps")] == 1.0
    # the observation is spoofed, the ground-truth observation is not
    assert np.linalg.norm(obs[:3] - info["true_obs"][:3]) > 0.5
    env.close()


def test_estimator_injection_aftermath_keeps_gps_marked_until_the_estimator_recovers():
    """A 12 m GPS jump that stops: the estimator gates the jump back, so the estimate stays off for its reset
    timeout; X_t keeps marking GPS with the estimate error through that aftermath, then returns to zero."""
    from simulator.attacks import AttackSchedule, make_attack

    env = gym.make("armor/GoalReach-v0", attack="none", episode_s=40.0)
    u = env.unwrapped
    u.forced_schedule = AttackSchedule([make_attack("gps-stair", start=1.0, duration=10.0, magnitude=12.0,
                                                    step=12.0, period=20.0)])
    env.reset(seed=3)
    seen = []
    for _ in range(int(25 * 30)):
        _, _, term, trunc, info = env.step(np.zeros(3, np.float32))
        seen.append((u.sim.time, bool(info["attack_active"]), info["privileged"][oc.SENSOR_MASK_SLICE][0],
                     float(np.linalg.norm(info["privileged"][oc.BIAS_POS_SLICE]))))
    after = [s for s in seen if s[0] > 11.5 and not s[1]]
    assert after and after[0][2] == 1.0 and after[0][3] > 3.0  # just after the spoof: still marked, still off
    assert seen[-1][2] == 0.0 and seen[-1][3] == 0.0  # recovered: X_t is zero again
    env.close()


def test_pid_reaches_goal_without_attack_and_reward_is_eq2():
    env = gym.make("armor/GoalReach-v0", attack="none", episode_s=30.0)
    obs, _ = env.reset(seed=4)
    rewards = []
    while True:
        obs, r, term, trunc, info = env.step(oc.action_towards(obs))
        rewards.append(r)
        if term or trunc:
            break
    assert not info["crashed"] and info["success_0p5m"]
    assert len(rewards) == 30 * 30
    assert 0.9 < rewards[-1] <= 1.0  # near the goal, hovering: R_goal exp(-lambda d) minus tiny penalties
    env.close()


def test_crash_terminates_with_penalty():
    env = gym.make("armor/GoalReach-v0", attack="none")
    env.reset(seed=0)
    env.unwrapped.sim.autopilot.disarm(force=True)
    for _ in range(200):
        _, r, term, trunc, info = env.step(np.zeros(3, np.float32))
        if term:
            break
    assert term and info["crashed"] and r < -50
    env.close()


@pytest.mark.parametrize("spec,active", [("none", ()), ("gyro", ("gyro",)), (["gps", "accel"], ("gps", "accel")),
                                         ("gps-stair", ("gps",))])
def test_attack_argument(spec, active):
    env = gym.make("armor/GoalReach-v0", attack=spec, attack_start=(0.2, 0.3))
    env.reset(seed=2)
    for _ in range(15):
        *_, info = env.step(np.zeros(3, np.float32))
    assert info["attack_active"] == active
    env.close()


def test_scenario_file_and_bad_attack(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text("[[attack]]\nfamily = 'mag'\nmagnitude = 30.0\nstart = 0.1\nduration = 5.0\n")
    env = gym.make("armor/GoalReach-v0", attack=str(p))
    env.reset(seed=0)
    for _ in range(10):
        *_, info = env.step(np.zeros(3, np.float32))
    assert info["attack_active"] == ("mag",)
    with pytest.raises(ScenarioError):
        gym.make("armor/GoalReach-v0", attack="laser")


def test_same_seed_same_episode():
    outs = []
    for _ in range(2):
        env = gym.make("armor/GoalReach-v0")
        obs, _ = env.reset(seed=123)
        for _ in range(30):
            obs, *_ = env.step(np.full(3, 0.3, np.float32))
        outs.append(obs)
        env.close()
    assert np.array_equal(outs[0], outs[1])


@pytest.mark.parametrize("vec", ["dummy", "subproc"])
def test_runs_under_sb3_vectorised_envs(vec):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    cls = DummyVecEnv if vec == "dummy" else SubprocVecEnv
    # "module:id" makes each subprocess import `training`, which registers the env
    venv = make_vec_env("training:armor/GoalReach-v0", n_envs=2, seed=0, vec_env_cls=cls,
                        env_kwargs={"episode_s": 1.0})
    obs = venv.reset()
    assert obs.shape == (2, oc.OBS_DIM)
    dones = 0
    for _ in range(40):
        obs, r, done, info = venv.step(np.zeros((2, 3), np.float32))
        dones += int(done.sum())
    assert dones >= 2  # 30-step episodes reset automatically
    venv.close()


def test_mixed_injection_draws_both_settings_per_flight():
    env = GoalReachEnv(attack="gps", injection="mixed", episode_s=2.0)
    try:
        seen = set()
        for k in range(12):
            env.reset(seed=k)
            seen.add(env.sim.injection)
            env.step(env.action_space.sample())
        assert seen == {"estimator", "observation"}
    finally:
        env.close()
    with pytest.raises(ValueError, match="injection"):
        GoalReachEnv(injection="sideways")


def test_privileged_layout_is_pinned():
    """X_t's named blocks are the layout the shipped weights were trained on: they must not move."""
    assert {k: (s.start, s.stop) for k, s in oc.PRIV_BLOCKS.items()} == {
        "sensor_mask": (0, 5), "corrupted_mask": (5, 17), "bias": (17, 29), "accel_bias": (29, 32),
        "elapsed": (32, 33), "remaining": (33, 34)}
    assert oc.PRIV_DIM == 34 and oc.PRIV_SCALE.shape == (34,) and (oc.ELAPSED_INDEX, oc.REMAINING_INDEX) == (32, 33)
    assert oc.OBS_FIELDS[oc.OBS_POS] == ("x", "y", "z") and oc.OBS_FIELDS[oc.OBS_VEL] == ("vx", "vy", "vz")
    assert oc.OBS_FIELDS[oc.OBS_ATT] == ("roll", "pitch", "yaw") and oc.OBS_FIELDS[oc.OBS_RATES] == ("p", "q", "r")
    assert set(oc.CORRUPTS) == set(oc.ALERT_NAMES) == set(oc.SENSORS)
    assert oc.CORRUPTS["mag"] == (oc.OBS_YAW,) and oc.CORRUPTS["flow"] == (3, 4)
