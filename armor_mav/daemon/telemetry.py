"""What the daemon knows about the vehicle, updated from the autopilot's messages."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from armor_mav.daemon.link import AUTOPILOT_COMP_ID, autopilot_kind, mode_name

# EXTENDED_SYS_STATE.landed_state
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2

EARTH_RADIUS = 6_378_137.0


def ned_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float, ref: tuple[float, float, float]) -> np.ndarray:
    """Local NED of a point relative to a reference (lat, lon deg, alt m); flat earth, fine over km."""
    lat0, lon0, alt0 = ref
    n = math.radians(lat_deg - lat0) * EARTH_RADIUS
    e = math.radians(lon_deg - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
    return np.array([n, e, -(alt_m - alt0)])


@dataclass
class Telemetry:
    sysid: int | None = None
    kind: str | None = None  # px4 / ardupilot
    mode: str = ""
    custom_mode: int = 0
    armed: bool = False
    last_heartbeat: float = 0.0  # monotonic s
    landed_state: int = 0
    local: Any = None  # LOCAL_POSITION_NED
    local_rx: float = 0.0  # perf_counter s when it arrived
    attitude: Any = None  # ATTITUDE
    home: tuple[float, float, float] | None = None  # lat, lon (deg), alt (m AMSL)
    origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN
    truth_ned: np.ndarray | None = None
    truth_euler: tuple[float, float, float] | None = None
    heartbeats: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def from_autopilot(self, msg: Any) -> bool:
        return self.sysid is not None and msg.get_srcSystem() == self.sysid and \
            msg.get_srcComponent() == AUTOPILOT_COMP_ID

    def discover(self, hb: Any, want_sysid: int | None = None) -> bool:
        """Adopt the first autopilot heartbeat (compid 1, PX4 or ArduPilot, of ``want_sysid`` if given)."""
        if self.sysid is not None or hb.get_srcComponent() != AUTOPILOT_COMP_ID:
            return False
        if want_sysid is not None and hb.get_srcSystem() != want_sysid:
            return False
        kind = autopilot_kind(hb)
        if kind is None:
            return False
        self.sysid, self.kind = hb.get_srcSystem(), kind
        return True

    def on_heartbeat(self, hb: Any) -> None:
        self.custom_mode = int(hb.custom_mode)
        self.mode = mode_name(self.kind or "px4", self.custom_mode)
        self.armed = bool(hb.base_mode & 128)
        self.last_heartbeat = time.monotonic()
        self.heartbeats += 1

    def heartbeat_age(self) -> float:
        return time.monotonic() - self.last_heartbeat if self.last_heartbeat else math.inf

    def position(self) -> np.ndarray | None:
        lp = self.local
        return None if lp is None else np.array([lp.x, lp.y, lp.z], dtype=float)

    def euler(self) -> tuple[float, float, float] | None:
        a = self.attitude
        return None if a is None else (a.roll, a.pitch, a.yaw)

    def in_air(self) -> bool:
        if self.landed_state:
            return self.landed_state not in (0, LANDED_ON_GROUND)
        lp = self.local
        return self.armed and lp is not None and -lp.z > 0.5

    def reference(self) -> tuple[float, float, float] | None:
        """The geodetic point that local NED is relative to (origin, else home)."""
        return self.origin or self.home
