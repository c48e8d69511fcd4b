"""Typed training configs: every TOML file in ``training/configs`` loads into one of these dataclasses.

A key the dataclass does not have is refused (one line naming the key and the file, see
:mod:`training.toml_tables`), so a misspelt setting cannot silently fall back to a default. Defaults are
those the stages used before the configs were typed; a setting without a default must be in the file.
The string under each field says what it holds. Sections ([env], [ppo], ...) are nested dataclasses;
``load_config`` builds the one of a stage.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from training.toml_tables import ConfigError, check_keys, from_table, read_toml, settings

CONFIG_DIR = Path(__file__).resolve().parent / "configs"

# Keys that were renamed or removed: the hint given when an old config uses one.
RENAMED_KEYS = {"action_lags": "renamed: lagged_actions = true",
                "integrate_velocity": "removed (the option was never shipped)"}


def config_path(path_or_stage: str | Path) -> Path:
    """A config file: a path, or a stage name looked up in ``training/configs``."""
    p = Path(path_or_stage)
    return CONFIG_DIR / f"{path_or_stage}.toml" if not p.suffix else p


# ----------------------------------------------------------------------------- sections
@dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """The ``armor/GoalReach-v0`` keyword arguments (``training.env.GoalReachEnv``; same defaults)."""

    attack: str | tuple[str, ...] | None = None
    """None: draw an attack (or none) per episode; 'none', a family, families, or a scenario file."""
    injection: str = "estimator"
    """where attacks act: the autopilot's estimator, only O_t, or either, drawn per flight."""
    airframe: str = "x500"
    """the simulated vehicle."""
    episode_s: float = 80.0
    """episode length (s)."""
    attack_start: tuple[float, float] = (2.0, 10.0)
    """range the attack start is drawn from (s)."""
    max_attack_s: float | None = None
    """longest drawn attack (s); None: the attack table's limit."""
    goal_distance: tuple[float, float] = (5.0, 20.0)
    """range the goal's horizontal distance is drawn from (m)."""
    families: tuple[str, ...] | None = None
    """attack families drawn from (repeat one to draw it more often); None: all of simulator.attacks."""
    p_no_attack: float | None = None
    """probability of an attack-free episode; None: 1 / (number of families + 1)."""
    setpoint_base: str = "telemetry"
    """action = offset from the reported estimate (telemetry) or from the one the autopilot flies on."""

    def kwargs(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True, kw_only=True)
class VecConfig:
    n_envs: int = 2
    """parallel envs PPO collects from."""
    kind: Literal["dummy", "subproc"] = "dummy"
    """DummyVecEnv (in this process) or SubprocVecEnv."""


@dataclass(frozen=True, kw_only=True)
class PpoConfig:
    """stable_baselines3.PPO arguments."""

    learning_rate: float
    """Adam step size."""
    n_steps: int
    """steps collected per env between updates."""
    batch_size: int
    """minibatch size."""
    n_epochs: int
    """passes over each rollout."""
    gamma: float
    """discount."""
    gae_lambda: float
    """GAE lambda."""
    clip_range: float
    """PPO ratio clip."""
    ent_coef: float
    """entropy bonus weight."""
    vf_coef: float
    """value loss weight."""
    max_grad_norm: float
    """gradient norm clip."""


@dataclass(frozen=True, kw_only=True)
class PolicyConfig:
    """SB3 actor-critic network."""

    pi: tuple[int, ...]
    """actor hidden layer widths."""
    vf: tuple[int, ...]
    """critic hidden layer widths."""
    activation: Literal["tanh", "relu"] = "tanh"
    """hidden activation of actor and critic."""
    log_std_init: float = 0.0
    """initial log standard deviation of the action distribution."""
    ortho_init: bool = True
    """SB3's orthogonal initialisation."""


@dataclass(frozen=True, kw_only=True)
class TeacherPolicyConfig(PolicyConfig):
    """Stage I: the teacher VAE is the policy's features extractor."""

    encoder_hidden: int
    """teacher VAE width."""
    latent: int
    """latent size (the policy reads mu and sigma, twice this)."""
    corrected_input: bool = False
    """encoder reads O_t minus X_t's bias block in place of O_t (models.TeacherVAE ``corrected``)."""


