"""A campaign's results file, and the tables and figures built from it.

Every finished mission (one controller, one seed: the attack-free reference and every attack) is
appended to ``OUT/missions.jsonl`` as one JSON line the moment it lands, whichever engine flew it.
The first line is a header naming the campaign, so ``--resume`` continues only the campaign it
started. A later line for a mission supersedes an earlier one (``--resume`` re-flies failed
missions). ``results.json``, ``results.csv``, ``results.md`` and the figures are always built from
this file, so they can be rebuilt without flying (``--report-only``).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from training import evaluate as ev
from training.campaign_tables import after_attack_table, compact_table, markdown_table, write_csv

if TYPE_CHECKING:
    from training.campaign import Campaign

RESULTS_FILE = "missions.jsonl"
MissionKey = tuple[str, int]  # (controller, k)


class ResultsError(ValueError):
    """A results file that does not belong to this campaign, or one that would be overwritten."""


def campaign_key(c: Campaign, mavlink: bool) -> dict[str, Any]:
    """What must match for missions to be pooled: everything that changes a mission's outcome."""
    d = asdict(c)
    for k in ("missions", "source", "log_dir", "plots", "plot_missions"):
        d.pop(k)
    d["mode"] = "mavlink" if mavlink else "in-process"
    return json.loads(json.dumps(d, default=_plain))


def _plain(o: Any) -> Any:
    """JSON for numpy scalars and arrays (a mission's rows hold both)."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_records(path: Path) -> tuple[dict | None, list[dict]]:
    """The header and the mission records of a results file; a line cut short by a crash is skipped."""
    if not path.exists():
        return None, []
    header, records = None, []
    for line in path.read_text().splitlines():
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "header" in d:
            header = header or d["header"]
        else:
            records.append(d)
    return header, records


def latest(records: list[dict]) -> dict[MissionKey, dict]:
    """The last record of every mission."""
    return {(r["controller"], int(r["k"])): r for r in records}


class ResultsFile:
    """``OUT/missions.jsonl``, opened for one run: refuses a foreign or unasked-for existing file."""

    def __init__(self, out: Path, c: Campaign, mavlink: bool, resume: bool) -> None:
        self.path = out / RESULTS_FILE
        key = campaign_key(c, mavlink)
        header, records = read_records(self.path)
        if records and not resume:
            raise ResultsError(f"{self.path} already holds {len(latest(records))} missions: "
                               "--resume to continue it, or another --out")
        if records and header != key:
            raise ResultsError(f"{self.path} holds another campaign (its settings differ); use another --out")
        self.done = {m: r for m, r in latest(records).items() if r.get("status") == "done"}
        if not records:  # nothing flown yet: (re)start the file
            out.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps({"header": key}) + "\n")

    def append(self, record: dict) -> None:
        """Add one finished mission; on disk before this returns."""
        line = json.dumps(record, default=_plain) + "\n"
        with self.path.open("a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


def build_report(c: Campaign, out: Path, mavlink: bool, session: dict | None = None) -> dict:
    """Tables, JSON, CSV and figures from ``OUT/missions.jsonl``; ``session`` holds the run's engine,
    workers, wall time and flights (None: a report rebuilt without flying)."""
    path = out / RESULTS_FILE
    header, records = read_records(path)
    if header is None:
        raise ResultsError(f"{path}: no results file (fly the campaign first)")
    if header != campaign_key(c, mavlink):
        raise ResultsError(f"{path} holds another campaign (its settings differ)")
    last = latest(records)
    wanted = [(ctl, k) for ctl in c.controllers for k in range(c.missions)]
    done = {m: last[m] for m in wanted if last.get(m, {}).get("status") == "done"}
    failed = [last[m] for m in wanted if m in last and m not in done]
    summaries = []
    for ctl in c.controllers:
        mine = [done[(ctl, k)] for k in range(c.missions) if (ctl, k) in done]
        for e in c.attacks:
            rows = [r["rows"][e.name] for r in mine]
            s = ev.summarise(ctl, e.name, rows, e.sensor())
            s["final_positions"] = [r["final_pos"] for r in rows]
            summaries.append(s)
    meta = _meta(c, mavlink, session, len(wanted) - len(done) - len(failed), failed)
    report = {"meta": meta, "results": summaries}
    (out / "results.json").write_text(json.dumps(report, indent=1, default=_plain))
    write_csv(summaries, out / "results.csv", after_attack=c.fly_on)
    fails = "".join(f"- {r['controller']} mission {r['k']}: {r.get('error', 'failed')}\n" for r in failed)
    (out / "results.md").write_text(markdown_table(c, summaries, meta) + after_attack_table(c, summaries)
                                    + "\nCompact (success 5 m (95% CI) / 0.5 m / crash / drift):\n\n"
                                    + compact_table(summaries, c.controllers, [e.name for e in c.attacks])
                                    + (f"\nFailed missions (not in the table):\n\n{fails}" if fails else ""))
    traces = {(r["controller"], r["k"]): r["traces"] for r in done.values() if r.get("traces")}
    if c.plots and traces:
        from training.campaign_plots import plot_errors, plot_trajectories

        if "trajectories" in c.plots:
            plot_trajectories(c, traces, out / f"{c.name}_trajectories.png")
        if "errors" in c.plots:
            plot_errors(c, traces, out / f"{c.name}_errors.png")
    return report


def _meta(c: Campaign, mavlink: bool, session: dict | None, missing: int, failed: list[dict]) -> dict:
    from training.campaign import distance_meta
    from training.common import git_revision

    s = session or {}
    wall = s.get("wall_s")
    flights = s.get("flights", 0)
    return {"campaign": c.name, "source": c.source, "missions": c.missions, "seed": c.seed,
            "injection": c.injection, "episode_s": c.episode_s, "until_attack_end": c.until_attack_end,
            **distance_meta(c),
            "mode": (("mavlink" if c.dialect == "px4" else f"mavlink, {c.dialect}") if mavlink else "in-process"),
            "engine": s.get("engine"),
            "workers": s.get("workers"), "wall_s": None if wall is None else round(wall, 1),
            "missions_per_minute": None if wall is None else round(flights / max(wall, 1e-9) * 60.0, 1),
            "missions_failed": len(failed), "missions_missing": missing,
            "git_revision": git_revision(), "controllers": c.controllers, "attacks": [e.name for e in c.attacks]}
