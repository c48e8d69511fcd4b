import numpy as np
import pytest

from simulator import Simulation
from simulator.sensors import SensorConfig

# Tests of physics, control and attack arithmetic fly white-noise sensors, so that they test the mechanics and
# not the luck of one wandering-GPS draw; the realistic error model has its own tests (tests/test_sensors.py).
WHITE = SensorConfig.white()


@pytest.fixture
def sim():
    s = Simulation("x500", seed=7, sensor_config=WHITE)
    yield s
    s.close()


def fly_sim_offboard(sim: Simulation, seconds: float, target=None, record=None) -> None:
    """Advance the in-process simulation ``seconds``, refreshing an offboard position target at 30 Hz."""
    from simulator.autopilot import PositionTarget

    for i in range(int(round(seconds * 240))):
        if target is not None and i % 8 == 0:
            sim.autopilot.set_target(PositionTarget(pos=np.asarray(target, float)))
        sim.step(1)
        if record is not None:
            record(sim)
