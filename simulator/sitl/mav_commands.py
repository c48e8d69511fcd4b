"""COMMAND_LONG and COMMAND_INT: what each emulated MAV_CMD does, and its COMMAND_ACK.

Every command gets a COMMAND_ACK addressed to the sender; commands we do not emulate are
answered UNSUPPORTED. A refusal the operator should see also goes out as a STATUSTEXT (at most
once a wall second per command). A parameter that is infinite, or NaN or out of range where the
command acts on it, gets DENIED and is counted as refused input; NaN keeps PX4's meaning where it
has one (NAV_TAKEOFF altitude: MIS_TAKEOFF_ALT; DO_REPOSITION coordinates: keep the current one).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode
from simulator.sitl import px4_modes
from simulator.sitl.attack_control import describe, failure_supported
from simulator.sitl.input_limits import MAX_REPOSITION, MAX_SETPOINT_DISTANCE
from simulator.sitl.messages import MessageBuilders
from simulator.sitl.param_effects import apply_param, set_autopilot_params
from simulator.sitl.state import SitlState
from simulator.sitl.transport import Outgoing

M = mavlink
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = (
    M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED,
    M.MAV_RESULT_FAILED)
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4)
RELATIVE_ALT_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
MIN_INTERVAL_US, MAX_INTERVAL_US = 1000, 1e8  # SET_MESSAGE_INTERVAL bounds
NOT_INTERVAL = ("HEARTBEAT", "AUTOPILOT_VERSION")  # messages whose interval cannot be set

# A handler returns the result, or the result and what to send after the ACK.
Result = int | tuple[int, Callable[[], None]]
# refuse(kind, label, text): count a refused input and announce it (Handlers.refuse)
Refuse = Callable[[str, str, str], None]


def command_name(command: int) -> str:
    entry = M.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


class Commands:
    """The MAV_CMD handlers over the SITL's state; :meth:`run` executes one command from one link.

    PX4's semantics; a dialect's front overrides what differs (``ardupilot_front.py``)."""

    ARM_REFUSED = TEMP_REJECTED  # the answer to an arming the pre-arm checks refuse
    SPEED_PARAM = ("MPC_XY_CRUISE", 1.0)  # DO_CHANGE_SPEED sets this parameter, in m/s times the scale

    def __init__(self, state: SitlState, builders: MessageBuilders, out: Outgoing, refuse: Refuse) -> None:
        self.state = state
        self.sim = state.sim
        self.builders = builders
        self.out = out
        self.refuse = refuse
        self.link = 0  # the link the current command came from
        self.command = 0  # the command being run
        self.table: dict[int, Callable[[list[float], int | None], Result]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self.cmd_arm, M.MAV_CMD_NAV_TAKEOFF: self.cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self.cmd_land, M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self.cmd_set_mode, M.MAV_CMD_REQUEST_MESSAGE: self.cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self.cmd_set_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self.cmd_get_interval,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self.cmd_autopilot_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self.cmd_get_home, M.MAV_CMD_INJECT_FAILURE: self.cmd_inject_failure,
            M.MAV_CMD_DO_REPOSITION: self.cmd_reposition, M.MAV_CMD_DO_CHANGE_SPEED: self.cmd_change_speed,
        }

    def run(self, link: int, m, command: int, p: list[float], frame: int | None = None) -> None:
        """Execute ``command`` with params ``p`` (``frame`` for COMMAND_INT), ACK it to ``m``'s sender."""
        self.link, self.command = link, command
        fn = self.table.get(command)
        after = None
        infinite = [k + 1 for k, v in enumerate(p) if math.isinf(v)]
        if fn is None:
            result = UNSUPPORTED
        elif infinite:
            result = self._invalid(f"param {infinite[0]} is infinite", "non-finite")
        else:
            try:
                out = fn(p, frame)
                result, after = out if isinstance(out, tuple) else (out, None)
            except Exception as e:  # noqa: BLE001 - a bad command must never stop the vehicle
                self.refuse("error", command_name(command), f"sitl: error in {command_name(command)}: {e}"[:200])
                result = FAILED
        self.out.send(link, M.MAVLink_command_ack_message(command, result, 0 if result else 100, 0,
                                                          m.get_srcSystem(), m.get_srcComponent()))
        if after is not None:
            after()

    def _reply(self, msg) -> Callable[[], None]:
        link = self.link
        return lambda: self.out.send(link, msg)

    def _refuse(self, text: str, result: int = TEMP_REJECTED) -> int:
        """Refused for the vehicle's state (not counted as bad input)."""
        if self.state.refusals.report_due(f"state/{self.command}"):
            self.out.statustext(text, M.MAV_SEVERITY_CRITICAL)
        return result

    def _invalid(self, why: str, label: str = "value") -> int:
        """DENIED for a parameter value: counted as refused input."""
        name = command_name(self.command)
        self.refuse("command", f"{self.command}/{label}", f"{name} denied: {why}")
        return DENIED

    def _home_amsl(self) -> float:
        return self.state.origin.alt - self.sim.autopilot.home[2]

    # ------------------------------------------------------------------ flight
    def cmd_arm(self, p, frame) -> int:
        ap = self.sim.autopilot
        failing = self.state.boot.prearm_failure(self.sim.time) if p[0] == 1 else None
        if failing is not None:  # still booting: PX4 names the failing check, then denies
            if self.state.refusals.report_due(f"state/{self.command}"):
                self.out.statustext(failing, M.MAV_SEVERITY_CRITICAL)
                if self.state.boot.denied_text:
                    self.out.statustext(self.state.boot.denied_text, M.MAV_SEVERITY_CRITICAL)
            return self.ARM_REFUSED
        if p[0] == 1:
            ok, why = ap.arm(self.sim.control_estimate)
        elif p[0] == 0:
            ok, why = ap.disarm(force=p[1] == FORCE_MAGIC)
        else:
            return self._invalid(f"param1 {p[0]:g} is neither 0 nor 1")
        return ACCEPTED if ok else self._refuse(f"Arming denied: {why}", self.ARM_REFUSED)

    def cmd_takeoff(self, p, frame) -> int:
        ap, est = self.sim.autopilot, self.sim.control_estimate
        if not ap.armed:
            return self._refuse("Takeoff denied: disarmed")
        alt = p[6]
        if math.isnan(alt):
            rel = None  # PX4: MIS_TAKEOFF_ALT
        elif frame is not None and frame in RELATIVE_ALT_FRAMES:
            rel = alt
        else:
            rel = alt - self._home_amsl()
        if rel is None:
            ok, why = ap.set_mode(Mode.TAKEOFF, est)
        else:
            if not 0.5 <= rel <= 500.0:
                return self._invalid(f"{rel:.1f} m above home is outside [0.5, 500]")
            saved = ap.params
            set_autopilot_params(ap, takeoff_alt=float(rel))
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
        ap, est, origin = self.sim.autopilot, self.sim.control_estimate, self.state.origin
        if not ap.armed or ap.landed:
            return self._refuse("Reposition denied: not flying")
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:  # COMMAND_INT carries degE7 integers
            lat, lon = lat / 1e7, lon / 1e7
            if frame in RELATIVE_ALT_FRAMES and math.isfinite(alt):
                alt += self._home_amsl()  # relative to home -> AMSL
        here = origin.to_global(*est.pos)
        lat, lon, alt = (v if math.isfinite(v) else h for v, h in zip((lat, lon, alt), here, strict=True))
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return self._invalid(f"lat/lon {lat:g}, {lon:g} invalid")
        target = origin.to_local(lat, lon, alt)
        if math.dist(target[:2], est.pos[:2]) > MAX_REPOSITION:
            return self._invalid(f"more than {MAX_REPOSITION / 1000:g} km away")
        if math.hypot(*target) > MAX_SETPOINT_DISTANCE:
            return self._invalid(f"more than {MAX_SETPOINT_DISTANCE / 1000:g} km from the origin")
        ok, why = ap.set_mode(Mode.HOLD, est)
        ap.hold_pos = np.array(target, dtype=float)
        return ACCEPTED if ok else self._refuse(why)

    def cmd_change_speed(self, p, frame) -> int:
        """DO_CHANGE_SPEED: p2 horizontal speed (m/s), as MPC_XY_CRUISE; -1 keeps it."""
        speed = p[1]
        if speed == -1:
            return ACCEPTED
        name, scale = self.SPEED_PARAM
        why = apply_param(self.state, name, speed * scale) if math.isfinite(speed) else "speed must be finite"
        if why is None:
            self.out.send_all(self.state.params.message(name))
            return ACCEPTED
        return self._invalid(why)

    def cmd_set_mode(self, p, frame) -> int:
        if not math.isfinite(p[0]):
            return self._invalid(f"param1 {p[0]} is not a mode")
        if not int(p[0]) & px4_modes.CUSTOM_MODE_ENABLED:
            return self._refuse("Set mode: only PX4 custom modes are supported", DENIED)
        main = int(p[1]) if math.isfinite(p[1]) else -1
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        return self.switch_mode(main, sub)

    def switch_mode(self, main: int, sub: int) -> int:
        """To PX4 mode (main, sub), from DO_SET_MODE or the legacy SET_MODE message."""
        mode = px4_modes.mode_from_px4(main, sub)
        name = px4_modes.px4_name(main, sub)
        if mode is None:
            return self._refuse(f"Switching to {name} is currently not available")
        ap = self.sim.autopilot
        if mode in (Mode.TAKEOFF, Mode.RTL) and not ap.armed:
            return self._refuse(f"Switching to {name} is currently not available (disarmed)")
        ok, why = ap.set_mode(mode, self.sim.control_estimate)
        return ACCEPTED if ok else self._refuse(why)

    # ------------------------------------------------------------------ messages and streams
    def _message_name(self, value: float) -> str | None:
        if not math.isfinite(value):
            return None
        return self.builders.names.get(int(value))

    def cmd_request_message(self, p, frame) -> Result:
        if p[0] == M.MAVLINK_MSG_ID_STATUSTEXT:  # the refused-input counters, to the asking link only
            link = self.link
            return ACCEPTED, lambda: self.out.statustext(self.state.refusals.summary(), link=link)
        name = self._message_name(p[0])
        if name is None:
            return UNSUPPORTED
        if not self.state.streams.allowed(self.link, name) or name in self.state.boot.withheld(self.sim.time):
            return DENIED
        return ACCEPTED, self._reply(self.builders.builders[name]())

    def cmd_autopilot_capabilities(self, p, frame) -> Result:
        return ACCEPTED, self._reply(self.builders.autopilot_version())

    def cmd_get_home(self, p, frame) -> Result:
        if "HOME_POSITION" in self.state.boot.withheld(self.sim.time):
            return DENIED
        return ACCEPTED, self._reply(self.builders.home_position())

    def cmd_set_interval(self, p, frame) -> int:
        name = self._message_name(p[0])
        if name is None or name in NOT_INTERVAL:
            return UNSUPPORTED if name is None else DENIED
        us = p[1]
        if not math.isfinite(us):
            return self._invalid(f"interval {us} is not finite")
        streams = self.state.streams
        if not streams.allowed(self.link, name):
            return DENIED
        now = self.sim.time
        if us == -1:
            streams.set_interval(self.link, name, None, now)
        elif us == 0:
            streams.set_interval(self.link, name, streams.default_interval(self.link, name), now)
        elif MIN_INTERVAL_US <= us <= MAX_INTERVAL_US:
            streams.set_interval(self.link, name, us * 1e-6, now)
        else:
            return self._invalid(f"interval {us:g} us outside [{MIN_INTERVAL_US}, {MAX_INTERVAL_US:g}]")
        return ACCEPTED

    def cmd_get_interval(self, p, frame) -> Result:
        name = self._message_name(p[0])
        if name is None:
            return UNSUPPORTED
        interval = self.state.streams.interval(self.link, name)
        us = -1 if interval is None else int(interval * 1e6)
        return ACCEPTED, self._reply(M.MAVLink_message_interval_message(int(p[0]), us))

    # ------------------------------------------------------------------ attacks
    def cmd_inject_failure(self, p, frame) -> int:
        if self.state.params["SYS_FAILURE_EN"] != 1:
            return self._refuse("Failure injection disabled (set SYS_FAILURE_EN to 1)", DENIED)
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return self._invalid("failure unit and type must be finite")
        unit, ftype = int(p[0]), int(p[1])
        if not failure_supported(unit, ftype):
            return UNSUPPORTED
        spec = self.state.attacks.inject_failure(unit, ftype)
        if spec is not None:
            self.out.log(f"failure injection: {describe(spec)}")
        return ACCEPTED
