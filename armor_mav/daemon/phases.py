"""The daemon's phases and exit codes (see ``armor-mav connect --help``).

Exit codes: 0 mission done or stopped by the user/SIGTERM after a clean hand-back, 1 internal
error, 2 refused to start (e.g. on the ground without --takeoff, no autopilot found), 3 link lost
(no heartbeat: the autopilot's own offboard-loss failsafe takes over), 4 yielded to the pilot
(the mode was changed out of OFFBOARD by someone else: the daemon stops commanding at once and
never switches back), 5 the flight ended as for 0 but the flight log failed on the way (disk full,
permission, I/O error: logging stopped, the flight went on, see the summary's ``log_failed``),
6 the autopilot rebooted (its frame sequence and clock started again: the daemon stops commanding at
once and hands nothing back, the rebooted autopilot is in its own boot mode).
"""

from __future__ import annotations

DISCOVER, SETUP, TAKEOFF, PRESTREAM, ACTIVE, HANDBACK, DONE, YIELDED, REBOOTED = (
    "discover", "setup", "takeoff", "prestream", "active", "handback", "done", "yielded", "rebooted")
EXIT_OK, EXIT_ERROR, EXIT_REFUSED, EXIT_LINK_LOST, EXIT_YIELDED, EXIT_LOG_FAILED, EXIT_REBOOTED = 0, 1, 2, 3, 4, 5, 6
# Phases in which the daemon commands the vehicle: a reboot of the autopilot ends the flight here.
COMMANDING_PHASES = (TAKEOFF, PRESTREAM, ACTIVE, HANDBACK)
# Phases in which every tick sends a hold setpoint at the current position: proof of life for the
# autopilot (PX4 accepts setpoints in any mode and applies them only in OFFBOARD), and the clock
# of a lockstep SITL. Setpoints stop for good once the daemon yields or is done.
KEEPALIVE_PHASES = (SETUP, TAKEOFF, PRESTREAM, HANDBACK)


def keeps_alive(phase: str, ardupilot: bool) -> bool:
    """Whether a tick in ``phase`` sends a hold setpoint (``KEEPALIVE_PHASES``). Not during ArduPilot's take-off:
    ArduCopter needs no setpoint stream in GUIDED, and a position target there ends its NAV_TAKEOFF at once
    (measured on ArduCopter SITL: targets at the position on the ground kept it there until it disarmed itself)."""
    return phase in KEEPALIVE_PHASES and not (ardupilot and phase == TAKEOFF)


class Stop(Exception):
    """Ends the mission sequence with an exit code."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code, self.reason = code, reason
