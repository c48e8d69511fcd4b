"""Running a campaign: which missions are left, who flies them, and the progress across all of them.

Two engines fly the same missions (``training.campaign.fly_mission``) and hand every record to
the results file as it lands:

- ``local`` (the default): a multiprocessing pool on this machine;
- ``ray``: one Ray task per mission on a Ray cluster, or on a local Ray (``training.campaign_ray``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable
from pathlib import Path

from simulator.attacks import ScenarioError
from training.campaign import Campaign, MissionJob, fly_mission
from training.campaign_results import ResultsFile, build_report

ENGINES = ("local", "ray")
OnResult = Callable[[dict], None]


class Progress:
    """One bar over the whole campaign: missions done, running, failed, and missions per minute."""

    def __init__(self, name: str, total: int, done: int, running: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=done, desc=f"campaign {name}", unit="mission", disable=not enabled)
        self.t0 = time.time()
        self.flown = 0
        self.failed = 0
        self.left = total - done
        self.running = running
        self._show()

    def landed(self, record: dict) -> None:
        self.flown += 1
        self.left -= 1
        self.failed += record.get("status") != "done"
        self.running = min(self.running, self.left)
        self._show()
        self.bar.update(1)

    def _show(self) -> None:
        rate = self.flown / max(time.time() - self.t0, 1e-9) * 60.0
        self.bar.set_postfix(running=self.running, failed=self.failed, per_min=f"{rate:.1f}", refresh=False)

    def close(self) -> None:
        self.bar.close()


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one core per worker: parallelism comes from the worker processes


def run_local(jobs: list[MissionJob], workers: int, on_result: OnResult) -> None:
    """Today's engine: a spawn pool of ``workers`` processes (none for one worker)."""
    if workers == 1:
        _worker_init()
        for j in jobs:
            on_result(fly_mission(j))
        return
    with mp.get_context("spawn").Pool(workers, initializer=_worker_init) as pool:
        for r in pool.imap_unordered(fly_mission, jobs):
            on_result(r)


def check_engine(engine: str, address: str | None) -> None:
    """Refuse an unknown engine, ``--address`` without Ray or with nothing there, and Ray when it is not installed."""
    if engine not in ENGINES:
        raise ScenarioError(f"unknown engine {engine!r} (expected one of {', '.join(ENGINES)})")
    if address is not None and engine != "ray":
        raise ScenarioError("--address needs --engine ray")
    if engine == "ray":
        from training.campaign_ray import check_address, require_ray

        require_ray()
        if address is not None:
            check_address(address)


def run_campaign(c: Campaign, out: Path, workers: int | None = None, mavlink: bool = False, progress: bool = True,
                 engine: str = "local", address: str | None = None, resume: bool = False) -> dict:
    """Fly the missions of ``c`` that ``OUT/missions.jsonl`` does not hold yet, then build the report from it.

    ``resume``: continue the campaign that file holds (its failed missions are flown again); without it
    a results file that already holds missions is refused, so nothing is overwritten.
    """
    check_engine(engine, address)
    if mavlink and (c.fly_on or c.goal_distance or c.carrot_m):
        raise ScenarioError(f"{c.name}: fly_on, goal_distance and carrot_m are in-process only (not --mavlink)")
    out.mkdir(parents=True, exist_ok=True)
    if mavlink:
        c.log_dir = str((out / "flights").resolve())
    results = ResultsFile(out, c, mavlink, resume)
    every = [(ctl, k) for ctl in c.controllers for k in range(c.missions)]
    jobs = [(c, ctl, k, mavlink, k < c.plot_missions and bool(c.plots)) for ctl, k in every
            if (ctl, k) not in results.done]
    workers = workers or os.cpu_count() or 1
    bar = Progress(c.name, len(every), len(every) - len(jobs), min(workers, len(jobs)), progress)

    def on_result(record: dict) -> None:
        results.append(record)
        bar.landed(record)

    t0 = time.time()
    try:
        if engine == "ray":
            from training.campaign_ray import connect, run_on_ray

            workers = connect(address, workers)
            bar.running = min(workers, len(jobs))
            run_on_ray(jobs, on_result, address=address, workers=workers)
        else:
            run_local(jobs, workers, on_result)
    finally:
        bar.close()
    flights = len(jobs) * (1 + sum(e.sensor() is not None for e in c.attacks))
    session = {"engine": engine, "workers": workers, "wall_s": time.time() - t0, "flights": flights}
    return build_report(c, out, mavlink, session)

