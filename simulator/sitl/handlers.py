"""What the SITL does with each incoming MAVLink message: commands, parameters, setpoints, the rest.

Messages addressed to another system or component are ignored, as PX4 does. The handlers change
the :class:`~simulator.sitl.state.SitlState` and answer through an :class:`~simulator.sitl.transport.Outgoing`;
COMMAND_LONG / COMMAND_INT go to :class:`~simulator.sitl.mav_commands.Commands`. Input that is refused
is counted in ``state.refusals`` and announced by :meth:`Handlers.refuse`, and so is a frame the link
refused for its signature (a ``SigningRefusal``, :mod:`simulator.sitl.signing`). SETUP_SIGNING installs
the key it carries on every link, as PX4 does, whenever it reaches a handler: while signing is on only
a SETUP_SIGNING signed with the current key gets here; with signing off, any does.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from simulator.airframe import GRAVITY
from simulator.autopilot import InvalidSetpoint
from simulator.sitl import px4_modes
from simulator.sitl.mav_commands import Commands
from simulator.sitl.messages import MessageBuilders
from simulator.sitl.param_effects import apply_param
from simulator.sitl.setpoints import SetpointError, attitude_target, position_target_global, position_target_local
from simulator.sitl.signing import REFUSED
from simulator.sitl.state import SitlState
from simulator.sitl.transport import COMPONENT_ID, SYSTEM_ID, Outgoing

M = mavlink
BROADCAST = 0  # target_system / target_component 0: every system / component
FTP_PAYLOAD = 251  # bytes in FILE_TRANSFER_PROTOCOL.payload
_FTP_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset


def _for_us(m) -> bool:
    sysid = getattr(m, "target_system", BROADCAST)
    comp = getattr(m, "target_component", BROADCAST)
    return sysid in (BROADCAST, SYSTEM_ID) and comp in (BROADCAST, COMPONENT_ID)


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


class Handlers:
    """Message handlers over the SITL's state. ``on_setpoint`` is called for each setpoint accepted."""

    def __init__(self, state: SitlState, builders: MessageBuilders, out: Outgoing,
                 on_setpoint: Callable[[], None], link_names: Sequence[str] = ()) -> None:
        self.state = state
        self.sim = state.sim
        self.out = out
        self.on_setpoint = on_setpoint
        self.link_names = tuple(link_names)
        self.commands = Commands(state, builders, out, self.refuse)
        self.link = 0  # index of the link the current message came from
        self.messages = {
            "COMMAND_LONG": self.on_command_long, "COMMAND_INT": self.on_command_int,
            "PARAM_REQUEST_LIST": self.on_param_list, "PARAM_REQUEST_READ": self.on_param_read,
            "PARAM_SET": self.on_param_set, "SET_POSITION_TARGET_LOCAL_NED": self.on_position_target_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self.on_position_target_global,
            "SET_ATTITUDE_TARGET": self.on_attitude_target, "SET_MODE": self.on_set_mode,
            "TIMESYNC": self.on_timesync, "PING": self.on_ping, "MISSION_REQUEST_LIST": self.on_mission_request_list,
            "MISSION_CLEAR_ALL": self.on_mission_clear, "MISSION_COUNT": self.on_mission_count,
            "FILE_TRANSFER_PROTOCOL": self.on_ftp, "SETUP_SIGNING": self.on_setup_signing,
        }

    def send(self, msg) -> None:
        """To the link the current message came from."""
        self.out.send(self.link, msg)

    def handle(self, link_index: int, m) -> None:
        if m.get_type() == REFUSED:  # whatever system it claims to be from
            self.link = link_index
            self.on_signing_refused(m)
            return
        if m.get_srcSystem() == SYSTEM_ID and m.get_srcComponent() == COMPONENT_ID:
            return  # our own traffic echoed back
        fn = self.messages.get(m.get_type())
        if fn is not None and _for_us(m):
            self.link = link_index
            fn(m)

    @property
    def link_name(self) -> str:
        return self.link_names[self.link] if self.link < len(self.link_names) else str(self.link)

    def refuse(self, kind: str, label: str, text: str, statustext: bool = True) -> None:
        """Count one refused input of ``kind`` (``refusals.KINDS``) from the current link and announce it
        (STATUSTEXT WARNING, or only the event log) at most once a wall second per ``label``."""
        refusals = self.state.refusals
        refusals.add(kind, self.link_name)
        if refusals.report_due(f"{kind}/{label}"):
            if statustext:
                self.out.statustext(text, M.MAV_SEVERITY_WARNING)
            else:
                self.out.log(text)

    # ------------------------------------------------------------------ signing
    def on_signing_refused(self, m) -> None:
        what = "unsigned" if m.kind == "unsigned" else "badly signed or replayed"
        self.refuse(m.kind, m.kind, f"signing: refused {what} {m.msg_name} from {m.src[0]}/{m.src[1]}")

    def on_setup_signing(self, m) -> None:
        key = bytes(m.secret_key)
        off = not any(key)  # all zeros: signing off (PX4 also needs initial_timestamp 0; we do not)
        self.out.set_signing_key(None if off else key, m.initial_timestamp)
        who = f"{m.get_srcSystem()}/{m.get_srcComponent()}"
        self.out.statustext(f"signing {'off' if off else 'key changed'} by {who}", M.MAV_SEVERITY_NOTICE)

    # ------------------------------------------------------------------ commands and modes
    def on_command_long(self, m) -> None:
        self.commands.run(self.link, m, m.command,
                          [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7])

    def on_command_int(self, m) -> None:
        self.commands.run(self.link, m, m.command, [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z],
                          frame=m.frame)

    def on_set_mode(self, m) -> None:
        if m.target_system in (BROADCAST, SYSTEM_ID) and m.base_mode & px4_modes.CUSTOM_MODE_ENABLED:
            self.commands.link, self.commands.command = self.link, M.MAV_CMD_DO_SET_MODE  # its legacy form
            self.commands.switch_mode(*px4_modes.decode_custom_mode(m.custom_mode))

    # ------------------------------------------------------------------ parameters
    def on_param_list(self, m) -> None:
        for spec in self.state.params.specs:
            self.send(self.state.params.message(spec.name))

    def on_param_read(self, m) -> None:
        specs = self.state.params.specs
        if m.param_index >= 0:
            if m.param_index < len(specs):
                self.send(self.state.params.message(specs[m.param_index].name))
            return
        name = _param_name(m.param_id)
        if name in self.state.params:
            self.send(self.state.params.message(name))

    def on_param_set(self, m) -> None:
        name = _param_name(m.param_id)
        spec = self.state.params.by_name.get(name)
        if spec is None:
            self.refuse("param", "unknown", f"PARAM_SET of unknown parameter {name!r} ignored", statustext=False)
            return
        value = self.state.params.decode(spec, m.param_value, m.param_type)
        why = apply_param(self.state, name, value)
        if why is not None:
            self.refuse("param", name, f"param {why}")
        self.out.send_all(self.state.params.message(name))  # new value, or the old one if refused

    # ------------------------------------------------------------------ setpoints
    def _setpoint(self, build) -> None:
        try:
            self.sim.autopilot.set_target(build())
        except SetpointError as e:
            self.refuse("setpoint", e.reason, str(e))
            return
        except InvalidSetpoint as e:  # the autopilot's own check (the bounds above are tighter)
            self.refuse("setpoint", "autopilot", f"offboard: {e}"[:200])
            return
        self.on_setpoint()

    def on_position_target_local(self, m) -> None:
        self._setpoint(lambda: self._from_telemetry_frame(position_target_local(m, self.sim.control_estimate)))

    def _from_telemetry_frame(self, target):
        """With injection="observation" only the telemetry is spoofed, so a client's local-NED position
        setpoint is expressed in the spoofed frame; map it into the frame the autopilot flies in (the
        same offset the in-process env applies with setpoint_base="control"). Identity otherwise."""
        if self.sim.injection == "observation" and target.pos is not None:
            target.pos = target.pos + (self.sim.control_estimate.pos - self.sim.estimate.pos)
        return target

    def on_position_target_global(self, m) -> None:
        self._setpoint(lambda: position_target_global(m, self.state.origin, self.sim.autopilot.home[2]))

    def on_attitude_target(self, m) -> None:
        af = self.sim.airframe
        hover = af.mass * GRAVITY / (4.0 * af.max_motor_thrust)
        self._setpoint(lambda: attitude_target(m, hover))

    # ------------------------------------------------------------------ small protocols
    def on_timesync(self, m) -> None:
        if m.tc1 == 0:  # a request (a reply carries our time in tc1)
            self.send(M.MAVLink_timesync_message(int(self.sim.time * 1e9), m.ts1))

    def on_ping(self, m) -> None:
        if m.target_system == BROADCAST and m.target_component == BROADCAST:
            self.send(M.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def on_mission_request_list(self, m) -> None:
        self.send(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type))

    def on_mission_clear(self, m) -> None:
        self.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), M.MAV_MISSION_ACCEPTED,
                                                m.mission_type))

    def on_mission_count(self, m) -> None:
        result = M.MAV_MISSION_ACCEPTED if m.count == 0 else M.MAV_MISSION_UNSUPPORTED
        if m.count:
            self.out.statustext("Missions are not supported by armor-mav sitl", M.MAV_SEVERITY_WARNING)
        self.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result, m.mission_type))

    def on_ftp(self, m) -> None:
        """Answer every MAVLink FTP request with a NAK (no file system), so clients fall back at once."""
        seq, session, opcode = struct.unpack_from("<HBB", bytes(m.payload))
        nak = _FTP_HEADER.pack((seq + 1) % 65536, session, M.MAV_FTP_OPCODE_NAK, 1, opcode, 0, 0, 0)
        nak += bytes([M.MAV_FTP_ERR_FILENOTFOUND])  # the one data byte: the error code
        nak += bytes(FTP_PAYLOAD - len(nak))
        self.send(M.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(), list(nak)))
