"""What one run of the daemon is told: where the autopilot is, what to fly, and its time limits."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from armor_mav.daemon.alerts import AlertConfig
from armor_mav.daemon.connection import LinkUrl
from armor_mav.daemon.safety import SafetyConfig
from armor_mav.observation import CONTROL_HZ


@dataclass
class DaemonConfig:
    url: LinkUrl
    controller: str = "pid"
    sysid: int | None = None  # the autopilot to fly; None = the first one heard
    waypoints: list[tuple[float, float, float]] = field(default_factory=lambda: [(0.0, 0.0, -5.0)])
    acceptance_radius: float = 1.0  # m, distance that counts as "at the waypoint" (from the believed position)
    settle_s: float = 1.0  # s (autopilot time) inside the radius before the waypoint counts
    takeoff_alt: float | None = None
    rate_hz: float = CONTROL_HZ
    log_dir: Path | None = Path("logs")
    log_max_bytes: int | None = None  # start a new log part once the current one is this big; None = no limit
    tlog: Path | None = None  # also write every MAVLink frame received and sent here (standard tlog format)
    exit_at_goal: bool = False
    fly_for_s: float | None = None  # stop after this long in control (autopilot clock)
    land_at_end: bool = False
    heartbeat_timeout_s: float = 3.0
    discover_timeout_s: float = 30.0
    telemetry_timeout_s: float = 10.0  # for the first telemetry (ATTITUDE) after discovery
    ready_timeout_s: float = 120.0  # for the position estimate and an accepted arming, through the autopilot's boot
    prestream_s: float = 0.5  # autopilot time of hold setpoints before asking for OFFBOARD
    mode_timeout_s: float = 5.0
    takeoff_timeout_s: float = 60.0
    stale_wall_s: float = 0.5  # no LOCAL_POSITION_NED for this long (wall) -> stale
    guard_s: float = 0.2  # in control, no setpoint for this long (wall) -> the guard thread sends a hold
    status_every_s: float = 5.0
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    alerts: AlertConfig = field(default_factory=AlertConfig)
    verbose: bool = True

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["url"] = str(self.url)
        d["log_dir"] = str(self.log_dir) if self.log_dir else None
        d["tlog"] = str(self.tlog) if self.tlog else None
        return d
