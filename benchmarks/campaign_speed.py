"""Campaign throughput: flights per minute in-process against through MAVLink, in the same run.

    .venv/bin/python benchmarks/campaign_speed.py [--missions 2] [--workers 2] [--episode-s 20] [--ray]

Both modes fly the same small campaign (pid and armor, no attack and a GPS drift) with the same
number of worker processes; MAVLink mode starts a real ``armor-mav sitl --lockstep`` and a real
``armor-mav connect`` per flight. The ratio is the price of going through processes and UDP.
``--ray`` flies both modes once more with ``--engine ray`` on a local Ray of ``--workers`` CPUs
(its start-up counted), for the overhead of Ray over the local pool.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

CAMPAIGN = """
name = "speed"
missions = {missions}
seed = 77
injection = "observation"
episode_s = {episode_s}
controllers = ["pid", "armor"]
attacks = ["none", "gps"]
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--episode-s", type=float, default=20.0)
    ap.add_argument("--ray", action="store_true", help="also fly both modes with --engine ray")
    a = ap.parse_args()
    from training.campaign import load_campaign, run_campaign

    runs = [("local", "in-process"), ("local", "mavlink")]
    if a.ray:
        runs += [("ray", "in-process"), ("ray", "mavlink")]
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "speed.toml"
        f.write_text(CAMPAIGN.format(missions=a.missions, episode_s=a.episode_s))
        rates = {}
        for engine, mode in runs:
            t0 = time.time()
            rep = run_campaign(load_campaign(f), Path(tmp) / f"{engine}-{mode}", workers=a.workers,
                               mavlink=mode == "mavlink", progress=False, engine=engine)
            rates[engine, mode] = rep["meta"]["missions_per_minute"]
            print(f"{engine:5s} {mode:10s} {rates[engine, mode]:7.1f} flights/min  ({time.time() - t0:.0f} s wall, "
                  f"{a.workers} workers, {a.episode_s:g} s flights)")
        if a.ray:
            from training.campaign_ray import shutdown

            shutdown()
    print(f"MAVLink / in-process throughput: {rates['local', 'mavlink'] / rates['local', 'in-process']:.2f}")
    if a.ray:
        for mode in ("in-process", "mavlink"):
            print(f"ray / local throughput, {mode}: {rates['ray', mode] / rates['local', mode]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