@dataclass(frozen=True, kw_only=True)
class ObsPolicyConfig(PolicyConfig):
    """baseline-RL / RARL: the policy reads scaled O_t, optionally through a feature MLP."""

    body_hidden: int = 0
    """width of the feature MLP on O_t (models.ObsBody); 0: none, the policy reads O_t itself."""
    body_out: int | None = None
    """the feature MLP's output size (needed with body_hidden)."""

    def __post_init__(self) -> None:
        if self.body_hidden and self.body_out is None:
            raise ValueError("body_hidden needs body_out")


@dataclass(frozen=True, kw_only=True)
class AuxConfig:
    """Teacher VAE loss weights, added in the same optimiser step as PPO's."""

    recon: float
    """reconstruction of s_t."""
    kl: float
    """KL divergence of the latent."""
    attack: float
    """attack-type classification."""


@dataclass(frozen=True, kw_only=True)
class CheckpointConfig:
    every: int = 0
    """save a PPO checkpoint every this many steps; 0: only at the end."""


@dataclass(frozen=True, kw_only=True)
class FinalEvalConfig:
    """The short deterministic check flown after training."""

    episodes: int = 6
    """flights."""
    seed: int = 10_000
    """seed of the first flight (the others follow)."""


# ----------------------------------------------------------------------------- stages
@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """What every stage's config has."""

    name: str
    """run name: outputs go to runs/<name>/."""
    seed: int
    """seed of the run: network initialisation, flights, minibatches."""


@dataclass(frozen=True, kw_only=True)
class PpoStageConfig(RunConfig):
    """A PPO stage on raw O_t: baseline-RL."""

    timesteps: int
    """training budget (env steps)."""
    env: EnvConfig
    """the training env."""
    ppo: PpoConfig
    """PPO hyperparameters."""
    policy: ObsPolicyConfig
    """the networks."""
    vec: VecConfig = field(default_factory=VecConfig)
    """vectorised envs."""
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    """PPO checkpoints."""
    final_eval: FinalEvalConfig = field(default_factory=FinalEvalConfig)
    """the check after training."""


@dataclass(frozen=True, kw_only=True)
class TeacherConfig(PpoStageConfig):
    """Stage I: teacher VAE on s_t = <O_t, X_t> trained jointly with a PPO policy on its latent."""

    policy: TeacherPolicyConfig
    """the networks, the teacher VAE among them."""
    aux: AuxConfig
    """teacher VAE loss weights."""


@dataclass(frozen=True, kw_only=True)
class AdversaryConfig:
    """RARL's attack-choosing adversary."""

    lr: float
    """Adam step size."""
    ent_coef: float
    """entropy bonus weight."""
    steps_per_phase: int
    """policy-gradient steps after each protagonist phase."""
    p_none: float
    """probability of an attack-free episode."""


@dataclass(frozen=True, kw_only=True)
class RarlConfig(PpoStageConfig):
    """RARL: a PPO protagonist on raw O_t alternating with an attack-choosing adversary."""

    iterations: int
    """protagonist / adversary alternations."""
    adversary: AdversaryConfig
    """the adversary."""


@dataclass(frozen=True, kw_only=True)
class StudentConfig:
    """The stage II student network (models.StudentLSTM or models.TrackingStudent)."""

    kind: Literal["lstm", "tracking"] = "lstm"
    """'lstm': StudentLSTM; 'tracking': TrackingStudent (estimates X_t, latent through the teacher)."""
    hidden: int
    """LSTM width."""
    delta_gain: float
    """input = [O_t, delta_gain * (O_t - O_{t-1}), ...], OBS_SCALE-scaled."""
    use_action: bool = False
    """lstm: the previous action is an input too (the tracking student always reads it)."""
    lagged_actions: bool = False
    """tracking: a linear path from the last half second of actions into X_hat."""
    gps_velocity: bool = False
    """tracking: a GPS velocity-offset head, integrated into the position offset (needs lagged_actions)."""
    attack_gate: bool = False
    """tracking: X_hat scaled by a learned gate (exactly X_t = 0 when shut)."""
    evidence: bool = False
    """tracking: the step input also carries the E_t features (armor_mav.evidence.evidence_features)."""

    def __post_init__(self) -> None:
        if self.kind == "lstm" and (self.lagged_actions or self.gps_velocity or self.attack_gate or self.evidence):
            raise ValueError("lagged_actions, gps_velocity, attack_gate and evidence need kind = 'tracking'")
        if self.kind == "tracking" and self.use_action:
            raise ValueError("use_action is for kind = 'lstm' (the tracking student always reads the action)")
        if self.gps_velocity and not self.lagged_actions:
            raise ValueError("gps_velocity needs lagged_actions = true")


