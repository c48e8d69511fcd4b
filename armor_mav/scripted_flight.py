"""A short scripted flight of the emulated autopilot (the foundation's demo).

Arm on the ground, take off, fly 10 m north in OFFBOARD, hold, land, disarm - optionally
under an attack scenario - and report what happened, estimate against truth.
"""

from __future__ import annotations

import numpy as np


def fly(scenario: str | None = None, airframe: str = "x500", seed: int = 0, injection: str = "estimator",
        north: float = 10.0, alt: float = 5.0) -> dict:
    from simulator.attacks import load_scenario
    from simulator.autopilot import Mode, PositionTarget
    from simulator.world import Simulation

    sim = Simulation(airframe, seed=seed, injection=injection)
    schedule = load_scenario(scenario) if scenario else None
    sim.reset(schedule=schedule)
    ap = sim.autopilot
    ap.params = type(ap.params)(**{**ap.params.__dict__, "takeoff_alt": alt})
    log: list[str] = []
    max_err = 0.0

    def run(seconds: float, target: np.ndarray | None = None) -> None:
        nonlocal max_err
        for i in range(int(seconds * 240)):
            if target is not None and i % 8 == 0:
                ap.set_target(PositionTarget(pos=target))
            sim.step(1)
            max_err = max(max_err, float(np.linalg.norm(sim.estimate.pos - sim.truth.pos)))
            while ap.events:
                log.append(f"{sim.time:6.1f}s  {ap.events.popleft()}")

    ap.arm(sim.estimate)
    ap.set_mode(Mode.TAKEOFF, sim.estimate)
    run(8.0)
    target = sim.estimate.pos + np.array([north, 0.0, 0.0])
    ap.set_target(PositionTarget(pos=target))
    ap.set_mode(Mode.OFFBOARD, sim.estimate)
    run(15.0, target)
    reached_est = sim.estimate.pos.copy()
    reached_true = sim.truth.pos.copy()
    ap.set_mode(Mode.HOLD, sim.estimate)
    run(2.0)
    ap.set_mode(Mode.LAND, sim.estimate)
    run(15.0)
    result = {
        "events": log,
        "target_ned": target.tolist(),
        "estimate_at_target": reached_est.tolist(),
        "truth_at_target": reached_true.tolist(),
        "true_error_m": float(np.linalg.norm(reached_true - target)),
        "max_estimate_error_m": max_err,
        "armed_at_end": ap.armed,
        "landed": ap.landed,
        "sim_time_s": sim.time,
    }
    sim.close()
    return result
