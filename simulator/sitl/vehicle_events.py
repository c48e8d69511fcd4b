"""What happens between physics chunks: autopilot events and failsafes, attack starts and ends, the
preflight auto-disarm and the battery."""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode
from simulator.sitl.state import SitlState
from simulator.sitl.transport import Outgoing

M = mavlink
# COM_OBL_RC_ACT -> the mode after the autopilot's own offboard-loss switch to Hold (others stay in Hold)
OFFBOARD_LOSS_MODES = {3: Mode.RTL, 4: Mode.LAND}
FLYING_MODES = (Mode.TAKEOFF, Mode.OFFBOARD, Mode.LAND)  # armed on the ground in these is not "no takeoff"


PRFLT = ("COM_DISARM_PRFLT", "Disarmed: no takeoff within COM_DISARM_PRFLT")  # PX4's auto-disarm parameter, text


def after_chunk(state: SitlState, out: Outgoing, steps: int, event_text: Callable[[str], str | None] | None = None,
                prflt: tuple[str, str | None] = PRFLT) -> None:
    """Report and act on what the last ``steps`` physics steps brought. ``event_text`` turns an autopilot event
    into the dialect's STATUSTEXT (None: not sent); ``prflt`` names the dialect's auto-disarm parameter and text."""
    sim, ap = state.sim, state.sim.autopilot
    while ap.events:
        ev = ap.events.popleft()
        text = ev if event_text is None else event_text(ev)
        if text is not None:
            out.statustext(text, M.MAV_SEVERITY_WARNING if ev.startswith("Failsafe") else M.MAV_SEVERITY_INFO)
        if ev.startswith("Failsafe: offboard"):
            offboard_loss_action(state)
    for event in state.attacks.events():
        out.statustext(event.text, M.MAV_SEVERITY_WARNING)
        if event.ended_param_attack:
            out.send_all(state.params.message("ATK_ENABLE"))
    safety_timers(state, out, steps * sim.dt, prflt)


def offboard_loss_action(state: SitlState) -> None:
    """COM_OBL_RC_ACT after the autopilot's own offboard-loss switch to Hold."""
    mode = OFFBOARD_LOSS_MODES.get(int(state.params["COM_OBL_RC_ACT"]))
    if mode is not None:
        state.sim.autopilot.set_mode(mode, state.sim.control_estimate)


def safety_timers(state: SitlState, out: Outgoing, elapsed: float, prflt: tuple[str, str | None] = PRFLT) -> None:
    """COM_DISARM_PRFLT (armed on the ground, no takeoff; ArduPilot's DISARM_DELAY) and battery accounting,
    ``elapsed`` s on."""
    sim, ap = state.sim, state.sim.autopilot
    if ap.armed:
        state.armed_time += elapsed
    param, text = prflt
    limit = state.params[param]
    if ap.armed and ap.landed and ap.mode not in FLYING_MODES and limit > 0:
        if state.armed_ground_since is None:
            state.armed_ground_since = sim.time
        elif sim.time - state.armed_ground_since > limit:
            ap.disarm()
            state.armed_ground_since = None
            if text:
                out.statustext(text, M.MAV_SEVERITY_WARNING)
    else:
        state.armed_ground_since = None
