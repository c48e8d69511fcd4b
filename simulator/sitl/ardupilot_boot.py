"""ArduCopter's boot as measured on a real ArduCopter SITL (issue 12), scaled by ``--boot-delay S``.

``S`` is when the EKF gets its origin (measured: about 21 s). The GPS has its 3D fix from
``GPS_FRACTION * S`` (measured: 11 s), LOCAL_POSITION_NED, GLOBAL_POSITION_INT, HOME_POSITION and
GPS_GLOBAL_ORIGIN exist only from ``S`` on, and arming is refused until ``READY_FRACTION * S``
(measured: 43 s) with ArduPilot's text. ``S = 0`` is a vehicle that is ready at once.
"""

from __future__ import annotations

from dataclasses import dataclass

from simulator.sitl.boot import Boot

MEASURED_ORIGIN_S = 21.0  # s after start, EKF3 origin set (the default --boot-delay of the ArduPilot dialect)
GPS_FRACTION = 11.0 / 21.0  # of the origin delay: the GPS 3D fix
READY_FRACTION = 43.0 / 21.0  # of the origin delay: arming allowed
NO_POSITION = "Arm: Need Position Estimate"
PREARM_NO_POSITION = "PreArm: Need Position Estimate"


@dataclass(frozen=True)
class ArduPilotBoot(Boot):
    delay: float = MEASURED_ORIGIN_S
    denied_text: str | None = None  # ArduPilot says only what failed

    def gps_fixed(self, t: float) -> bool:
        return t >= GPS_FRACTION * self.delay

    def prearm_failure(self, t: float) -> str | None:
        return None if t >= READY_FRACTION * self.delay else NO_POSITION

    def texts(self) -> list[tuple[float, str]]:
        """(simulated s, STATUSTEXT) of the boot's milestones, in time order."""
        if self.delay <= 0:
            return []
        return [(0.0, PREARM_NO_POSITION), (self.delay, "EKF3 IMU0 origin set"),
                (self.delay, "EKF3 IMU0 is using GPS")]
