"""The MAVLink fronts over the one simulator core: what a dialect chooses, and nothing more.

A :class:`Front` names a dialect's parameter table and its encoding, default stream rates, boot,
message builders, message handlers, link transport and after-chunk hook. PX4 (the default) is the
shared classes themselves; ArduPilot subclasses them (``ardupilot_*.py``). Both drive the same
:class:`~simulator.world.Simulation` and the same attack schedule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from simulator.sitl.ardupilot_boot import ArduPilotBoot
from simulator.sitl.ardupilot_events import ardupilot_events
from simulator.sitl.ardupilot_front import ArduPilotHandlers
from simulator.sitl.ardupilot_messages import DEFAULT_RATES as ARDUPILOT_RATES
from simulator.sitl.ardupilot_messages import ArduPilotMessages
from simulator.sitl.ardupilot_params import ARDUPILOT_PARAMS
from simulator.sitl.boot import Boot
from simulator.sitl.config import SitlConfig
from simulator.sitl.handlers import Handlers
from simulator.sitl.messages import MessageBuilders
from simulator.sitl.params import PARAMS, ParamSpec
from simulator.sitl.state import SitlState, build_state
from simulator.sitl.streams import DEFAULT_RATES
from simulator.sitl.tcp_link import TcpLink
from simulator.sitl.transport import Outgoing, UdpLink
from simulator.sitl.vehicle_events import after_chunk

DIALECTS = ("px4", "ardupilot")
AfterChunk = Callable[[SitlState, Outgoing, int], None]


@dataclass(frozen=True)
class Front:
    name: str
    params: tuple[ParamSpec, ...]
    bytewise: bool  # PX4's INT32 parameter encoding
    rates: dict[str, dict[str, float]]
    boot: Callable[[float], Boot]
    messages: type[MessageBuilders]
    handlers: type[Handlers]
    link: type[UdpLink]
    events: Callable[[SitlState], AfterChunk]  # the after-chunk hook of one run, wired to its state

    def build(self, cfg: SitlConfig) -> SitlState:
        return build_state(cfg, self.params, self.bytewise, self.rates, self.boot(cfg.boot_delay))


def px4_events(state: SitlState) -> AfterChunk:
    return after_chunk


FRONTS = {
    "px4": Front("px4", PARAMS, True, DEFAULT_RATES, Boot, MessageBuilders, Handlers, UdpLink, px4_events),
    "ardupilot": Front("ardupilot", ARDUPILOT_PARAMS, False, ARDUPILOT_RATES, ArduPilotBoot, ArduPilotMessages,
                       ArduPilotHandlers, TcpLink, ardupilot_events),
}
