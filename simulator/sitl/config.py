"""What one ``armor-mav sitl`` run is asked to do: :class:`SitlConfig` and the default links and home."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

from simulator.sitl.geo import GeoOrigin
from simulator.sitl.transport import LinkSpec

DEFAULT_HOME = GeoOrigin(47.397742, 8.545594, 488.0)  # PX4 SITL's default (Zurich)


def default_links(truth_on_companion: bool = False) -> tuple[LinkSpec, ...]:
    """PX4 SITL's two links: the companion / offboard API link and the ground-station link."""
    return (LinkSpec(14580, 14540, "onboard", truth_on_companion, "api"),
            LinkSpec(18570, 14550, "normal", True, "gcs"))


@dataclass
class SitlConfig:
    airframe: str = "x500"
    speed: float = 1.0
    lockstep: bool = False
    lockstep_period: float = 1.0 / 30.0  # s of simulated time granted per setpoint
    lockstep_timeout: float = 0.5  # wall s without a setpoint before free-running at real time; 0 = never
    scenario: str | None = None
    home: GeoOrigin = DEFAULT_HOME
    seed: int = 0
    injection: str = "estimator"
    sensors: str = "realistic"  # the sensor error model (simulator.sensors.SENSOR_MODELS)
    links: tuple[LinkSpec, ...] = field(default_factory=default_links)
    duration: float | None = None  # stop after this much simulated time
    boot_delay: float = 0.0  # simulated s without a position estimate; arming refused for twice that (boot.py)
    max_chunk_steps: int = 8
    log: Callable[[str], None] | None = None
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing on every link (signing.py)
    dialect: str = "px4"  # the MAVLink front: "px4" (UDP) or "ardupilot" (TCP serial ports, fronts.py)
    wait_for_client: bool = False  # ardupilot: start the simulation only once a client is on the first port

    def __post_init__(self) -> None:
        if self.signing_key is not None:
            self.links = tuple(replace(s, signing_key=self.signing_key) for s in self.links)

    def validate(self) -> None:
        """Raise ValueError, with a message for the command line, on a setting that cannot run."""
        if self.speed <= 0 or self.speed != self.speed:
            raise ValueError(f"--speed must be a positive number, got {self.speed}")
        if self.lockstep and not 0.001 <= self.lockstep_period <= 1.0:
            raise ValueError(f"--lockstep-period must be in [0.001, 1] s, got {self.lockstep_period}")
        if not 0.0 <= self.boot_delay <= 600.0:
            raise ValueError(f"--boot-delay must be in [0, 600] s, got {self.boot_delay}")
        if self.lockstep_timeout < 0:
            raise ValueError(f"--lockstep-timeout must be >= 0, got {self.lockstep_timeout}")
        if self.signing_key is not None and (len(self.signing_key) != 32 or not any(self.signing_key)):
            raise ValueError("the signing key must be 32 bytes, not all zero")
        if self.dialect not in ("px4", "ardupilot"):
            raise ValueError(f"--dialect must be px4 or ardupilot, got {self.dialect!r}")
        if not self.links:
            raise ValueError("at least one link is needed")
        ports = [s.bind_port for s in self.links]
        if len(set(ports)) != len(ports):
            raise ValueError(f"links bind the same port twice: {ports}")
