"""The SITL's state, built first and shared: everything the message builders read and the handlers change.

Dependencies run one way: ``state`` <- ``messages`` / ``handlers`` / ``mav_commands`` / ``vehicle_events``
<- ``server``. Nothing here sends anything.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from simulator.attacks import AttackSchedule, load_scenario
from simulator.sensors import SENSOR_MODELS
from simulator.sitl.attack_control import AttackControl
from simulator.sitl.boot import Boot
from simulator.sitl.config import SitlConfig
from simulator.sitl.geo import GeoOrigin
from simulator.sitl.params import PARAMS, ParamSpec, ParamTable
from simulator.sitl.refusals import Refusals
from simulator.sitl.streams import StreamTable
from simulator.world import Simulation

BATTERY_ENDURANCE = 1200.0  # s armed from full to empty (a 20-minute battery)


@dataclass
class SitlState:
    sim: Simulation
    origin: GeoOrigin  # geodetic position of local NED (0, 0, 0)
    params: ParamTable
    attacks: AttackControl
    streams: StreamTable  # per link: what is streamed, how often, when next
    armed_time: float = 0.0  # simulated s spent armed (battery accounting)
    armed_ground_since: float | None = None  # simulated s since armed on the ground without takeoff
    refusals: Refusals = field(default_factory=Refusals)  # refused input, by kind and link
    boot: Boot = field(default_factory=Boot)  # the position estimate and the pre-arm checks while booting
    gps_enabled: bool = True  # False: the GPS receiver is off (ArduPilot's SIM_GPS1_ENABLE = 0)
    front_mode: int | None = None  # the dialect's own mode number where it has modes of its own (ArduCopter's)
    on_param: Callable[[str, float], str | None] | None = None  # the dialect's parameters (param_effects.py)

    def battery_remaining(self) -> int:
        """Percent left."""
        return max(0, int(100 - self.armed_time / (BATTERY_ENDURANCE / 100.0)))

    def gps_fix(self) -> bool:
        """Whether the GPS reports a 3D fix now (booted and switched on)."""
        return self.gps_enabled and self.boot.gps_fixed(self.sim.time)


def build_state(cfg: SitlConfig, params: tuple[ParamSpec, ...] = PARAMS, bytewise: bool = True,
                rates: dict[str, dict[str, float]] | None = None, boot: Boot | None = None) -> SitlState:
    """The simulation reset with ``cfg``'s seed and scenario, the dialect's parameter table (``params``,
    ``bytewise`` INT32 encoding), default streams (``rates``) and boot (PX4's by default)."""
    schedule = load_scenario(cfg.scenario) if cfg.scenario else AttackSchedule()
    sim = Simulation(cfg.airframe, seed=cfg.seed, injection=cfg.injection, sensor_config=SENSOR_MODELS[cfg.sensors]())
    sim.reset(cfg.seed, schedule=schedule)
    table = ParamTable(params, bytewise)
    return SitlState(sim=sim, origin=cfg.home, params=table, attacks=AttackControl(sim, table, cfg.seed),
                     streams=StreamTable(cfg.links, sim.dt, rates), boot=boot or Boot(cfg.boot_delay))