@dataclass(frozen=True, kw_only=True)
class LossWeights:
    """Weights of the stage II loss terms."""

    latent: float
    """||l - l_bar||^2, the student's latent against the teacher's."""
    action: float
    """||pi(l) - pi(l_bar)||^2."""
    attack: float
    """attack-type classification."""
    recon: float
    """reconstruction of the true (unspoofed) O_t."""
    offset: float = 0.0
    """tracking: the GPS position-offset estimate against X_t's."""
    vel_offset: float = 0.0
    """tracking: the velocity-offset estimate against X_t's."""
    priv: float = 0.0
    """tracking: the whole X_t estimate."""
    gps_vel: float = 0.0
    """tracking with gps_velocity: the GPS velocity-offset head."""


@dataclass(frozen=True, kw_only=True)
class StudentTrainConfig:
    """Optimisation of the student on the DAgger buffer."""

    lr: float
    """Adam step size."""
    epochs_per_iter: int
    """passes over the buffer per DAgger iteration."""
    batch_episodes: int
    """flights per minibatch."""
    tbptt: int
    """truncated back-propagation chunk (steps)."""
    buffer_episodes: int
    """the DAgger aggregate: this many most recent flights."""
    grad_clip: float
    """gradient norm clip."""
    weights: LossWeights
    """loss term weights."""


@dataclass(frozen=True, kw_only=True)
class StudentStageConfig(RunConfig):
    """Stage II: the student distilled from the stage I teacher (DAgger)."""

    teacher_run: str
    """the teacher: runs/<teacher_run>/model.pt."""
    iterations: int
    """DAgger iterations."""
    episodes_per_iter: int
    """flights per DAgger iteration."""
    action_noise: float
    """Gaussian noise added to the executed action (state coverage)."""
    teacher_drives_iters: int = 1
    """the first iterations fly on the teacher's latent."""
    val_episodes: int = 4
    """held-out teacher-driven flights on which the latent error is tracked."""
    env: EnvConfig
    """the env of the DAgger flights."""
    student: StudentConfig
    """the student network."""
    train: StudentTrainConfig
    """its optimisation."""


@dataclass(frozen=True, kw_only=True)
class CriticDataConfig:
    """HRP's safety-critic data: flights of the task policy."""

    episodes: int
    """flights."""
    noise: tuple[float, ...]
    """action noise per flight, cycled."""
    horizon: int
    """steps: label = an unsafe event within the horizon."""
    tilt_limit: float
    """true tilt counted as unsafe (rad)."""
    away_m: float
    """true distance to the goal growing by more than this over the horizon is unsafe (m)."""


@dataclass(frozen=True, kw_only=True)
class CriticConfig:
    """HRP's safety critic and its fit."""

    hidden: int
    """MLP width."""
    lr: float
    """Adam step size."""
    epochs: int
    """passes over the data."""
    batch: int
    """minibatch size."""
    threshold: float = 0.5
    """lowest risk threshold considered."""
    target_false_alarm: float | None = None
    """raise the threshold until this fraction of held-out safe steps would trigger; None: keep it."""


@dataclass(frozen=True, kw_only=True)
class SwitchConfig:
    """When HRP hands control to the PID hold and back."""

    threshold: float | Literal["auto"]
    """risk above this -> PID hold; 'auto': the critic's tuned threshold."""
    release: float
    """back to the task policy after hold_steps steps below this (with threshold 'auto': threshold / 2)."""
    hold_steps: int
    """steps below release before handing back."""


