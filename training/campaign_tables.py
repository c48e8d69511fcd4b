"""Campaign tables: the paper's layout in markdown, a compact table, and the CSV, from per-cell summaries."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING

from training import evaluate as ev

if TYPE_CHECKING:
    from training.campaign import Campaign


CSV_FIELDS = ["controller", "attack", "missions", "success_5m", "success_5m_lo", "success_5m_hi", "success_0p5m",
              "crash", "crash_lo", "crash_hi", "drift_mean", "drift_std", "drift_unit",
              "success_5m_magnitude_over_5m", "missions_magnitude_over_5m"]


AFTER_ATTACK_CSV_FIELDS = ["missions_attack_ended", "error_at_attack_end_mean", "worst_error_after_attack_mean",
                           "error_at_mission_end_mean", "excursion_mean", "excursion_max", "no_excursion",
                           "mission_end_0p5m"]


def write_csv(summaries: list[dict], path: Path, after_attack: bool = False) -> None:
    fields_ = CSV_FIELDS + (AFTER_ATTACK_CSV_FIELDS if after_attack else [])
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields_, extrasaction="ignore")
        w.writeheader()
        for s in summaries:
            row = dict(s)
            row["success_5m_lo"], row["success_5m_hi"] = s["success_5m_ci95"]
            row["crash_lo"], row["crash_hi"] = s["crash_ci95"]
            w.writerow(row)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _cell(s: dict) -> str:
    n = s["missions"]
    if not n:
        return "- | - | - | -"
    k = round(s["success_5m"] * n)
    lo, hi = s["success_5m_ci95"]
    kc = round(s["crash"] * n)
    drift = "-" if s["drift_mean"] is None else f"{s['drift_mean']:.2f} {s['drift_unit']}"
    return f"{k}/{n} ({_pct(lo)}-{_pct(hi)}) | {_pct(s['success_0p5m'])} | {kc}/{n} | {drift}"


def _how(meta: dict) -> str:
    if meta.get("wall_s") is None:
        return "rebuilt from the results file"
    engine = f"{meta['engine']} engine, " if meta.get("engine") else ""
    return f"{meta['wall_s']} s wall, {engine}{meta['workers']} workers"


def markdown_table(c: Campaign, summaries: list[dict], meta: dict) -> str:
    """The paper's layout: one row per attack; per controller success (5 m, with 95% CI),
    success (0.5 m), crashes and state drift."""
    by = {(s["controller"], s["attack"]): s for s in summaries}
    head = "| attack | " + " | ".join(f"{ctl}: success 5 m (95% CI) | 0.5 m | crash | drift"
                                     for ctl in c.controllers) + " |"
    sep = "|---|" + "---|---|---|---|" * len(c.controllers)
    lines = [f"### {c.name}", "",
             f"{meta['missions']} missions per cell, seed {meta['seed']}, injection `{meta['injection']}`, "
             f"{meta['episode_s']:.0f} s episodes"
             f"{', attacked missions judged when the attack ends' if meta['until_attack_end'] else ''}, "
             f"{meta['mode']} ({_how(meta)}, git {meta['git_revision'][:12]}).", "", head, sep]
    if meta.get("missions_missing"):
        lines[2:2] = [f"**Incomplete**: {meta['missions_missing']} missions not flown yet (`--resume` flies them).", ""]
    for e in c.attacks:
        lines.append(f"| {e.name} | " + " | ".join(_cell(by[(ctl, e.name)]) for ctl in c.controllers) + " |")
    big = [(ctl, by[(ctl, e.name)]) for e in c.attacks for ctl in c.controllers
           if by[(ctl, e.name)].get("missions_magnitude_over_5m")]
    if big:
        lines += ["", "Success (5 m) among GPS missions whose attack exceeds 5 m (no trivial successes):", ""]
        for e in c.attacks:
            cells = []
            for ctl in c.controllers:
                s = by[(ctl, e.name)]
                if s.get("missions_magnitude_over_5m"):
                    nb = s["missions_magnitude_over_5m"]
                    cells.append(f"{ctl} {round(s['success_5m_magnitude_over_5m'] * nb)}/{nb}")
            if cells:
                lines.append(f"- {e.name}: " + ", ".join(cells))
    return "\n".join(lines) + "\n"


def after_attack_table(c: Campaign, summaries: list[dict]) -> str:
    """With ``fly_on``: per attack and controller the mean true error when the attack stops, the mean worst
    error after it, the mean error at mission end, and how many missions kept the excursion within
    ``EXCURSION_LIMIT_M`` and ended within ``SETTLED_M`` (of those whose attack stopped in flight)."""
    if not c.fly_on:
        return ""
    by = {(s["controller"], s["attack"]): s for s in summaries}
    lines = ["", f"When the attack stops (flown on to {c.episode_s:.0f} s; mean true error at attack end / worst "
             f"after / at mission end, m; missions with excursion <= {ev.EXCURSION_LIMIT_M:g} m; "
             f"ended <= {ev.SETTLED_M:g} m):", "",
             "| attack | controller | n | at attack end | worst after | at mission end | max excursion | "
             "no excursion | ended inside |", "|---|---|---|---|---|---|---|---|---|"]
    for e in c.attacks:
        for ctl in c.controllers:
            s = by[(ctl, e.name)]
            n = s.get("missions_attack_ended", 0)
            if not n:
                continue
            lines.append(f"| {e.name} | {ctl} | {n} | {s['error_at_attack_end_mean']:.2f} | "
                         f"{s['worst_error_after_attack_mean']:.2f} | {s['error_at_mission_end_mean']:.2f} | "
                         f"{s['excursion_max']:.2f} | {round(s['no_excursion'] * n)}/{n} | "
                         f"{round(s['mission_end_0p5m'] * n)}/{n} |")
    return "\n".join(lines) + "\n"


def compact_table(summaries: list[dict], controllers: list[str], attacks: list[str]) -> str:
    """One row per attack, one column per controller; each cell
    "success 5 m (95% CI) / success 0.5 m / crash / drift mean +- std"."""
    by = {(s["controller"], s["attack"]): s for s in summaries}

    def cell(s: dict) -> str:
        if not s["missions"]:
            return "-"
        lo, hi = s["success_5m_ci95"]
        d = "-" if s["drift_mean"] is None else f"{s['drift_mean']:.2f} ± {s['drift_std']:.2f} {s['drift_unit']}"
        return (f"{100 * s['success_5m']:.0f}% ({100 * lo:.0f}-{100 * hi:.0f}) / {100 * s['success_0p5m']:.0f}% / "
                f"{100 * s['crash']:.0f}% / {d}")

    lines = ["| attack | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for a in attacks:
        lines.append(f"| {a} | " + " | ".join(cell(by[(c, a)]) for c in controllers) + " |")
    return "\n".join(lines) + "\n"
