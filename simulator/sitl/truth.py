"""The simulation-only ground-truth channel: true state and the privileged attack state.

* ``HIL_STATE_QUATERNION`` (115) carries the true attitude, body rates, position (lat/lon/alt),
  velocity and acceleration - PX4 itself treats this message as ground truth.
* ``DEBUG_FLOAT_ARRAY`` (350) named ``ATK_STATE`` (array_id 1) carries the simulator's
  AttackState, laid out as ``ATTACK_ARRAY_FIELDS``; ``armor_mav.observation.build_privileged``
  turns the decoded state into X_t.

Both are sent on links with ``truth`` enabled only (by default the ground-station link, not the
companion link, so a controller cannot use them by accident).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator.airframe import GRAVITY
from simulator.attacks import SENSORS, AttackState
from simulator.physics import TrueState
from simulator.rotations import quaternion_from_matrix
from simulator.sitl.geo import GeoOrigin

ATTACK_ARRAY_NAME = "ATK_STATE"
ATTACK_ARRAY_ID = 1
# (field, length) in order; the active mask follows simulator.attacks.SENSORS
ATTACK_ARRAY_FIELDS = (("active", 5), ("gps_pos", 3), ("gps_vel", 3), ("gyro_att", 3), ("gyro_rate", 3),
                       ("accel", 3), ("mag", 1), ("flow", 2), ("elapsed", 1), ("remaining", 1))
ATTACK_ARRAY_LEN = sum(n for _, n in ATTACK_ARRAY_FIELDS)
DEBUG_FLOAT_ARRAY_LEN = 58  # floats in DEBUG_FLOAT_ARRAY.data; the rest after ATTACK_ARRAY_LEN are 0


def attack_array(st: AttackState) -> list[float]:
    vals = [1.0 if s in st.active else 0.0 for s in SENSORS]
    vals += list(st.gps_pos) + list(st.gps_vel) + list(st.gyro_att) + list(st.gyro_rate) + list(st.accel)
    vals += [float(st.mag)] + list(st.flow) + [float(st.elapsed), float(st.remaining)]
    return [float(v) for v in vals] + [0.0] * (DEBUG_FLOAT_ARRAY_LEN - ATTACK_ARRAY_LEN)


def decode_attack_array(data) -> SimpleNamespace:
    """An object with AttackState's fields from a DEBUG_FLOAT_ARRAY ``data`` list."""
    out, i = {}, 0
    for name, n in ATTACK_ARRAY_FIELDS:
        chunk = np.asarray(data[i:i + n], dtype=float)
        out[name] = float(chunk[0]) if n == 1 else chunk
        i += n
    out["active"] = tuple(s for s, m in zip(SENSORS, out["active"], strict=True) if m > 0.5)
    return SimpleNamespace(**out)


def attack_state_message(time_usec: int, st: AttackState) -> mavlink.MAVLink_debug_float_array_message:
    return mavlink.MAVLink_debug_float_array_message(time_usec, ATTACK_ARRAY_NAME.encode(), ATTACK_ARRAY_ID,
                                                      attack_array(st))


def truth_message(time_usec: int, s: TrueState, origin: GeoOrigin) -> mavlink.MAVLink_hil_state_quaternion_message:
    lat, lon, alt = origin.to_global(*s.pos)
    q = quaternion_from_matrix(s.rot)
    acc_mg = s.rot.T @ (s.acc - np.array([0.0, 0.0, GRAVITY])) / GRAVITY * 1000.0  # body specific force, mG
    speed = float(np.linalg.norm(s.vel) * 100)
    return mavlink.MAVLink_hil_state_quaternion_message(
        time_usec, [float(x) for x in q], float(s.rates[0]), float(s.rates[1]), float(s.rates[2]),
        int(lat * 1e7), int(lon * 1e7), int(alt * 1000), *(i16(v * 100) for v in s.vel),
        u16(speed), u16(speed), *(i16(a) for a in acc_mg))


def i16(v: float) -> int:
    """Rounded and clamped to int16."""
    return int(max(-32768, min(32767, round(v))))


def u16(v: float) -> int:
    """Rounded and clamped to uint16."""
    return int(max(0, min(65535, round(v))))
