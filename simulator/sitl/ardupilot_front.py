"""The ArduPilot dialect's commands and message handlers: what ArduCopter does differently from PX4.

Only the differences live here; the rest is the shared :class:`~simulator.sitl.mav_commands.Commands`
and :class:`~simulator.sitl.handlers.Handlers`.

- **Modes** are Copter numbers (``ardupilot_modes.py``), from DO_SET_MODE (p2) and SET_MODE
  (custom_mode); SET_MODE is answered with a COMMAND_ACK for command 11, as ArduPilot does.
- **GUIDED** flies the last SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT / SET_ATTITUDE_TARGET it got
  and holds it: no setpoint stream is needed. A target sent on the ground is kept and flown once the
  vehicle is up. A target sent during the takeoff ends it, as measured on ArduCopter SITL: before the
  vehicle has left the ground it stays there (and disarms DISARM_DELAY s after arming), in the climb it
  flies the target. Outside GUIDED setpoints are ignored.
- **NAV_TAKEOFF** climbs to p7 m above home, only in GUIDED, armed and on the ground (else FAILED).
- **Arming** is refused with FAILED, in RTL and LAND ("Mode not armable") and without a position
  estimate ("Arm: Need Position Estimate").
- **REQUEST_DATA_STREAM** sets the rate of a whole group (``ardupilot_messages.STREAM_GROUPS``).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode
from simulator.sitl import ardupilot_modes as modes
from simulator.sitl.ardupilot_boot import NO_POSITION
from simulator.sitl.ardupilot_messages import STREAM_GROUPS, stream_interval
from simulator.sitl.handlers import BROADCAST, Handlers
from simulator.sitl.mav_commands import ACCEPTED, FAILED, Commands
from simulator.sitl.param_effects import set_autopilot_params
from simulator.sitl.transport import SYSTEM_ID

LIFTOFF_M = 0.3  # m above home: below this a cancelled take-off has not left the ground

M = mavlink
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
NEVER = 1e9  # s: GUIDED has no setpoint-loss timeout


class ArduPilotCommands(Commands):
    ARM_REFUSED = FAILED
    SPEED_PARAM = ("WPNAV_SPEED", 100.0)

    @property
    def mode(self) -> int:
        return modes.STABILIZE if self.state.front_mode is None else self.state.front_mode

    def positioned(self) -> bool:
        """Whether the EKF has a position: GPS on and the origin set."""
        return self.state.gps_enabled and "LOCAL_POSITION_NED" not in self.state.boot.withheld(self.sim.time)

    def cmd_arm(self, p, frame) -> int:
        if p[0] == 1 and not self.sim.autopilot.armed:
            if self.mode not in modes.ARMABLE:
                return self._refuse("Arm: Mode not armable", FAILED)
            if not self.state.gps_enabled and self.mode in modes.NEEDS_POSITION:
                return self._refuse(NO_POSITION, FAILED)
        return super().cmd_arm(p, frame)

    def cmd_takeoff(self, p, frame) -> int:
        ap = self.sim.autopilot
        if self.mode != modes.GUIDED or not ap.armed or not ap.landed:
            return self._refuse("Takeoff: needs GUIDED, armed, on the ground", FAILED)
        if math.isnan(p[6]):
            return self._invalid("altitude is NaN")
        return super().cmd_takeoff(p, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)  # ArduCopter: p7 is above home

    def cmd_land(self, p, frame) -> int:
        return self.switch_copter(modes.LAND)

    def cmd_rtl(self, p, frame) -> int:
        return self.switch_copter(modes.RTL)

    def cmd_reposition(self, p, frame) -> int:
        result = super().cmd_reposition(p, frame)
        if result == ACCEPTED:
            self.state.front_mode = modes.GUIDED  # ArduCopter flies a reposition in GUIDED
            self.sim.autopilot.target = None
        return result

    def cmd_set_mode(self, p, frame) -> int:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return self._invalid("mode is not finite")
        if not int(p[0]) & CUSTOM:
            return self._refuse("Set mode: only Copter custom modes are supported", FAILED)
        return self.switch_copter(int(p[1]))

    def switch_copter(self, number: int) -> int:
        """To Copter mode ``number``, from DO_SET_MODE, SET_MODE or another command."""
        name = modes.name(number)
        ap, est = self.sim.autopilot, self.sim.control_estimate
        why = None
        if number not in modes.EMULATED:
            why = "not emulated by armor-mav sitl"
        elif number in modes.NEEDS_POSITION and not self.positioned():
            why = "requires position"
        elif number == modes.STABILIZE and not ap.landed:
            why = "no RC in armor-mav sitl"
        if why is not None:
            return self._refuse(f"Mode change to {name} failed: {why}", FAILED)
        core = modes.CORE_MODE[number]
        if number == modes.GUIDED and self.mode == modes.GUIDED:
            return ACCEPTED  # already guided: keep flying
        if number == modes.GUIDED:
            ap.target = None  # entering GUIDED holds where the vehicle is, until a target comes
        ok, text = ap.set_mode(core, est)
        if not ok:
            return self._refuse(f"Mode change to {name} failed: {text}", FAILED)
        self.state.front_mode = number
        return ACCEPTED


class ArduPilotHandlers(Handlers):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.commands = ArduPilotCommands(self.state, self.commands.builders, self.out, self.refuse)
        self.messages["REQUEST_DATA_STREAM"] = self.on_request_data_stream
        self.state.front_mode = modes.STABILIZE
        set_autopilot_params(self.sim.autopilot, offboard_loss_timeout=NEVER)

    def on_set_mode(self, m) -> None:
        if m.target_system not in (BROADCAST, SYSTEM_ID):
            return
        c = self.commands
        c.link, c.command = self.link, M.MAVLINK_MSG_ID_SET_MODE
        result = c.switch_copter(int(m.custom_mode)) if m.base_mode & CUSTOM else FAILED
        self.send(M.MAVLink_command_ack_message(M.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, m.get_srcSystem(),
                                                m.get_srcComponent()))

    def on_request_data_stream(self, m) -> None:
        names = STREAM_GROUPS.get(int(m.req_stream_id))
        if names is None:
            return
        interval = stream_interval(int(m.req_message_rate), bool(m.start_stop))
        streams = self.state.streams
        for name in names:
            if streams.allowed(self.link, name):
                streams.set_interval(self.link, name, interval, self.sim.time)

    def _end_takeoff(self) -> None:
        """A target during NAV_TAKEOFF ends it. Still on the ground, ArduCopter's position control does nothing
        while landed: the vehicle stays down and its auto-disarm counts from the arming, as it never left."""
        ap, est = self.sim.autopilot, self.sim.control_estimate
        if est.pos[2] > ap.home[2] - LIFTOFF_M:
            ap.set_mode(Mode.HOLD, est)
            ap.landed = True
            self.state.armed_ground_since = self.sim.time - (ap.time - ap.arm_time)
        else:
            ap.set_mode(Mode.OFFBOARD, est)

    def _setpoint(self, build) -> None:
        """GUIDED only: the target is kept and flown (held) from then on, once the vehicle is in the air."""
        if self.state.front_mode != modes.GUIDED:
            self.on_setpoint()  # ignored, but it still grants lockstep time
            return
        super()._setpoint(build)
        ap = self.sim.autopilot
        if ap.mode == Mode.TAKEOFF and ap.target is not None:
            self._end_takeoff()
        if ap.target is not None and ap.armed and not ap.landed and ap.mode not in (Mode.OFFBOARD, Mode.TAKEOFF):
            ap.set_mode(Mode.OFFBOARD, self.sim.control_estimate)
