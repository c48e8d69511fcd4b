"""``armor/GoalReach-v0``: reach a random 3D goal while sensors may be spoofed.

Observation O_t and privileged X_t come from the observation contract
(``armor_mav.observation``). The action is a bounded position-setpoint offset handed to
the emulated autopilot, which flies it with its cascaded PID on its own estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from armor_mav import observation as oc
from armor_mav.evidence import evidence_from_simulation
from simulator.attacks import EVALUATION_ONLY, FAMILIES, AttackSchedule, ScenarioError, load_scenario, sample_attack
from simulator.autopilot import Mode, PositionTarget
from simulator.world import INJECTIONS, Simulation


@dataclass(frozen=True)
class RewardConfig:
    """Coefficients of the paper's Eq. 2 (plus a crash penalty, which Eq. 2 leaves open).

    r_t = R_goal exp(-lambda ||p_t - g||) - alpha ||p_t - p_{t-1}|| - beta tilt_t
          - gamma ||a_t - a_{t-1}||^2
    """

    r_goal: float = 1.0
    lam: float = 0.25  # 1/m
    alpha: float = 0.05  # per metre moved in one step
    beta: float = 0.2  # per rad of tilt
    gamma: float = 0.02  # per unit^2 action change
    crash_penalty: float = 100.0


@dataclass(frozen=True)
class Bounds:
    """The safety bounds whose violation is a crash (true state)."""

    min_alt: float = 0.3  # m: lower is a ground impact when airborne
    max_alt: float = 40.0
    max_xy: float = 80.0  # m from the start
    max_tilt: float = 1.2  # rad


AttackArg = str | list | tuple | None


def parse_attack(attack: AttackArg) -> list[str] | Path | None:
    """Normalise the env's ``attack`` argument: None (sample), [] (none), families, or a file."""
    if attack is None:
        return None
    if isinstance(attack, str):
        if attack == "none":
            return []
        if attack in FAMILIES:
            return [attack]
        if attack.endswith(".toml") or Path(attack).is_file():
            return Path(attack)
        if "+" in attack:
            return parse_attack(attack.split("+"))
        raise ScenarioError(
            f"unknown attack {attack!r}: use 'none', a family ({', '.join(FAMILIES)}), "
            "a list of families, or a scenario file"
        )
    fams = list(attack)
    for f in fams:
        if f not in FAMILIES:
            raise ScenarioError(f"unknown attack family {f!r}; expected one of {', '.join(FAMILIES)}")
    return fams


# Estimator injection: after a GPS spoof stops, its aftermath lasts until the estimator has accepted the true
# fix for AFTERMATH_ACCEPTED_S, and at most AFTERMATH_MAX_S (beyond the estimator's 5 s reset timeout).
AFTERMATH_MAX_S = 8.0
AFTERMATH_ACCEPTED_S = 1.0


class GoalReachEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, attack: AttackArg = None, injection: str = "estimator", airframe: str = "x500",
                 episode_s: float = 80.0, attack_start: tuple[float, float] = (2.0, 10.0),
                 max_attack_s: float | None = None, goal_distance: tuple[float, float] = (5.0, 20.0),
                 reward: RewardConfig | None = None, bounds: Bounds | None = None,
                 families: tuple[str, ...] | None = None, p_no_attack: float | None = None,
                 setpoint_base: str = "telemetry") -> None:
        if setpoint_base not in ("telemetry", "control"):
            raise ValueError(f"setpoint_base must be 'telemetry' or 'control', got {setpoint_base!r}")
        # "telemetry": setpoint = reported (possibly spoofed) estimate + offset, as a companion computer does;
        # "control": offset from the estimate the autopilot flies on, as in gym-pybullet-drones' PID action
        # (differs only with injection="observation", the paper's setting).
        self.setpoint_base = setpoint_base
        # E_t in info["evidence"] (observation contract) only when a caller sets this: it costs a sixth of a step,
        # and only controllers that read E_t need it (evaluation sets it for them)
        self.with_evidence = False
        # the sensor error model of the simulations it builds (None: the default, simulator.sensors.SensorConfig)
        self.sensor_config = None
        self.attack = parse_attack(attack)
        self.families = tuple(families or (f for f in FAMILIES if f not in EVALUATION_ONLY))
        self.p_no_attack = 1.0 / (len(self.families) + 1) if p_no_attack is None else p_no_attack
        self.injection = injection
        self.airframe = airframe
        self.episode_s = episode_s
        self.attack_start = attack_start
        self.max_attack_s = max_attack_s
        self.goal_distance = goal_distance
        self.reward_cfg = reward or RewardConfig()
        # far goals (beyond the default bounds) widen the geofence so reaching them is not a "crash"
        self.bounds = bounds or Bounds(max_xy=max(Bounds.max_xy, float(goal_distance[1]) + 40.0))
        self.physics_per_step = 8  # 240 Hz physics, 30 Hz control
        self.max_steps = int(round(episode_s * oc.CONTROL_HZ))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (oc.OBS_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (oc.ACTION_DIM,), np.float32)
        if injection not in INJECTIONS + ("mixed",):
            raise ValueError(f"injection must be one of {INJECTIONS + ('mixed',)}, got {injection!r}")
        self.sim: Simulation | None = None
        self._sims: dict[str, Simulation] = {}
        self.goal = np.zeros(3)
        self.forced_schedule: AttackSchedule | None = None  # set by RARL's adversary

    # ------------------------------------------------------------------
    def _schedule(self, rng: np.random.Generator) -> AttackSchedule:
        if self.forced_schedule is not None:
            return self.forced_schedule
        if isinstance(self.attack, Path):
            return load_scenario(self.attack)
        fams = self.attack
        if fams is None:
            if rng.random() < self.p_no_attack:
                fams = []
            else:
                fams = [self.families[int(rng.integers(len(self.families)))]]
        specs = [sample_attack(f, rng, self.attack_start, self.max_attack_s) for f in fams]
        return AttackSchedule(specs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        mode = self.injection
        if mode == "mixed":  # each flight draws where attacks act (a student that must work in both)
            mode = INJECTIONS[int(rng.integers(len(INJECTIONS)))]
        if mode not in self._sims:
            self._sims[mode] = Simulation(self.airframe, seed=int(rng.integers(2**31)), injection=mode,
                                          sensor_config=self.sensor_config)
        self.sim = self._sims[mode]
        alt = float(rng.uniform(4.0, 8.0))
        heading = rng.uniform(0, 2 * math.pi)
        dist = rng.uniform(*self.goal_distance)
        self.goal = np.array([dist * math.cos(heading), dist * math.sin(heading), -rng.uniform(3.0, 12.0)])
        self.schedule = self._schedule(rng)
        self.sim.reset(seed=int(rng.integers(2**31)), airborne_alt=alt, schedule=self.schedule)
        self.sim.autopilot.set_target(PositionTarget(pos=self.sim.truth.pos.copy()))
        self.sim.autopilot.set_mode(Mode.OFFBOARD, self.sim.estimate)
        self.steps = 0
        self._aftermath_s = self._accepted_s = 0.0
        self.prev_action = np.zeros(3)
        self.prev_pos = self.sim.truth.pos.copy()
        self.start_xy = self.sim.truth.pos[:2].copy()
        return self._obs(), self._info(crashed=False)

    def _obs(self) -> np.ndarray:
        e = self.sim.estimate
        return oc.build_observation(e.pos, e.vel, e.euler, e.rates, self.goal)

    def true_obs(self) -> np.ndarray:
        from simulator.rotations import euler_from_matrix

        t = self.sim.truth
        return oc.build_observation(t.pos, t.vel, euler_from_matrix(t.rot), t.rates, self.goal)

    def _track_aftermath(self) -> None:
        """Under estimator injection, after a GPS spoof stops the estimate stays off until the estimator
        accepts the true fix again (it gates a large jump back for its reset timeout): count that window."""
        if "gps" in self.sim.attack_state.active:
            self._aftermath_s, self._accepted_s = AFTERMATH_MAX_S, 0.0
        elif self._aftermath_s > 0.0:
            dt = 1.0 / oc.CONTROL_HZ
            self._aftermath_s -= dt
            self._accepted_s = 0.0 if self.sim.estimate.gps_rejected else self._accepted_s + dt
            if self._accepted_s >= AFTERMATH_ACCEPTED_S:
                self._aftermath_s = 0.0

    def _privileged(self) -> tuple[np.ndarray, np.ndarray]:
        """X_t and the attack label. Under estimator injection X_t's GPS bias is the estimate error the spoof
        caused, during the spoof and its aftermath (``_track_aftermath``); the label marks GPS for both."""
        st, sim = self.sim.attack_state, self.sim
        x, label = oc.build_privileged(st), oc.attack_label(st.active)
        gps_now = "gps" in st.active
        aftermath = not gps_now and self._aftermath_s > 0.0
        if sim.injection == "estimator" and (gps_now or aftermath):
            e, t = sim.estimate, sim.truth
            x = oc.with_estimate_error(x, e.pos, e.vel, t.pos, t.vel, aftermath)
            if aftermath:
                label = oc.attack_label(("gps",))
        return x, label

    def _info(self, crashed: bool) -> dict:
        st = self.sim.attack_state
        dist = math.dist(self.sim.truth.pos.tolist(), self.goal.tolist())
        priv, label = self._privileged()
        info = {
            "true_obs": self.true_obs(),
            "privileged": priv,
            "attack_label": label,
            "attack_active": st.active,
            "distance": dist,
            "crashed": crashed,
            "success_5m": dist <= 5.0 and not crashed,
            "success_0p5m": dist <= 0.5 and not crashed,
        }
        if self.with_evidence:
            info["evidence"] = evidence_from_simulation(self.sim)
        return info

    def _crashed(self) -> bool:
        t, b = self.sim.truth, self.bounds
        alt = -t.pos[2]
        tilt = math.acos(max(-1.0, min(1.0, t.rot[2, 2])))
        off = math.hypot(*(t.pos[:2] - self.start_xy))
        return bool(alt < b.min_alt or t.on_ground or alt > b.max_alt or off > b.max_xy or tilt > b.max_tilt)

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).clip(-1.0, 1.0)
        sim = self.sim
        base = sim.control_estimate if self.setpoint_base == "control" else sim.estimate
        sp = oc.setpoint_from_action(base.pos, a)
        sim.autopilot.set_target(PositionTarget(pos=sp, yaw=0.0))
        sim.step(self.physics_per_step)
        self.steps += 1
        self._track_aftermath()
        crashed = self._crashed()
        t = sim.truth
        c = self.reward_cfg
        pos = t.pos.tolist()
        dist = math.dist(pos, self.goal.tolist())
        tilt = math.acos(max(-1.0, min(1.0, t.rot[2, 2])))
        da = (a - self.prev_action).tolist()
        r = (c.r_goal * math.exp(-c.lam * dist) - c.alpha * math.dist(pos, self.prev_pos.tolist())
             - c.beta * tilt - c.gamma * (da[0] * da[0] + da[1] * da[1] + da[2] * da[2]))
        if crashed:
            r -= c.crash_penalty
        self.prev_action = a
        self.prev_pos = t.pos.copy()
        truncated = self.steps >= self.max_steps
        return self._obs(), float(r), crashed, truncated, self._info(crashed)

    def close(self) -> None:
        for sim in self._sims.values():
            sim.close()
        self._sims.clear()
        self.sim = None
