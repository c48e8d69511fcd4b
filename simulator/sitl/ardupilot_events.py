"""What the ArduPilot front adds between physics chunks: its boot texts, the GPS-glitch texts from our
estimator's gate, the EKF failsafe when the GPS is off, ArduCopter's arming texts and its auto-disarm.

- The autopilot's own events go out as ArduCopter says them ("Arming motors", "Disarming motors");
  the PX4-style mode and takeoff texts are not sent (ArduCopter shows modes only in the HEARTBEAT).
- Armed on the ground without a takeoff for DISARM_DELAY s: disarmed ("Disarming motors").
- "GPS Glitch or Compass error" (CRITICAL) when the gate starts rejecting the fix, "GPS Glitch cleared"
  when it stops.
- With SIM_GPS1_ENABLE = 0 for ``EKF_FAILSAFE_S`` while flying in a mode that needs a position:
  "EKF Failsafe: changed to LAND Mode", and LAND.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode
from simulator.sitl import ardupilot_modes as modes
from simulator.sitl.ardupilot_boot import ArduPilotBoot
from simulator.sitl.ardupilot_params import SimParams
from simulator.sitl.state import SitlState
from simulator.sitl.transport import Outgoing
from simulator.sitl.vehicle_events import after_chunk

M = mavlink
EVENT_TEXTS = {"Armed": "Arming motors", "Disarmed": "Disarming motors"}
PRFLT = ("DISARM_DELAY", None)  # the disarm itself says "Disarming motors"
EKF_FAILSAFE_S = 3.0  # s without GPS before the EKF failsafe (measured: within about 3 s)
GLITCH_TEXT, GLITCH_CLEARED = "GPS Glitch or Compass error", "GPS Glitch cleared"
FAILSAFE_TEXT = "EKF Failsafe: changed to LAND Mode"


def event_text(event: str) -> str | None:
    return EVENT_TEXTS.get(event)


class ArduPilotEvents:
    """The front's after-chunk hook for one run."""

    def __init__(self, state: SitlState, sim_params: SimParams) -> None:
        self.state = state
        self.sim_params = sim_params
        boot = state.boot
        self.boot_texts = boot.texts() if isinstance(boot, ArduPilotBoot) else []
        self.glitching = False
        self.gps_off_since: float | None = None

    def __call__(self, state: SitlState, out: Outgoing, steps: int) -> None:
        after_chunk(state, out, steps, event_text=event_text, prflt=PRFLT)
        t = state.sim.time
        while self.boot_texts and self.boot_texts[0][0] <= t:
            out.statustext(self.boot_texts.pop(0)[1], M.MAV_SEVERITY_INFO)
        while self.sim_params.notes:
            out.statustext(self.sim_params.notes.pop(0), M.MAV_SEVERITY_WARNING)
        self.sim_params.renew()
        glitching = state.sim.estimate.gps_rejected
        if glitching != self.glitching:
            self.glitching = glitching
            out.statustext(GLITCH_TEXT if glitching else GLITCH_CLEARED, M.MAV_SEVERITY_CRITICAL)
        self._gps_failsafe(out, t)
        ap = state.sim.autopilot
        if state.front_mode == modes.GUIDED and ap.mode == Mode.HOLD and ap.target is not None and ap.armed \
                and not ap.landed:  # a target that came on the ground or during the takeoff: fly it now
            ap.set_mode(Mode.OFFBOARD, state.sim.control_estimate)

    def _gps_failsafe(self, out: Outgoing, t: float) -> None:
        state, ap = self.state, self.state.sim.autopilot
        if state.gps_enabled:
            self.gps_off_since = None
            return
        if self.gps_off_since is None:
            self.gps_off_since = t
        flying = ap.armed and not ap.landed
        if flying and t - self.gps_off_since >= EKF_FAILSAFE_S and state.front_mode in modes.NEEDS_POSITION:
            ap.set_mode(modes.CORE_MODE[modes.LAND], state.sim.control_estimate)
            state.front_mode = modes.LAND
            out.statustext(FAILSAFE_TEXT, M.MAV_SEVERITY_CRITICAL)


def ardupilot_events(state: SitlState) -> ArduPilotEvents:
    """The hook for one run, with its SIM_* parameters wired into ``state`` (``SitlState.on_param``)."""
    sim_params = SimParams(state)
    state.on_param = sim_params
    return ArduPilotEvents(state, sim_params)
