"""What the SITL does with each incoming MAVLink message: commands, parameters, setpoints, the rest.

Messages addressed to another system or component are ignored, as PX4 does. Every
COMMAND_LONG / COMMAND_INT gets a COMMAND_ACK from 1/1 addressed to the sender; commands we do
not emulate are answered UNSUPPORTED.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator.attacks import ScenarioError
from simulator.autopilot import Mode
from simulator.sitl import px4_modes
from simulator.sitl.attack_control import (
    FAILURE_OK,
    FAILURE_UNITS,
    SPOOFING_TYPES,
    default_attack,
    describe,
    spec_from_params,
)
from simulator.sitl.params import BY_NAME, PARAMS, decode_value, encode_value
from simulator.sitl.setpoints import SetpointError, attitude_target, position_target_global, position_target_local
from simulator.sitl.telemetry import TRUTH_MESSAGES

if TYPE_CHECKING:
    from simulator.sitl.server import SitlServer

M = mavlink
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = (
    M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED,
    M.MAV_RESULT_FAILED)
FORCE_MAGIC = 21196

# autopilot parameter name -> AutopilotParams field
AUTOPILOT_FIELDS = {"MIS_TAKEOFF_ALT": "takeoff_alt", "COM_OF_LOSS_T": "offboard_loss_timeout",
                    "MPC_TKO_SPEED": "takeoff_speed", "MPC_LAND_SPEED": "land_speed", "RTL_RETURN_ALT": "rtl_alt"}


def _for_us(m) -> bool:
    sysid = getattr(m, "target_system", 0)
    comp = getattr(m, "target_component", 0)
    return sysid in (0, 1) and comp in (0, 1)


class Handlers:
    def __init__(self, server: SitlServer) -> None:
        self.srv = server
        self.link = 0  # index of the link the current message came from
        self._text_rate: dict[str, float] = {}
        self.commands = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self.cmd_arm, M.MAV_CMD_NAV_TAKEOFF: self.cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self.cmd_land, M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self.cmd_set_mode, M.MAV_CMD_REQUEST_MESSAGE: self.cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self.cmd_set_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self.cmd_get_interval,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.cmd_autopilot_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self.cmd_get_home, M.MAV_CMD_INJECT_FAILURE: self.cmd_inject_failure,
            M.MAV_CMD_DO_REPOSITION: self.cmd_reposition, M.MAV_CMD_DO_CHANGE_SPEED: self.cmd_change_speed,
        }
        self.messages = {
            "COMMAND_LONG": self.on_command_long, "COMMAND_INT": self.on_command_int,
            "PARAM_REQUEST_LIST": self.on_param_list, "PARAM_REQUEST_READ": self.on_param_read,
            "PARAM_SET": self.on_param_set, "SET_POSITION_TARGET_LOCAL_NED": self.on_position_target_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self.on_position_target_global,
            "SET_ATTITUDE_TARGET": self.on_attitude_target, "SET_MODE": self.on_set_mode,
            "TIMESYNC": self.on_timesync, "PING": self.on_ping, "MISSION_REQUEST_LIST": self.on_mission_request_list,
            "MISSION_CLEAR_ALL": self.on_mission_clear, "MISSION_COUNT": self.on_mission_count,
            "FILE_TRANSFER_PROTOCOL": self.on_ftp,
        }

    @property
    def sim(self):
        return self.srv.sim

    def send(self, msg) -> None:
        self.srv.links[self.link].send(msg)

    def handle(self, link_index: int, m) -> None:
        if m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
            return  # our own traffic echoed back
        fn = self.messages.get(m.get_type())
        if fn is not None and _for_us(m):
            self.link = link_index
            fn(m)

    def warn_once_per_second(self, text: str) -> None:
        last = self._text_rate.get(text)
        if last is None or self.sim.time - last >= 1.0:
            self._text_rate[text] = self.sim.time
            self.srv.statustext(text, M.MAV_SEVERITY_CRITICAL)

    # ------------------------------------------------------------------ commands
    def on_command_long(self, m) -> None:
        self._command(m, m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7])

    def on_command_int(self, m) -> None:
        self._command(m, m.command, [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z], frame=m.frame)

    def _command(self, m, command: int, p: list[float], frame: int | None = None) -> None:
        fn = self.commands.get(command)
        after = None
        if fn is None:
            result = UNSUPPORTED
        else:
            out = fn(p, frame)
            result, after = out if isinstance(out, tuple) else (out, None)
        self.send(M.MAVLink_command_ack_message(command, result, 0 if result else 100, 0, m.get_srcSystem(),
                                                m.get_srcComponent()))
        if after is not None:
            after()

    def _refuse(self, text: str, result: int = TEMP_REJECTED) -> int:
        self.srv.statustext(text, M.MAV_SEVERITY_CRITICAL)
        return result

    def cmd_arm(self, p, frame) -> int:
        ap = self.sim.autopilot
        if p[0] == 1:
            ok, why = ap.arm(self.sim.control_estimate)
        elif p[0] == 0:
            ok, why = ap.disarm(force=p[1] == FORCE_MAGIC)
        else:
            return self._refuse(f"Arming: param1 {p[0]:g} is neither 0 nor 1", DENIED)
        return ACCEPTED if ok else self._refuse(f"Arming denied: {why}")

    def cmd_takeoff(self, p, frame) -> int:
        ap, est = self.sim.autopilot, self.sim.control_estimate
        if not ap.armed:
            return self._refuse("Takeoff denied: disarmed")
        alt = p[6]
        if frame is not None and frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            rel = alt
        else:
            home_amsl = self.srv.origin.alt - ap.home[2]
            rel = alt - home_amsl if math.isfinite(alt) else None
        if rel is None:
            ok, why = ap.set_mode(Mode.TAKEOFF, est)
        else:
            if not 0.5 <= rel <= 500.0:
                return self._refuse(f"Takeoff denied: {rel:.1f} m above home is outside [0.5, 500]", DENIED)
            saved = ap.params
            self.srv.set_autopilot_param(takeoff_alt=float(rel))
            ok, why = ap.set_mode(Mode.TAKEOFF, est)
            ap.params = saved
        return ACCEPTED if ok else self._refuse(why)

    def cmd_land(self, p, frame) -> int:
        ok, why = self.sim.autopilot.set_mode(Mode.LAND, self.sim.control_estimate)
        return ACCEPTED if ok else self._refuse(why)

    def cmd_rtl(self, p, frame) -> int:
        if not self.sim.autopilot.armed:
            return self._refuse("RTL denied: disarmed")
        ok, why = self.sim.autopilot.set_mode(Mode.RTL, self.sim.control_estimate)
        return ACCEPTED if ok else self._refuse(why)

    def cmd_reposition(self, p, frame) -> int:
        """DO_REPOSITION (QGC/MAVSDK goto): Hold at lat (p5), lon (p6), alt AMSL (p7); NaN keeps that coordinate."""
        ap, est = self.sim.autopilot, self.sim.control_estimate
        if not ap.armed or ap.landed:
            return self._refuse("Reposition denied: not flying")
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:  # COMMAND_INT carries degE7 integers
            lat, lon = lat / 1e7, lon / 1e7
            if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) and math.isfinite(alt):
                alt += self.srv.origin.alt - ap.home[2]  # relative to home -> AMSL
        here = self.srv.origin.to_global(*est.pos)
        lat, lon, alt = (v if math.isfinite(v) else h for v, h in zip((lat, lon, alt), here, strict=True))
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED
        target = self.srv.origin.to_local(lat, lon, alt)
        if math.dist(target[:2], est.pos[:2]) > 10000:
            return self._refuse("Reposition denied: more than 10 km away", DENIED)
        ok, why = ap.set_mode(Mode.HOLD, est)
        ap.hold_pos = np.array(target, dtype=float)
        return ACCEPTED if ok else self._refuse(why)

    def cmd_change_speed(self, p, frame) -> int:
        """DO_CHANGE_SPEED: p2 horizontal speed (m/s), as MPC_XY_CRUISE; -1 keeps it."""
        speed = p[1]
        if speed == -1:
            return ACCEPTED
        why = self.apply_param("MPC_XY_CRUISE", speed) if math.isfinite(speed) else "speed must be finite"
        if why is None:
            self.srv.send_all(self._param_value("MPC_XY_CRUISE"))
            return ACCEPTED
        return self._refuse(f"Change speed denied: {why}", DENIED)

    def cmd_set_mode(self, p, frame) -> int:
        if not math.isfinite(p[0]) or not int(p[0]) & px4_modes.CUSTOM_MODE_ENABLED:
            return self._refuse("Set mode: only PX4 custom modes are supported", DENIED)
        main = int(p[1]) if math.isfinite(p[1]) else -1
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        return self._switch_mode(main, sub)

    def _switch_mode(self, main: int, sub: int) -> int:
        mode = px4_modes.mode_from_px4(main, sub)
        name = px4_modes.px4_name(main, sub)
        if mode is None:
            return self._refuse(f"Switching to {name} is currently not available")
        ap = self.sim.autopilot
        if mode in (Mode.TAKEOFF, Mode.RTL) and not ap.armed:
            return self._refuse(f"Switching to {name} is currently not available (disarmed)")
        ok, why = ap.set_mode(mode, self.sim.control_estimate)
        return ACCEPTED if ok else self._refuse(why)

    def on_set_mode(self, m) -> None:
        if m.target_system in (0, 1) and m.base_mode & px4_modes.CUSTOM_MODE_ENABLED:
            self._switch_mode(*px4_modes.decode_custom_mode(m.custom_mode))

    def _message_name(self, value: float) -> str | None:
        if not math.isfinite(value):
            return None
        return self.srv.telemetry.ids.get(int(value))

    def cmd_request_message(self, p, frame):
        name = self._message_name(p[0])
        if name is None:
            return UNSUPPORTED
        if name in TRUTH_MESSAGES and not self.srv.links[self.link].spec.truth:
            return DENIED
        msg = self.srv.telemetry.builders[name]()
        return ACCEPTED, lambda: self.send(msg)

    def cmd_autopilot_capabilities(self, p, frame):
        msg = self.srv.telemetry.autopilot_version()
        return ACCEPTED, lambda: self.send(msg)

    def cmd_get_home(self, p, frame):
        msg = self.srv.telemetry.home_position()
        return ACCEPTED, lambda: self.send(msg)

    def cmd_set_interval(self, p, frame) -> int:
        name = self._message_name(p[0])
        if name is None or name == "HEARTBEAT" or name == "AUTOPILOT_VERSION":
            return UNSUPPORTED if name is None else DENIED
        us = p[1]
        if not math.isfinite(us):
            return DENIED
        if name in TRUTH_MESSAGES and not self.srv.links[self.link].spec.truth:
            return DENIED
        if us == -1:
            self.srv.set_interval(self.link, name, None)
        elif us == 0:
            self.srv.set_interval(self.link, name, self.srv.default_interval(self.link, name))
        elif 1000 <= us <= 1e8:
            self.srv.set_interval(self.link, name, us * 1e-6)
        else:
            return DENIED
        return ACCEPTED

    def cmd_get_interval(self, p, frame):
        name = self._message_name(p[0])
        if name is None:
            return UNSUPPORTED
        st = self.srv.streams[self.link].get(name)
        us = -1 if st is None else int(st.interval * 1e6)
        msg = M.MAVLink_message_interval_message(int(p[0]), us)
        return ACCEPTED, lambda: self.send(msg)

    def cmd_inject_failure(self, p, frame) -> int:
        if self.srv.params["SYS_FAILURE_EN"] != 1:
            return self._refuse("Failure injection disabled (set SYS_FAILURE_EN to 1)", DENIED)
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return DENIED
        unit, ftype = int(p[0]), int(p[1])
        sensor = FAILURE_UNITS.get(unit)
        if sensor is None or (ftype != FAILURE_OK and ftype not in SPOOFING_TYPES):
            return UNSUPPORTED
        now = self._attack_now()
        self.sim.schedule.stop(sensor, now)
        if ftype != FAILURE_OK:
            self.srv.attack_seed += 1
            spec = default_attack(sensor, now, self.srv.attack_seed)
            self.sim.schedule.add(spec)
            self.srv.log(f"failure injection: {describe(spec)}")
        return ACCEPTED

    def _attack_now(self) -> float:
        t = self.sim.attack_time()
        return 0.0 if t is None else max(0.0, t)

    def offboard_loss_action(self) -> None:
        """COM_OBL_RC_ACT after the autopilot's own offboard-loss switch to Hold."""
        act = int(self.srv.params["COM_OBL_RC_ACT"])
        mode = {3: Mode.RTL, 4: Mode.LAND}.get(act)
        if mode is not None:
            self.sim.autopilot.set_mode(mode, self.sim.control_estimate)

    # ------------------------------------------------------------------ parameters
    def _param_value(self, name: str):
        spec = BY_NAME[name]
        return M.MAVLink_param_value_message(name.encode(), encode_value(spec, self.srv.params[name]), spec.kind,
                                             len(PARAMS), self.srv.params.index(name))

    def on_param_list(self, m) -> None:
        for spec in PARAMS:
            self.send(self._param_value(spec.name))

    def on_param_read(self, m) -> None:
        if m.param_index >= 0:
            if m.param_index < len(PARAMS):
                self.send(self._param_value(PARAMS[m.param_index].name))
            return
        name = _param_name(m.param_id)
        if name in BY_NAME:
            self.send(self._param_value(name))

    def on_param_set(self, m) -> None:
        name = _param_name(m.param_id)
        spec = BY_NAME.get(name)
        if spec is None:
            self.srv.log(f"PARAM_SET of unknown parameter {name!r} ignored")
            return
        value = decode_value(spec, m.param_value, m.param_type)
        why = self.apply_param(name, value)
        if why is not None:
            self.srv.statustext(f"param {why}", M.MAV_SEVERITY_WARNING)
        self.srv.send_all(self._param_value(name))  # new value, or the old one if refused

    def apply_param(self, name: str, value: float) -> str | None:
        """Validate and apply one parameter; None on success, else why it was refused."""
        old = self.srv.params[name]
        why = self.srv.params.set(name, value)
        if why is not None:
            return why
        if name == "ATK_ENABLE":
            why = self._attack_enable(value, old)
            if why is not None:
                self.srv.params.values[name] = old
                return why
        elif name in AUTOPILOT_FIELDS:
            self.srv.set_autopilot_param(**{AUTOPILOT_FIELDS[name]: value})
        elif name == "COM_DISARM_LAND":
            self.srv.set_autopilot_param(disarm_after_land=value if value >= 0 else 1e9)
        elif name == "MPC_XY_CRUISE":
            self.srv.set_horizontal_speed(value)
        return None

    def _attack_enable(self, value: float, old: float) -> str | None:
        sched = self.sim.schedule
        now = self._attack_now()
        if value == 1:
            self.srv.attack_seed += 1
            try:
                spec = spec_from_params(self.srv.params.values, now, self.srv.attack_seed)
            except ScenarioError as e:
                return f"ATK_ENABLE refused: {e}"
            if self.srv.param_attack is not None:
                sched.stop(self.srv.param_attack.sensor, now)
            sched.add(spec)
            self.srv.param_attack = spec
        elif self.srv.param_attack is not None:
            sched.stop(self.srv.param_attack.sensor, now)
        return None

    def param_changed_internally(self, name: str, value: float) -> None:
        self.srv.params.values[name] = value
        self.srv.send_all(self._param_value(name))

    # ------------------------------------------------------------------ setpoints
    def _setpoint(self, build) -> None:
        try:
            target = build()
        except SetpointError as e:
            self.warn_once_per_second(str(e))
            return
        self.sim.autopilot.set_target(target)
        self.srv.note_setpoint()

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
        self._setpoint(lambda: position_target_global(m, self.srv.origin, self.sim.autopilot.home[2]))

    def on_attitude_target(self, m) -> None:
        af = self.sim.airframe
        hover = af.mass * 9.81 / (4.0 * af.max_motor_thrust)
        self._setpoint(lambda: attitude_target(m, hover))

    # ------------------------------------------------------------------ small protocols
    def on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self.send(M.MAVLink_timesync_message(int(self.sim.time * 1e9), m.ts1))

    def on_ping(self, m) -> None:
        if m.target_system == 0 and m.target_component == 0:
            self.send(M.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def on_mission_request_list(self, m) -> None:
        self.send(M.MAVLink_mission_count_message(m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type))

    def on_mission_clear(self, m) -> None:
        self.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), M.MAV_MISSION_ACCEPTED,
                                                m.mission_type))

    def on_mission_count(self, m) -> None:
        result = M.MAV_MISSION_ACCEPTED if m.count == 0 else M.MAV_MISSION_UNSUPPORTED
        if m.count:
            self.srv.statustext("Missions are not supported by armor-mav sitl", M.MAV_SEVERITY_WARNING)
        self.send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result, m.mission_type))

    def on_ftp(self, m) -> None:
        """Answer every MAVLink FTP request with a NAK (no file system), so clients fall back at once."""
        payload = bytes(m.payload)
        seq, session, opcode = struct.unpack_from("<HBB", payload)
        nak = struct.pack("<HBBBBBBI", (seq + 1) % 65536, session, 129, 1, opcode, 0, 0, 0) + bytes([10])
        nak += bytes(251 - len(nak))
        self.send(M.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(), list(nak)))


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]
