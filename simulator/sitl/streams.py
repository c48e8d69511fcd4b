"""Which messages each link streams, how often, and when each is next due (PX4's default rates).

SET_MESSAGE_INTERVAL applies per link. Intervals and due times are in seconds of simulated time.
"""

from __future__ import annotations

from collections.abc import Sequence

from simulator.sitl.transport import LinkSpec

# Default stream rates (Hz) per link profile, after PX4's configure_streams_to_default
# (ONBOARD for the API link; NORMAL plus the SITL overrides for the ground-station link).
# HEARTBEAT (1 Hz) is added to every link. TRUTH_MESSAGES only go to links with truth on.
DEFAULT_RATES: dict[str, dict[str, float]] = {
    "onboard": {
        "SYS_STATUS": 5, "EXTENDED_SYS_STATE": 5, "ATTITUDE": 100, "ATTITUDE_QUATERNION": 50,
        "LOCAL_POSITION_NED": 30, "GLOBAL_POSITION_INT": 50, "GPS_RAW_INT": 10, "HOME_POSITION": 0.5,
        "ALTITUDE": 10, "HIGHRES_IMU": 50, "ODOMETRY": 30, "OPTICAL_FLOW_RAD": 10, "BATTERY_STATUS": 0.5,
        "VFR_HUD": 10, "SYSTEM_TIME": 1, "HIL_STATE_QUATERNION": 30, "DEBUG_FLOAT_ARRAY": 30, "ESTIMATOR_STATUS": 1,
    },
    "normal": {
        "SYS_STATUS": 1, "EXTENDED_SYS_STATE": 1, "ATTITUDE": 50, "ATTITUDE_QUATERNION": 50,
        "LOCAL_POSITION_NED": 50, "GLOBAL_POSITION_INT": 50, "GPS_RAW_INT": 5, "HOME_POSITION": 0.5,
        "ALTITUDE": 1, "OPTICAL_FLOW_RAD": 10, "BATTERY_STATUS": 0.5, "VFR_HUD": 4, "SYSTEM_TIME": 1,
        "HIL_STATE_QUATERNION": 30, "DEBUG_FLOAT_ARRAY": 30, "ESTIMATOR_STATUS": 0.5,
    },
}
TRUTH_MESSAGES = ("HIL_STATE_QUATERNION", "DEBUG_FLOAT_ARRAY", "SIMSTATE")  # ground truth (truth.py; ArduPilot's)
HEARTBEAT_INTERVAL = 1.0  # s


class Stream:
    __slots__ = ("interval", "due")

    def __init__(self, interval: float, due: float) -> None:
        self.interval = interval
        self.due = due


class StreamTable:
    """Per link, message name -> :class:`Stream`; ``next_due`` is the earliest due time of all."""

    def __init__(self, specs: Sequence[LinkSpec], min_interval: float,
                 rates: dict[str, dict[str, float]] | None = None) -> None:
        self.specs = tuple(specs)
        self.rates = DEFAULT_RATES if rates is None else rates  # per link profile, the dialect's defaults
        self.min_interval = min_interval  # one physics step
        self.per_link: list[dict[str, Stream]] = [self._defaults(spec) for spec in self.specs]
        self.next_due = 0.0

    def _defaults(self, spec: LinkSpec) -> dict[str, Stream]:
        out = {"HEARTBEAT": Stream(HEARTBEAT_INTERVAL, 0.0)}
        for name, hz in self.rates[spec.profile].items():
            if name in TRUTH_MESSAGES and not spec.truth:
                continue
            out[name] = Stream(1.0 / hz, 0.0)
        return out

    def allowed(self, link: int, name: str) -> bool:
        """Whether ``name`` may go to ``link`` at all (ground truth only where the link has it on)."""
        return name not in TRUTH_MESSAGES or self.specs[link].truth

    def default_interval(self, link: int, name: str) -> float | None:
        if not self.allowed(link, name):
            return None
        hz = self.rates[self.specs[link].profile].get(name)
        return None if hz is None else 1.0 / hz

    def interval(self, link: int, name: str) -> float | None:
        """The current interval of ``name`` on ``link``; None if it is not streamed."""
        st = self.per_link[link].get(name)
        return None if st is None else st.interval

    def set_interval(self, link: int, name: str, interval: float | None, now: float) -> None:
        """Stream ``name`` every ``interval`` s from ``now`` on (at most once a physics step); None stops it."""
        streams = self.per_link[link]
        if interval is None:
            streams.pop(name, None)
        else:
            interval = max(interval, self.min_interval)
            old = streams.get(name)
            streams[name] = Stream(interval, now if old is None else min(old.due, now + interval))
        self.next_due = min(st.due for s in self.per_link for st in s.values())
