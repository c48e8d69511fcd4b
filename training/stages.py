"""The training stages behind ``armor-mav train STAGE``: run, save under ``runs/``, optionally ship.

Stage -> what it writes (``runs/<name>/model.pt`` + JSON; ``--ship`` copies into ``armor_mav/weights``):

    teacher      stage I, teacher VAE + policy           runs/armor-teacher
    student      stage II, student LSTM (+ teacher, policy) runs/armor        -> weights/armor.pt
    baseline-rl  PPO on raw O_t                          runs/baseline-rl  -> weights/baseline-rl.pt
    rarl         protagonist vs attack adversary         runs/rarl         -> weights/rarl.pt
    hrp          baseline-RL task policy + safety critic runs/hrp          -> weights/hrp.pt
    zs-gps       stage I + II on GPS attacks only        runs/armor-zs-gps -> weights/armor-zs-gps.pt
    zs-gyro      stage I + II on gyro attacks only       runs/armor-zs-gyro-> weights/armor-zs-gyro.pt
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

from armor_mav import models
from training.common import RUNS_DIR, git_revision, load_config, plot_curve

STAGES = ("teacher", "student", "baseline-rl", "rarl", "hrp", "zs-gps", "zs-gyro")


def merge(base: dict, over: dict) -> dict:
    """``base`` updated by ``over``, recursing into tables."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _save(out: Path, name: str, modules: dict, record: dict) -> Path:
    path = out / "model.pt"
    models.save_weights(path, name, modules, record)
    return path


def ship(run_model: Path, ship_name: str, weights_dir: Path | None = None) -> Path:
    """Copy a run's model.pt (+ JSON record, renamed) into the package's weights folder."""
    wd = Path(weights_dir or models.WEIGHTS_DIR)
    wd.mkdir(parents=True, exist_ok=True)
    dst = wd / f"{ship_name}.pt"
    shutil.copyfile(run_model, dst)
    rec = json.loads(run_model.with_suffix(".json").read_text())
    rec["file"] = dst.name
    rec["name"] = ship_name
    dst.with_suffix(".json").write_text(json.dumps(rec, indent=2, sort_keys=True) + "\n")
    models.load_weights(dst)  # refuse to ship something that does not load
    return dst


def _record(cfg: dict, command: str, rec: dict) -> dict:
    return {"command": command, "seed": int(cfg["seed"]), "git_revision": git_revision(),
            "config": Path(cfg["_path"]).name, **rec}


