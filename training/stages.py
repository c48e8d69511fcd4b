"""The training stages behind ``armor-mav train STAGE``: run, save under ``runs/``, optionally ship.

Stage -> what it writes (``runs/<name>/model.pt`` + JSON; ``--ship`` copies into ``armor_mav/weights``):

    teacher      stage I, teacher VAE + policy           runs/armor-teacher
    student      stage II, student LSTM (+ teacher, policy) runs/armor        -> weights/armor.pt
    baseline-rl  PPO on raw O_t                          runs/baseline-rl  -> weights/baseline-rl.pt
    rarl         protagonist vs attack adversary         runs/rarl         -> weights/rarl.pt
    hrp          baseline-RL task policy + safety critic runs/hrp          -> weights/hrp.pt
    zs-gps       stage I + II on GPS attacks only        runs/armor-zs-gps -> weights/armor-zs-gps.pt
    zs-gyro      stage I + II on gyro attacks only       runs/armor-zs-gyro-> weights/armor-zs-gyro.pt

Each stage's settings are its typed config (:mod:`training.config`), read from ``training/configs``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from armor_mav import weight_files
from armor_mav.observation import CONTROL_HZ
from training.common import RUNS_DIR, git_revision, plot_curve
from training.config import config_path, load_config, zero_shot_configs

STAGES = ("teacher", "student", "baseline-rl", "rarl", "hrp", "zs-gps", "zs-gyro")
ZERO_SHOT = ("zs-gps", "zs-gyro")
# The weight file each stage ships as (the student and zero-shot stages ship under their run name).
SHIP_NAMES = {"baseline-rl": "baseline-rl", "rarl": "rarl", "hrp": "hrp"}


@dataclass(frozen=True)
class Invocation:
    """How a run was started, for its record: the command line and the config file's name."""

    command: str
    config: str


def _save(out: Path, name: str, modules: dict, record: dict) -> Path:
    path = out / "model.pt"
    weight_files.save_weights(path, name, modules, record)
    return path


def ship(run_model: Path, ship_name: str, weights_dir: Path | None = None) -> Path:
    """Copy a run's model.pt (+ JSON record, renamed) into the package's weights folder, with its numpy copy."""
    wd = Path(weights_dir or weight_files.WEIGHTS_DIR)
    wd.mkdir(parents=True, exist_ok=True)
    dst = wd / f"{ship_name}.pt"
    shutil.copyfile(run_model, dst)
    rec = json.loads(run_model.with_suffix(".json").read_text())
    rec["file"] = dst.name
    rec["name"] = ship_name
    dst.with_suffix(".json").write_text(json.dumps(rec, indent=2, sort_keys=True) + "\n")
    weight_files.load_weights(dst)  # refuse to ship something that does not load
    weight_files.export_npz(dst)  # and its numpy copy, for installs without torch (the record gets its sha256)
    return dst


def _record(cfg, how: Invocation, rec: dict) -> dict:
    return {"command": how.command, "seed": cfg.seed, "git_revision": git_revision(), "config": how.config, **rec}


def _upstream(runs: Path, run_name: str, needed_by: str, how_to_make: str) -> tuple[Path, dict, dict]:
    """The model of an earlier run that this stage builds on: its path, modules and record."""
    path = runs / run_name / "model.pt"
    if not path.is_file():
        raise ValueError(f"{needed_by} {path}: run `{how_to_make}` first")
    return (path, *weight_files.load_weights(path))


def _teacher(cfg, out: Path, runs: Path, how: Invocation, resume: bool) -> tuple[dict, dict]:
    from training.ppo_stage import run_stage

    r = run_stage(cfg, out, teacher=True, resume=resume)
    return r["modules"], _record(cfg, how, r["record"])


def _baseline(cfg, out: Path, runs: Path, how: Invocation, resume: bool) -> tuple[dict, dict]:
    from training.ppo_stage import run_stage

    r = run_stage(cfg, out, teacher=False, resume=resume)
    return r["modules"], _record(cfg, how, r["record"])


def _rarl(cfg, out: Path, runs: Path, how: Invocation, resume: bool) -> tuple[dict, dict]:
    from training.rarl import run_rarl

    r = run_rarl(cfg, out, resume=resume)
    return r["modules"], _record(cfg, how, r["record"])


def _student(cfg, out: Path, runs: Path, how: Invocation, resume: bool) -> tuple[dict, dict]:
    from training.student import run_student

    _, tmods, trec = _upstream(runs, cfg.teacher_run, "stage II needs the stage I teacher", "armor-mav train teacher")
    r = run_student(cfg, out, tmods, resume=resume)
    plot_curve(out / "curve.csv", out / "curve.png", f"{cfg.name}: student-driven DAgger flights")
    return r["modules"], _armor_record(cfg, how, trec, r["record"])