@dataclass(frozen=True, kw_only=True)
class HrpConfig(RunConfig):
    """HRP: baseline-RL's task policy + the autopilot's PID hold, switched by a learned safety critic."""

    task_run: str
    """the task policy: runs/<task_run>/model.pt (a baseline-RL run)."""
    env: EnvConfig
    """the env of the critic-data flights and the check."""
    critic_data: CriticDataConfig
    """the critic's data."""
    critic: CriticConfig
    """the critic."""
    switch: SwitchConfig
    """the switch."""
    final_eval: FinalEvalConfig = field(default_factory=FinalEvalConfig)
    """the check after training."""


@dataclass(frozen=True, kw_only=True)
class ZeroShotConfig(RunConfig):
    """Stages I + II on a subset of attacks: overrides of teacher.toml and student.toml. ``name`` is the
    student's run (the teacher's is <name>-teacher), ``seed`` that of both stages."""

    env: dict = field(default_factory=dict)
    """[env] keys merged over the teacher's and the student's [env]."""
    teacher: dict = field(default_factory=dict)
    """top-level keys of teacher.toml replaced."""
    student: dict = field(default_factory=dict)
    """top-level keys of student.toml replaced."""

    def check(self, source: str) -> None:
        """Refuse override keys the teacher's or the student's config does not have."""
        check_keys(EnvConfig, self.env, f"{source} [env]", RENAMED_KEYS)
        check_keys(TeacherConfig, self.teacher, f"{source} [teacher]", RENAMED_KEYS)
        check_keys(StudentStageConfig, self.student, f"{source} [student]", RENAMED_KEYS)


STAGE_CONFIGS: dict[str, type] = {"teacher": TeacherConfig, "student": StudentStageConfig,
                                  "baseline-rl": PpoStageConfig, "rarl": RarlConfig, "hrp": HrpConfig,
                                  "zs-gps": ZeroShotConfig, "zs-gyro": ZeroShotConfig}


def stage_config(stage: str, table: dict, source: str):
    """The typed config of ``stage`` from its TOML tables; ``source`` names the file in errors."""
    cfg = from_table(STAGE_CONFIGS[stage], table, source, RENAMED_KEYS)
    if isinstance(cfg, ZeroShotConfig):
        cfg.check(source)
    return cfg


def env_config(env: EnvConfig | dict) -> EnvConfig:
    """An :class:`EnvConfig`, from itself or from a dict of env keyword arguments."""
    return env if isinstance(env, EnvConfig) else from_table(EnvConfig, env, "env settings")


def merge(base: dict, over: dict) -> dict:
    """``base`` updated by ``over``, recursing into tables."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(stage: str, path: str | Path | None = None, overrides: dict | None = None):
    """The typed config of ``stage`` from ``path`` (default ``training/configs/STAGE.toml``), with
    ``overrides`` merged into its tables first (nested tables merge)."""
    p = config_path(path or stage)
    return stage_config(stage, merge(read_toml(p), overrides or {}), p.name)


def zero_shot_configs(zs: ZeroShotConfig, source: str,
                      overrides: dict | None = None) -> tuple[TeacherConfig, StudentStageConfig]:
    """The two stages of a zero-shot run: teacher.toml and student.toml with the zero-shot file's
    sections in place, its [env] merged over theirs and its seed; then ``overrides``, each key applied
    to the stage(s) that have it (a key neither has is refused)."""
    overrides = overrides or {}
    unknown = sorted(set(overrides) - settings(TeacherConfig) - settings(StudentStageConfig))
    if unknown:
        raise ConfigError(f"{source}: override key(s) {', '.join(map(repr, unknown))} are settings of neither stage")
    tables = {}
    for part, cls in (("teacher", TeacherConfig), ("student", StudentStageConfig)):
        table = {**read_toml(config_path(part)), **getattr(zs, part)}
        table["env"] = {**table.get("env", {}), **zs.env}
        table["seed"] = zs.seed
        tables[part] = merge(table, {k: v for k, v in overrides.items() if k in settings(cls)})
    tables["teacher"]["name"] = zs.name + "-teacher"
    tables["student"].update(name=zs.name, teacher_run=zs.name + "-teacher")
    return (stage_config("teacher", tables["teacher"], f"teacher.toml (with {source})"),
            stage_config("student", tables["student"], f"student.toml (with {source})"))
