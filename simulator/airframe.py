"""Airframe parameters, read from the TOML files in ``simulator/airframes``."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

AIRFRAME_DIR = Path(__file__).parent / "airframes"
GRAVITY = 9.81


@dataclass(frozen=True)
class ControlGains:
    """Cascaded PID gains, expressed as accelerations so they scale across airframes."""

    pos_p: tuple[float, float, float]
    vel_p: tuple[float, float, float]
    vel_i: tuple[float, float, float]
    vel_d: tuple[float, float, float]
    att_p: tuple[float, float, float]
    rate_p: tuple[float, float, float]
    rate_i: tuple[float, float, float]
    rate_d: tuple[float, float, float]
    max_vel_xy: float
    max_vel_up: float
    max_vel_down: float
    max_acc_xy: float
    max_tilt: float
    max_rate: tuple[float, float, float]


@dataclass(frozen=True)
class Airframe:
    """A quadrotor in X configuration (body frame FRD, motors numbered PX4-style)."""

    name: str
    mass: float
    inertia: tuple[float, float, float]
    arm: float
    kf: float
    km: float
    max_rotor_speed: float
    motor_time_constant: float
    drag_xy: float
    drag_z: float
    collision_radius: float
    collision_height: float
    control: ControlGains
    # Motor layout: (x forward, y right) positions and spin direction (+1 = CCW seen from above).
    motor_xy: np.ndarray = field(init=False, repr=False)
    motor_dir: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        d = self.arm / math.sqrt(2.0)
        # PX4 quad-x: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
        object.__setattr__(self, "motor_xy", np.array([[d, d], [-d, -d], [d, -d], [-d, d]]))
        object.__setattr__(self, "motor_dir", np.array([1.0, 1.0, -1.0, -1.0]))

    @property
    def mixer(self) -> np.ndarray:
        """The 4x4 matrix giving [thrust, roll, pitch, yaw torque] = mixer @ motor thrusts."""
        return np.vstack([
            np.ones(4),
            -self.motor_xy[:, 1],  # roll torque from y offset
            self.motor_xy[:, 0],  # pitch torque from x offset
            -self.motor_dir * self.km / self.kf,  # yaw reaction torque
        ])

    @property
    def max_motor_thrust(self) -> float:
        return self.kf * self.max_rotor_speed**2

    @property
    def hover_rotor_speed(self) -> float:
        return math.sqrt(self.mass * GRAVITY / (4.0 * self.kf))

    @property
    def thrust_to_weight(self) -> float:
        return 4.0 * self.max_motor_thrust / (self.mass * GRAVITY)


def available_airframes() -> list[str]:
    return sorted(p.stem for p in AIRFRAME_DIR.glob("*.toml"))


def load_airframe(name_or_path: str = "x500") -> Airframe:
    """Load an airframe by name (``x500``, ``cf2x``) or from a TOML path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = AIRFRAME_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise ValueError(
            f"unknown airframe {name_or_path!r}; available: {', '.join(available_airframes())}"
        )
    with path.open("rb") as f:
        data = tomllib.load(f)
    gains = data.pop("control")
    gains = {k: tuple(v) if isinstance(v, list) else float(v) for k, v in gains.items()}
    data["inertia"] = tuple(data["inertia"])
    return Airframe(control=ControlGains(**gains), **data)
