"""Attack campaigns: controllers x attacks x seeded missions, in parallel, into tables.

A campaign file (TOML)::

    name = "table2"
    missions = 50            # per cell
    seed = 1000              # mission k is seed + k, identical for every controller and attack
    injection = "observation"
    episode_s = 80.0
    controllers = ["pid", "baseline-rl", "hrp", "rarl", "armor"]
    attacks = ["gps", "gyro", "accel", "mag", "flow"]   # families, "a+b", or scenario files
    [[attack]]               # or fixed-parameter attacks (a one-attack scenario)
    name = "gps-15m"
    family = "gps"
    magnitude = 15.0
    start = 5.0
    duration = 40.0
    # opt-in (absent: today's behaviour)
    fly_on = true            # with until_attack_end: judge at attack end, fly on for the after-attack metrics
    goal_distance = [5, 100] # m, the range goals are drawn from (default the env's 5-20 m)
    carrot_m = 15.0          # fly behind a lookahead carrot this far ahead (armor_mav.carrot)
    ranges = "extended"      # attack magnitudes from the extended research table (GPS to 100 m)

Each mission is flown once without attack (the drift reference, and the "none" row) and
once per attack. In-process mode uses the simulator directly (``training.evaluate.fly``);
``--mavlink`` mode flies every mission with a real ``armor-mav sitl`` process and a real
``armor-mav connect`` daemon over UDP loopback (``training.campaign_mavlink``).

:func:`fly_mission` flies one mission into one record of the results file
(``training.campaign_results``); ``training.campaign_engines`` runs them on a local pool or on Ray
(``docs/campaigns.md``).
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

from simulator.attacks import AttackSchedule, ScenarioError, schedule_from_dict
from simulator.sensors import SENSOR_MODELS
from training import evaluate as ev
from training.toml_tables import read_toml


@dataclass(frozen=True)
class AttackEntry:
    """One column of attacks: a spec string for ``evaluate.mission_schedule`` or a fixed scenario."""

    name: str
    spec: str | None = None  # family, "a+b" or scenario path
    table: dict | None = None  # fixed parameters
    ranges: str = "paper"  # the campaign's ``ranges``: which magnitude table validates and draws

    def schedule(self, seed: int, k: int) -> AttackSchedule:
        if self.table is not None:
            data = {"attack": [dict(self.table)]}
            if self.ranges != "paper":
                data["ranges"] = self.ranges
            return schedule_from_dict(data, source=self.name)
        return ev.mission_schedule(self.spec, seed, k, ranges=self.ranges)

    def sensor(self) -> str | None:
        specs = self.schedule(0, 0).specs
        return specs[0].sensor if specs else None


@dataclass
class Campaign:
    """A campaign file, parsed; every field but ``source``, ``log_dir`` and ``dialect`` is a key of the file."""

    name: str  # the table's name (default: the file's stem)
    controllers: list[str]  # registry names
    attacks: list[AttackEntry]  # the file's ``attacks`` strings, then its ``[[attack]]`` tables
    missions: int = 20  # per cell
    seed: int = 1000  # mission k is seed + k, identical for every controller and attack
    injection: str = "observation"  # where attacks act: "observation" or "estimator"
    episode_s: float = 80.0  # mission length (s)
    setpoint_base: str = "control"  # as training.evaluate: offsets from the estimate the autopilot flies on
    until_attack_end: bool = False  # end each attacked mission when its attack stops: success judged under attack
    fly_on: bool = False  # attacked missions fly to the episode's end after the attack (after-attack metrics)
    goal_distance: tuple[float, float] | None = None  # m, the goals' range (None: the env's default)
    carrot_m: float | None = None  # fly behind a lookahead carrot this far ahead (None: straight at the goal)
    carrot_step_m: float = 5.0  # the carrot moves on once the vehicle is this much closer than carrot_m
    ranges: str = "paper"  # "extended": attack magnitudes from the extended research table
    sensors: str = "realistic"  # the sensor error model (simulator.sensors.SENSOR_MODELS): realistic or white
    plots: list[str] = field(default_factory=list)  # "trajectories", "errors"
    plot_missions: int = 3  # missions whose traces the plots draw
    source: str = ""  # the file read
    log_dir: str = ""  # --mavlink: where each flight's MCAP log is kept
    dialect: str = "px4"  # --mavlink --dialect: the SITL's MAVLink front (px4 or ardupilot)


# The keys a campaign file may have: the fields above ("attack" holds the [[attack]] tables), and a description.
KNOWN_KEYS = ({f.name for f in fields(Campaign)} - {"source", "log_dir", "dialect"}) | {"attack", "description"}


def load_campaign(path: str | Path, missions: int | None = None) -> Campaign:
    """Parse and validate a campaign file; everything wrong is refused before anything flies."""
    from armor_mav.controllers import NAMES

    path = Path(path)
    data = read_toml(path, "campaign file", ScenarioError)
    unknown = set(data) - KNOWN_KEYS
    if unknown:
        raise ScenarioError(f"{path.name}: unknown key(s) {', '.join(sorted(unknown))}")
    ctls = data.get("controllers", [])
    if not ctls or not all(isinstance(c, str) for c in ctls):
        raise ScenarioError(f"{path.name}: 'controllers' must be a non-empty list of names")
    for c in ctls:
        if c not in NAMES:
            raise ScenarioError(f"{path.name}: unknown controller {c!r}; expected one of {', '.join(NAMES)}")
    entries: list[AttackEntry] = []
    for a in data.get("attacks", []):
        if not isinstance(a, str):
            raise ScenarioError(f"{path.name}: 'attacks' holds strings; use [[attack]] tables for parameters")
        spec = a
        if a.endswith(".toml") and not Path(a).is_absolute():
            spec = str((path.parent / a).resolve())
        entries.append(AttackEntry(name=a, spec=spec))
    ranges = data.get("ranges", "paper")
    if ranges not in ("paper", "extended"):
        raise ScenarioError(f"{path.name}: ranges must be 'paper' or 'extended', got {ranges!r}")
    entries = [AttackEntry(name=e.name, spec=e.spec, ranges=ranges) for e in entries]
    for i, t in enumerate(data.get("attack", [])):
        t = dict(t)
        name = t.pop("name", f"attack{i + 1}")
        entries.append(AttackEntry(name=name, table=t, ranges=ranges))
    if not entries:
        raise ScenarioError(f"{path.name}: no attacks (use attacks = [...] or [[attack]] tables; 'none' is allowed)")
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise ScenarioError(f"{path.name}: attack names must be unique")
    c = Campaign(name=data.get("name", path.stem), controllers=ctls, attacks=entries,
                 missions=int(missions or data.get("missions", 20)), seed=int(data.get("seed", 1000)),
                 injection=data.get("injection", "observation"), episode_s=float(data.get("episode_s", 80.0)),
                 setpoint_base=data.get("setpoint_base", "control"),
                 until_attack_end=bool(data.get("until_attack_end", False)),
                 fly_on=bool(data.get("fly_on", False)), goal_distance=_goal_distance(path, data),
                 carrot_m=float(data["carrot_m"]) if "carrot_m" in data else None,
                 carrot_step_m=float(data.get("carrot_step_m", 5.0)), ranges=ranges,
                 sensors=str(data.get("sensors", "realistic")),
                 plots=list(data.get("plots", [])),
                 plot_missions=int(data.get("plot_missions", 3)),
                 source=str(path))
    if c.injection not in ("estimator", "observation"):
        raise ScenarioError(f"{path.name}: injection must be 'estimator' or 'observation'")
    if c.missions < 1:
        raise ScenarioError(f"{path.name}: missions must be at least 1")
    if c.sensors not in SENSOR_MODELS:
        raise ScenarioError(f"{path.name}: sensors must be one of {', '.join(SENSOR_MODELS)}, got {c.sensors!r}")
    if c.carrot_m is not None and not 0.0 <= c.carrot_step_m < c.carrot_m:
        raise ScenarioError(f"{path.name}: carrot_m must be positive and carrot_step_m in [0, carrot_m)")
    for p in c.plots:
        if p not in ("trajectories", "errors"):
            raise ScenarioError(f"{path.name}: unknown plot {p!r} (trajectories, errors)")
    for e in entries:  # validates every attack's parameters against the paper's ranges
        try:
            e.schedule(c.seed, 0)
        except ScenarioError as err:
            raise ScenarioError(f"{path.name}: attack {e.name!r}: {err}") from None
    return c


def _goal_distance(path: Path, data: dict) -> tuple[float, float] | None:
    g = data.get("goal_distance")
    if g is None:
        return None
    if not (isinstance(g, list) and len(g) == 2 and all(isinstance(x, (int, float)) for x in g)
            and 0.0 < g[0] <= g[1]):
        raise ScenarioError(f"{path.name}: goal_distance must be [min, max] metres with 0 < min <= max")
    return (float(g[0]), float(g[1]))


# ---------------------------------------------------------------- in-process worker
_cache: dict = {}


def _env_and_controller(c: Campaign, controller: str):
    from armor_mav.controllers import load_controller
    from training.common import make_env

    key = (c.injection, c.episode_s, c.setpoint_base, c.goal_distance, c.sensors)
    if key not in _cache:
        env = make_env(ev.env_settings(c.injection, c.setpoint_base, c.episode_s, c.goal_distance))
        env.unwrapped.sensor_config = SENSOR_MODELS[c.sensors]()
        env.reset(seed=c.seed)  # as evaluate does: the first reset seeds the simulator
        _cache[key] = env
    ck = ("ctl", controller, c.carrot_m, c.carrot_step_m)
    if ck not in _cache:
        _cache[ck] = ev.with_carrot(load_controller(controller), c.carrot_m, c.carrot_step_m)
    return _cache[key], _cache[ck]


def fly_campaign_mission_in_process(c: Campaign, controller: str, k: int, keep_traces: bool = False) -> dict:
    """Mission k for one controller: the attack-free reference and every attack. Returns rows."""
    env, ctl = _env_and_controller(c, controller)
    ref = ev.fly_env_mission(ctl, env, c.seed + k, AttackSchedule([]))
    out = {"controller": controller, "k": k, "rows": {}, "traces": {}}
    for e in c.attacks:
        sensor = e.sensor()
        if sensor is None:
            out["rows"][e.name] = ev._row(ref, None, None, None)
            f = ref
        else:
            sched = e.schedule(c.seed, k)
            f = ev.fly_env_mission(ctl, env, c.seed + k, sched, until_attack_end=c.until_attack_end,
                                   fly_on=c.fly_on)
            mag = float(max(s.magnitude for s in sched.specs if s.sensor == sensor))
            out["rows"][e.name] = ev._row(f, ref, sensor, mag)
        out["rows"][e.name]["final_pos"] = f.trace[-1, ev.TRACE_POS].tolist()
        if keep_traces:
            out["traces"][e.name] = {"att": f.trace.tolist(), "ref": ref.trace.tolist(),
                                     "active": f.active.tolist(), "goal": env.unwrapped.goal.tolist()}
    return out


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one core per worker: parallelism comes from the worker processes


MissionJob = tuple[Campaign, str, int, bool, bool]  # (campaign, controller, k, mavlink, keep_traces)


def fly_mission(job: MissionJob) -> dict:
    """One mission as a results-file record: its rows, or ``status = "failed"`` with the error.

    A mission that fails for its own reasons (the simulator crashed, a bad seed) is recorded, not
    raised, so the campaign goes on.
    """
    c, controller, k, mavlink, keep = job
    t0 = time.time()
    try:
        if mavlink:
            from training.campaign_mavlink import fly_campaign_mission_over_mavlink

            rec = fly_campaign_mission_over_mavlink(c, controller, k)
        else:
            rec = fly_campaign_mission_in_process(c, controller, k, keep_traces=keep)
        rec["status"] = "done"
        if not rec.get("traces"):
            rec.pop("traces", None)
    except Exception as e:  # noqa: BLE001 - recorded with the mission, the campaign goes on
        rec = {"controller": controller, "k": k, "status": "failed", "error": f"{type(e).__name__}: {e}"}
    rec["wall_s"] = round(time.time() - t0, 3)
    rec["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return rec


def run_campaign(c: Campaign, out: Path, workers: int | None = None, mavlink: bool = False, progress: bool = True,
                 engine: str = "local", address: str | None = None, resume: bool = False) -> dict:
    """Fly every mission not yet in ``OUT/missions.jsonl`` and build the tables; see
    :func:`training.campaign_engines.run_campaign`."""
    from training.campaign_engines import run_campaign as run

    return run(c, out, workers=workers, mavlink=mavlink, progress=progress, engine=engine, address=address,
               resume=resume)


def distance_meta(c: Campaign) -> dict:
    """The opt-in keys a campaign set (none for today's files, so their results stay as they were)."""
    meta = {}
    if c.fly_on:
        meta["fly_on"] = True
    if c.goal_distance is not None:
        meta["goal_distance"] = list(c.goal_distance)
    if c.carrot_m is not None:
        meta["carrot_m"], meta["carrot_step_m"] = c.carrot_m, c.carrot_step_m
    if c.ranges != "paper":
        meta["ranges"] = c.ranges
    return meta