def _hrp(cfg, out: Path, runs: Path, how: Invocation, resume: bool) -> tuple[dict, dict]:
    from training.hrp import run_hrp

    tpath, tmods, trec = _upstream(runs, cfg.task_run, "HRP needs the baseline-RL task policy",
                                   "armor-mav train baseline-rl")
    r = run_hrp(cfg, out, tmods["policy"], tmods.get("body"))
    rec = _record(cfg, how, r["record"])
    rec["task_policy"] = {"from": str(tpath.relative_to(runs.parent)) if runs.parent in tpath.parents
                          else str(tpath), "timesteps": trec.get("timesteps"),
                          "wall_time_s": trec.get("wall_time_s")}
    rec["timesteps_total"] = int(r["record"]["timesteps"]) + int(trec.get("timesteps", 0))
    return r["modules"], rec


TRAINERS: dict[str, Callable[..., tuple[dict, dict]]] = {
    "teacher": _teacher, "baseline-rl": _baseline, "rarl": _rarl, "student": _student, "hrp": _hrp}


def _with_budget(stage: str, cfg, timesteps: int | None):
    """``cfg`` with a training budget of ``timesteps`` env steps in place of its own (HRP has none)."""
    if timesteps is None or stage == "hrp":
        return cfg
    if stage == "student":  # scale the DAgger iterations to the budget
        per_iter = cfg.episodes_per_iter * int(cfg.env.episode_s * CONTROL_HZ)
        return replace(cfg, iterations=max(2, int(timesteps) // per_iter))
    return replace(cfg, timesteps=int(timesteps))


def run(stage: str, command: str, config: str | None = None, runs_dir: Path | None = None, resume: bool = False,
        timesteps: int | None = None, ship_to: Path | None = None, do_ship: bool = False,
        overrides: dict | None = None) -> dict:
    """Run one stage; returns {"record", "model_path", "shipped"}. ``overrides`` is merged into the config
    (nested tables merge; for zero-shot stages each key applies to the teacher and/or student config that
    has it). A key the stage's config does not have is refused."""
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)}")
    runs = Path(runs_dir or RUNS_DIR)
    source = config_path(config or stage)
    how = Invocation(command, source.name)
    if stage in ZERO_SHOT:
        return _zero_shot(stage, source, how, runs, resume, timesteps, ship_to, do_ship, overrides)
    cfg = _with_budget(stage, load_config(stage, source, overrides), timesteps)
    out = runs / cfg.name
    modules, record = TRAINERS[stage](cfg, out, runs, how, resume)
    path = _save(out, cfg.name, modules, record)
    ship_name = None if stage == "teacher" else SHIP_NAMES.get(stage, cfg.name)
    shipped = ship(path, ship_name, ship_to) if do_ship and ship_name else None
    return {"record": record, "model_path": path, "shipped": shipped}


def _zero_shot(stage: str, source: Path, how: Invocation, runs: Path, resume: bool, timesteps: int | None,
               ship_to: Path | None, do_ship: bool, overrides: dict | None) -> dict:
    """The two ARMOR stages on the attack families of a zero-shot config."""
    from training.ppo_stage import run_stage
    from training.student import run_student

    zs = load_config(stage, source)
    tcfg, scfg = zero_shot_configs(zs, source.name, overrides)
    if timesteps is not None:
        tcfg, scfg = replace(tcfg, timesteps=int(timesteps)), replace(scfg, iterations=2)
    tout = runs / tcfg.name
    rt = run_stage(tcfg, tout, teacher=True, resume=resume)
    teacher_rec = _record(tcfg, how, rt["record"])
    _save(tout, tcfg.name, rt["modules"], teacher_rec)
    rs = run_student(scfg, runs / zs.name, rt["modules"], resume=resume)
    rec = _armor_record(scfg, how, teacher_rec, rs["record"])
    path = _save(runs / zs.name, zs.name, rs["modules"], rec)
    shipped = ship(path, zs.name, ship_to) if do_ship else None
    return {"record": rec, "model_path": path, "shipped": shipped}


def _armor_record(cfg, how: Invocation, teacher_rec: dict, student_rec: dict) -> dict:
    rec = _record(cfg, how, {})
    rec["stages"] = {"teacher": {k: teacher_rec.get(k) for k in ("command", "config", "seed", "timesteps",
                                                                 "wall_time_s", "env_steps_per_s", "final_metrics",
                                                                 "git_revision")},
                     "student": student_rec}
    rec["timesteps"] = int(teacher_rec.get("timesteps", 0)) + int(student_rec["timesteps"])
    rec["wall_time_s"] = round(float(teacher_rec.get("wall_time_s", 0)) + float(student_rec["wall_time_s"]), 1)
    rec["final_metrics"] = {"teacher": teacher_rec.get("final_metrics"),
                            "student_latent_error_first_last": [student_rec["latent_error"][0],
                                                                student_rec["latent_error"][-1]]}
    return rec