def run(stage: str, command: str, config: str | None = None, runs_dir: Path | None = None, resume: bool = False,
        timesteps: int | None = None, ship_to: Path | None = None, do_ship: bool = False,
        overrides: dict | None = None) -> dict:
    """Run one stage; returns {"record", "model_path", "shipped"}. ``overrides`` is merged into the config
    (nested tables merge; for zero-shot stages it also applies to the teacher and student configs)."""
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)}")
    runs = Path(runs_dir or RUNS_DIR)
    cfg = merge(load_config(config or stage), overrides or {})
    if timesteps is not None:
        cfg["timesteps"] = int(timesteps)
    if stage == "teacher":
        out = runs / cfg["name"]
        from training.ppo_stage import run_stage

        r = run_stage(cfg, out, teacher=True, resume=resume)
        return {"record": r["record"], "model_path": _save(out, cfg["name"], r["modules"],
                                                            _record(cfg, command, r["record"])), "shipped": None}
    if stage == "baseline-rl":
        out = runs / cfg["name"]
        from training.ppo_stage import run_stage

        r = run_stage(cfg, out, teacher=False, resume=resume)
        path = _save(out, cfg["name"], r["modules"], _record(cfg, command, r["record"]))
        return _finish(r["record"], path, "baseline-rl", do_ship, ship_to)
    if stage == "student":
        out = runs / cfg["name"]
        tpath = runs / cfg["teacher_run"] / "model.pt"
        if not tpath.is_file():
            raise ValueError(f"stage II needs the stage I teacher {tpath}: run `armor-mav train teacher` first")
        tmods, trec = models.load_weights(tpath)
        if timesteps is not None:  # a small budget: scale the DAgger iterations to it
            per_iter = int(cfg["episodes_per_iter"]) * int(cfg["env"]["episode_s"] * 30)
            cfg["iterations"] = max(2, int(timesteps) // per_iter)
        from training.student import run_student

        r = run_student(cfg, out, tmods, resume=resume)
        rec = _armor_record(cfg, command, trec, r["record"])
        path = _save(out, cfg["name"], r["modules"], rec)
        plot_curve(out / "curve.csv", out / "curve.png", f"{cfg['name']}: student-driven DAgger flights")
        return _finish(rec, path, cfg["name"], do_ship, ship_to)
    if stage == "rarl":
        out = runs / cfg["name"]
        from training.rarl import run_rarl

        r = run_rarl(cfg, out, resume=resume)
        path = _save(out, cfg["name"], r["modules"], _record(cfg, command, r["record"]))
        return _finish(r["record"], path, "rarl", do_ship, ship_to)
    if stage == "hrp":
        out = runs / cfg["name"]
        tpath = runs / cfg["task_run"] / "model.pt"
        if not tpath.is_file():
            raise ValueError(f"HRP needs the baseline-RL task policy {tpath}: run `armor-mav train baseline-rl`")
        tmods, trec = models.load_weights(tpath)
        from training.hrp import run_hrp

        r = run_hrp(cfg, out, tmods["policy"], tmods.get("body"))
        rec = _record(cfg, command, r["record"])
        rec["task_policy"] = {"from": str(tpath.relative_to(runs.parent)) if runs.parent in tpath.parents
                              else str(tpath), "timesteps": trec.get("timesteps"),
                              "wall_time_s": trec.get("wall_time_s")}
        rec["timesteps_total"] = int(r["record"]["timesteps"]) + int(trec.get("timesteps", 0))
        path = _save(out, cfg["name"], r["modules"], rec)
        return _finish(rec, path, "hrp", do_ship, ship_to)
    # zero-shot variants: the two ARMOR stages on one attack family
    out_name = cfg["name"]
    tcfg = merge(copy.deepcopy(load_config("teacher")), overrides or {})
    scfg = merge(copy.deepcopy(load_config("student")), overrides or {})
    for c, part in ((tcfg, "teacher"), (scfg, "student")):
        c.update({k: v for k, v in cfg[part].items() if k != "env"})
        c["env"] = {**c["env"], **cfg["env"]}
        c["_path"] = cfg["_path"]
        c["seed"] = int(cfg["seed"])
    tcfg["name"], scfg["name"], scfg["teacher_run"] = out_name + "-teacher", out_name, out_name + "-teacher"
    if timesteps is not None:
        tcfg["timesteps"] = int(timesteps)
    from training.ppo_stage import run_stage
    from training.student import run_student

    tout = runs / tcfg["name"]
    rt = run_stage(tcfg, tout, teacher=True, resume=resume)
    _save(tout, tcfg["name"], rt["modules"], _record(tcfg, command, rt["record"]))
    if timesteps is not None:
        scfg["iterations"] = 2
    rs = run_student(scfg, runs / out_name, rt["modules"], resume=resume)
    rec = _armor_record(scfg, command, _record(tcfg, command, rt["record"]), rs["record"])
    path = _save(runs / out_name, out_name, rs["modules"], rec)
    return _finish(rec, path, out_name, do_ship, ship_to)


def _armor_record(cfg: dict, command: str, teacher_rec: dict, student_rec: dict) -> dict:
    rec = _record(cfg, command, {})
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


def _finish(rec: dict, path: Path, ship_name: str, do_ship: bool, ship_to: Path | None) -> dict:
    shipped = ship(path, ship_name, ship_to) if do_ship else None
    return {"record": rec, "model_path": path, "shipped": shipped}
