"""The simulated world: airframe, PyBullet physics, sensors, attacks, estimator, autopilot.

Data flows one way: physics (truth) -> sensors -> attacks -> estimator -> autopilot
-> motors -> physics (docs/design.md, "Data flow"). Nothing here knows which controller
flies the vehicle.
"""

from simulator.airframe import Airframe, load_airframe
from simulator.attacks import AttackSchedule, AttackSpec, ScenarioError, load_scenario
from simulator.world import Simulation

__all__ = [
    "Airframe",
    "AttackSchedule",
    "AttackSpec",
    "ScenarioError",
    "Simulation",
    "load_airframe",
    "load_scenario",
]
