"""The SITL's state, built first and shared: everything the message builders read and the handlers change.

Dependencies run one way: ``state`` <- ``messages`` / ``handlers`` / ``mav_commands`` / ``vehicle_events``
<- ``server``. Nothing here sends anything.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from simulator.attacks import AttackSchedule, load_scenario
from simulator.sitl.attack_control import AttackControl
from simulator.sitl.boot import Boot
from simulator.sitl.config import SitlConfig
from simulator.sitl.geo import GeoOrigin
from simulator.sitl.params import ParamTable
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

    def battery_remaining(self) -> int:
        """Percent left."""
        return max(0, int(100 - self.armed_time / (BATTERY_ENDURANCE / 100.0)))


def build_state(cfg: SitlConfig) -> SitlState:
    """The simulation reset with ``cfg``'s seed and scenario, default parameters, default streams."""
    schedule = load_scenario(cfg.scenario) if cfg.scenario else AttackSchedule()
    sim = Simulation(cfg.airframe, seed=cfg.seed, injection=cfg.injection)
    sim.reset(cfg.seed, schedule=schedule)
    params = ParamTable()
    return SitlState(sim=sim, origin=cfg.home, params=params, attacks=AttackControl(sim, params, cfg.seed),
                     streams=StreamTable(cfg.links, sim.dt), boot=Boot(cfg.boot_delay))
