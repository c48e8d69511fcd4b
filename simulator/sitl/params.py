"""The SITL's parameter tables and their PARAM_VALUE encodings (PX4's byte-wise, ArduPilot's C cast).

:class:`ParamTable` holds one dialect's table (PX4's :data:`PARAMS` by default). PX4 sends an
INT32 parameter's four bytes in the float ``param_value`` field (so 4 shows up as 5.6e-45).
Incoming INT32 values are decoded the same way; a client that C-casts instead (sends 1.0 for 1)
is recognised because a whole-numbered float >= 1 is never the byte image of a small integer.
ArduPilot sends and reads the value itself as the float.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    name: str
    kind: int  # REAL32 or INT32
    default: float
    lo: float
    hi: float
    doc: str
    readonly: bool = False


def _p(name: str, kind: int, default: float, lo: float, hi: float, doc: str, readonly: bool = False) -> ParamSpec:
    return ParamSpec(name, kind, default, lo, hi, doc, readonly)


# Order is the PARAM_VALUE index order.
PARAMS: tuple[ParamSpec, ...] = (
    _p("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.5, 100.0, "takeoff altitude above home (m)"),
    _p("COM_OF_LOSS_T", REAL32, 1.0, 0.1, 60.0, "offboard setpoint loss timeout (s)"),
    _p("COM_OBL_RC_ACT", INT32, 0, 0, 5, "offboard-loss action: 0,1,2,5 hold (no RC), 3 RTL, 4 land"),
    _p("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "auto-disarm delay after landing (s)"),
    _p("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 30.0, "auto-disarm if armed on the ground without takeoff (s, <0 off)"),
    _p("MPC_TKO_SPEED", REAL32, 1.5, 0.5, 5.0, "takeoff climb speed (m/s)"),
    _p("MPC_LAND_SPEED", REAL32, 0.7, 0.3, 3.0, "landing descent speed (m/s)"),
    _p("MPC_XY_CRUISE", REAL32, 5.0, 0.5, 20.0, "horizontal speed limit of the position loop (m/s)"),
    _p("RTL_RETURN_ALT", REAL32, 10.0, 0.0, 150.0, "return altitude above home (m)"),
    _p("MAV_SYS_ID", INT32, 1, 1, 1, "MAVLink system id", readonly=True),
    _p("MAV_TYPE", INT32, 2, 2, 2, "MAV_TYPE_QUADROTOR", readonly=True),
    _p("SYS_AUTOSTART", INT32, 4001, 4001, 4001, "airframe id (generic quadrotor x)", readonly=True),
    _p("SYS_HITL", INT32, 0, 0, 0, "hardware in the loop (off)", readonly=True),
    _p("COM_RC_IN_MODE", INT32, 4, 4, 4, "RC input: 4 = none (SITL has no RC)", readonly=True),
    _p("SYS_FAILURE_EN", INT32, 0, 0, 1, "enable MAV_CMD_INJECT_FAILURE (as PX4)"),
    _p("ATK_ENABLE", INT32, 0, 0, 1, "1 starts the ATK_* attack now, 0 stops it"),
    _p("ATK_SENSOR", INT32, 0, 0, 4, "0 gps, 1 gyro, 2 accel, 3 mag, 4 optical flow"),
    _p("ATK_PATTERN", INT32, 0, 0, 5, "0 sensor default, 1 drift, 2 ramp, 3 stair, 4 oscillatory, 5 random"),
    _p("ATK_MAG", REAL32, 5.0, 0.0, 1000.0, "magnitude: gps m, gyro deg, accel m/s^2, mag deg, flow m/s"),
    _p("ATK_AXIS", INT32, 0, 0, 2, "gyro 0 roll 1 pitch 2 yaw; accel 0 x 1 y 2 z (body)"),
    _p("ATK_FREQ", REAL32, 0.5, 0.05, 5.0, "oscillation frequency (Hz)"),
    _p("ATK_DUR", REAL32, 30.0, 0.0, 60.0, "duration (s)"),
    _p("ATK_DIR", REAL32, 0.0, -360.0, 360.0, "GPS offset direction, degrees from north (horizontal)"),
    _p("ATK_RATE", REAL32, 1.0, 0.01, 5.0, "GPS drift/ramp growth rate (m/s)"),
    _p("ATK_STEP", REAL32, 1.0, 0.1, 5.0, "GPS stair step (m)"),
    _p("ATK_PERIOD", REAL32, 5.0, 0.5, 20.0, "GPS stair period (s)"),
    _p("ATK_HOLD", REAL32, 1.0, 0.05, 5.0, "random pattern: seconds each bias is held"),
)
BY_NAME = {p.name: p for p in PARAMS}


def encode_value(spec: ParamSpec, value: float, bytewise: bool = True) -> float:
    """The float to put in PARAM_VALUE.param_value (byte-wise for INT32 unless ``bytewise`` is off)."""
    if spec.kind == INT32 and bytewise:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(spec: ParamSpec, raw: float, sent_type: int, bytewise: bool = True) -> float:
    """The value a PARAM_SET carries, for ``spec`` (see the module docstring for INT32; without ``bytewise``,
    ArduPilot's reading: the float is the value)."""
    if not bytewise:
        return float(raw)
    if spec.kind == INT32:
        if math.isfinite(raw) and raw == int(raw) and abs(raw) >= 1.0:
            return float(int(raw))  # C-cast client
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    if sent_type == INT32:  # an INT32 image sent for a REAL32 parameter
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


class ParamTable:
    """Current values of one table (``specs``, in index order); :meth:`set` validates and reports why a value
    was refused, :meth:`message` reports one. ``bytewise``: PX4's INT32 encoding, else ArduPilot's cast."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAMS, bytewise: bool = True) -> None:
        self.specs = specs
        self.by_name = {p.name: p for p in specs}
        self.bytewise = bytewise
        self.values = {p.name: float(p.default) for p in specs}
        self._index = {p.name: i for i, p in enumerate(specs)}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def index(self, name: str) -> int:
        return self._index[name]

    def decode(self, spec: ParamSpec, raw: float, sent_type: int) -> float:
        """The value a PARAM_SET carries, in this table's encoding."""
        return decode_value(spec, raw, sent_type, self.bytewise)

    def set(self, name: str, value: float) -> str | None:
        """Apply ``value``; return None on success, else the refusal (value unchanged)."""
        spec = self.by_name[name]
        if not math.isfinite(value):
            return f"{name}: value must be finite"
        if spec.readonly:
            return f"{name} is read-only"
        if spec.kind == INT32 and value != int(value):
            return f"{name}: integer expected"
        tol = 1e-6 * max(1.0, abs(spec.lo), abs(spec.hi))  # float32 rounding of the limits themselves
        if not spec.lo - tol <= value <= spec.hi + tol:
            return f"{name} {value:g} outside [{spec.lo:g}, {spec.hi:g}]"
        self.values[name] = float(value)
        return None

    def put(self, name: str, value: float) -> None:
        """Store a value the SITL itself decided (an attack that ended, a refused change undone): no checks."""
        self.values[name] = float(value)

    def message(self, name: str) -> mavlink.MAVLink_param_value_message:
        """The PARAM_VALUE that reports ``name``'s current value."""
        spec = self.by_name[name]
        value = encode_value(spec, self.values[name], self.bytewise)
        return mavlink.MAVLink_param_value_message(name.encode(), value, spec.kind, len(self.specs), self.index(name))
