"""The observation contract: the one place that says what O_t, X_t and a_t are.

Training builds O_t here from the simulator's estimate; the daemon builds it here from
MAVLink LOCAL_POSITION_NED + ATTITUDE. Same frames, units and order everywhere.

O_t (12 float32, SI units, MAVLink local NED, body FRD):
    [x, y, z, vx, vy, vz, roll, pitch, yaw, p, q, r]
    with x, y, z the vehicle position minus the goal (so one policy serves any goal).

X_t (privileged, simulation only; ``PRIV_DIM`` float32), blocks named in ``PRIV_BLOCKS``:
    [sensor mask (5: gps, gyro, accel, mag, flow; ``SENSOR_MASK_SLICE``),
     corrupted O_t components mask (12, ``CORRUPTED_SLICE``),
     injected bias in O_t units and layout (12: position m, velocity m/s, attitude rad, rates rad/s;
     ``BIAS_SLICE``),
     accelerometer bias (3, body m/s^2; ``ACCEL_BIAS_SLICE``),
     elapsed attack time (s, ``ELAPSED_INDEX``), remaining attack time (s, ``REMAINING_INDEX``)]
    e.g. the paper's [GPS, (x, y, z), (-5, 0, 0), 10].

Per sensor (shared by training and the daemon): ``SENSORS``, the O_t components an attack on it
corrupts (``CORRUPTS``) and the name an alert gives it (``ALERT_NAMES``).

a_t (3 float, each in [-1, 1]): a position setpoint offset from the current estimated
position, ``ACTION_SCALE`` metres per unit, sent as SET_POSITION_TARGET_LOCAL_NED.

E_t (sensor evidence; ``EVIDENCE_DIM`` float32, fields ``EVIDENCE_FIELDS``, one block per source in
``EVIDENCE_SOURCES``, slices in ``EVIDENCE_BLOCKS``): what the sensors said, beside the estimate O_t.
Each block ends with the source's age (s since its sample) and a validity bit (1: present, fresher
than ``EVIDENCE_MAX_AGE`` and, for flow, quality above 0); a missing source is all zeros (so a vehicle
without flow flies with flow_valid 0).
    flow  [vx, vy (body FRD m/s, from integrated flow x range), range (m), quality (0-1), age, valid]
    imu   [specific force x, y, z (body FRD m/s^2), gyro p, q, r (rad/s), age, valid]
    mag   [heading (rad, NED), age, valid]
    gps   [north, east, down (m, local NED of the raw fix), vn, ve (m/s NED ground velocity), age, valid]
    baro  [down (m, local NED: minus barometric altitude above the origin), age, valid]
    ekf   [vel, pos_horiz, pos_vert, hagl innovation test ratios (1 = at the gate), gps_glitch (0/1), age, valid]
Built in the env from the readings the estimator was fed (attacked ones included;
:func:`armor_mav.evidence.evidence_from_simulation`) and in the daemon from OPTICAL_FLOW_RAD, HIGHRES_IMU,
GPS_RAW_INT, ALTITUDE (altitude_monotonic, the barometer) and ESTIMATOR_STATUS
(``armor_mav.daemon.vehicle_state.VehicleState.evidence``), both with :func:`build_evidence`.
"""

from __future__ import annotations

import math

import numpy as np

OBS_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
OBS_DIM = len(OBS_FIELDS)
# O_t's blocks (the injected-bias block of X_t has the same layout).
OBS_POS = slice(0, 3)  # x, y, z: position minus the goal (m)
OBS_VEL = slice(3, 6)  # vx, vy, vz (m/s)
OBS_ATT = slice(6, 9)  # roll, pitch, yaw (rad)
OBS_RATES = slice(9, 12)  # p, q, r (rad/s)
OBS_YAW = OBS_FIELDS.index("yaw")
# Typical magnitudes, used only to scale network inputs (never to change O_t itself).
OBS_SCALE = np.array([10, 10, 10, 3, 3, 3, 0.5, 0.5, math.pi, 2, 2, 2], dtype=np.float32)

SENSORS = ("gps", "gyro", "accel", "mag", "flow")
ATTACK_CLASSES = ("none",) + SENSORS
# What the pilot is told when an attack on each sensor is suspected.
ALERT_NAMES = {
    "gps": "GPS spoofing",
    "gyro": "gyro attack",
    "accel": "accelerometer attack",
    "mag": "magnetometer spoofing",
    "flow": "optical-flow spoofing",
}


def _obs_indices(*names: str) -> tuple[int, ...]:
    return tuple(OBS_FIELDS.index(n) for n in names)


# Which O_t components an attack on each sensor corrupts.
CORRUPTS = {
    "gps": _obs_indices("x", "y", "z", "vx", "vy", "vz"),
    "gyro": _obs_indices("roll", "pitch", "yaw", "p", "q", "r"),
    "accel": _obs_indices("vx", "vy", "vz", "x", "y", "z"),
    "mag": _obs_indices("yaw"),
    "flow": _obs_indices("vx", "vy"),
}


def _blocks(**lengths: int) -> dict[str, slice]:
    """Consecutive named blocks of a vector, from their lengths."""
    out, start = {}, 0
    for name, n in lengths.items():
        out[name] = slice(start, start + n)
        start += n
    return out


# X_t's blocks, in order (see the module docstring).
PRIV_BLOCKS = _blocks(sensor_mask=len(SENSORS), corrupted_mask=OBS_DIM, bias=OBS_DIM, accel_bias=3,
                      elapsed=1, remaining=1)
SENSOR_MASK_SLICE = PRIV_BLOCKS["sensor_mask"]  # 1 for each attacked sensor, in SENSORS order
CORRUPTED_SLICE = PRIV_BLOCKS["corrupted_mask"]  # 1 for each corrupted O_t component
BIAS_SLICE = PRIV_BLOCKS["bias"]  # the injected bias, in O_t units and O_t's layout
ACCEL_BIAS_SLICE = PRIV_BLOCKS["accel_bias"]  # accelerometer bias (body m/s^2)
ELAPSED_INDEX = PRIV_BLOCKS["elapsed"].start  # seconds since the attack began
REMAINING_INDEX = PRIV_BLOCKS["remaining"].start  # seconds until it ends
PRIV_DIM = PRIV_BLOCKS["remaining"].stop
PRIV_SCALE = np.concatenate(
    [np.ones(len(SENSORS)), np.ones(OBS_DIM), OBS_SCALE, np.ones(3), [30.0, 30.0]]
).astype(np.float32)


def sub_slice(block: slice, part: slice) -> slice:
    """``part`` of a block laid out like O_t, e.g. ``sub_slice(BIAS_SLICE, OBS_POS)``."""
    return slice(block.start + part.start, block.start + part.stop)


BIAS_POS_SLICE = sub_slice(BIAS_SLICE, OBS_POS)  # the position offset (m): what GPS spoofing injects
BIAS_VEL_SLICE = sub_slice(BIAS_SLICE, OBS_VEL)  # the velocity offset (m/s)


ACTION_DIM = 3
ACTION_SCALE = 3.0  # metres of setpoint offset per unit action
CONTROL_HZ = 30.0
HISTORY_LEN = 200


def build_observation(pos_ned, vel_ned, euler, rates, goal_ned) -> np.ndarray:
    """O_t from an estimate: position/velocity NED (m, m/s), roll/pitch/yaw (rad), p/q/r."""
    o = np.empty(OBS_DIM, dtype=np.float32)
    o[0] = pos_ned[0] - goal_ned[0]
    o[1] = pos_ned[1] - goal_ned[1]
    o[2] = pos_ned[2] - goal_ned[2]
    o[OBS_VEL] = vel_ned
    o[OBS_ATT] = euler
    o[OBS_RATES] = rates
    return o


def observation_from_mavlink(local_position_ned, attitude, goal_ned) -> np.ndarray:
    """O_t from pymavlink LOCAL_POSITION_NED and ATTITUDE messages."""
    lp, at = local_position_ned, attitude
    return build_observation(
        (lp.x, lp.y, lp.z), (lp.vx, lp.vy, lp.vz),
        (at.roll, at.pitch, at.yaw), (at.rollspeed, at.pitchspeed, at.yawspeed), goal_ned,
    )


def build_privileged(attack_state) -> np.ndarray:
    """X_t from an attack state (any object with the simulator's AttackState fields)."""
    x = np.zeros(PRIV_DIM, dtype=np.float32)
    active = tuple(attack_state.active)
    if not active:
        return x
    for s in active:
        x[SENSOR_MASK_SLICE.start + SENSORS.index(s)] = 1.0
        for i in CORRUPTS[s]:
            x[CORRUPTED_SLICE.start + i] = 1.0
    b = x[BIAS_SLICE]  # a view: writing b writes x
    if "gps" in active:
        b[OBS_POS] = attack_state.gps_pos
        b[OBS_VEL] = attack_state.gps_vel
    if "flow" in active:
        b[OBS_VEL.start:OBS_VEL.start + 2] += attack_state.flow  # horizontal velocity
    if "gyro" in active:
        b[OBS_ATT] = attack_state.gyro_att
        b[OBS_RATES] = attack_state.gyro_rate
    if "mag" in active:
        b[OBS_YAW] += attack_state.mag
    if "accel" in active:
        x[ACCEL_BIAS_SLICE] = attack_state.accel
    x[ELAPSED_INDEX] = attack_state.elapsed
    x[REMAINING_INDEX] = attack_state.remaining
    return x


def with_estimate_error(privileged: np.ndarray, est_pos, est_vel, true_pos, true_vel,
                        aftermath: bool = False) -> np.ndarray:
    """X_t under estimator injection while GPS is spoofed: the position and velocity bias blocks become the
    estimate error (estimate minus truth; the spoofed fix drags the estimator, which lags or gates it). With
    ``aftermath`` (the spoof has just stopped and the estimator has not yet recovered) GPS is still marked as
    the attacked sensor. Returns a new vector."""
    x = np.array(privileged, dtype=np.float32)
    x[BIAS_POS_SLICE] = np.asarray(est_pos, dtype=np.float64) - np.asarray(true_pos, dtype=np.float64)
    x[BIAS_VEL_SLICE] = np.asarray(est_vel, dtype=np.float64) - np.asarray(true_vel, dtype=np.float64)
    if aftermath:
        x[SENSOR_MASK_SLICE.start + SENSORS.index("gps")] = 1.0
        for i in CORRUPTS["gps"]:
            x[CORRUPTED_SLICE.start + i] = 1.0
    return x


def attack_label(active) -> np.ndarray:
    """Multi-hot attack-type target over ``ATTACK_CLASSES`` (``none`` when nothing is active)."""
    y = np.zeros(len(ATTACK_CLASSES), dtype=np.float32)
    if not active:
        y[ATTACK_CLASSES.index("none")] = 1.0
    for s in active:
        y[ATTACK_CLASSES.index(s)] = 1.0
    return y


def setpoint_from_action(est_pos_ned, action) -> np.ndarray:
    """Position setpoint (local NED) for a normalised action in [-1, 1]^3."""
    a = np.asarray(action, dtype=np.float64)
    a = np.where(a != a, 0.0, a).clip(-1.0, 1.0)  # NaN -> 0, +-inf -> +-1 (as nan_to_num + clip, 4x cheaper)
    return np.asarray(est_pos_ned, dtype=np.float64) + ACTION_SCALE * a


def action_towards(obs: np.ndarray) -> np.ndarray:
    """The plain autopilot's choice: head straight for the goal as far as one action allows."""
    return np.clip(-np.asarray(obs[OBS_POS], dtype=np.float64) / ACTION_SCALE, -1.0, 1.0)


# ----------------------------------------------------------------------------- E_t, the sensor evidence
EVIDENCE_SOURCES = ("flow", "imu", "mag", "gps", "baro", "ekf")
# Per source, its value fields (each block is followed by ``<source>_age`` and ``<source>_valid``).
EVIDENCE_VALUES = {
    "flow": ("flow_vx", "flow_vy", "flow_range", "flow_quality"),
    "imu": ("acc_x", "acc_y", "acc_z", "gyro_p", "gyro_q", "gyro_r"),
    "mag": ("mag_heading",),
    "gps": ("gps_n", "gps_e", "gps_d", "gps_vn", "gps_ve"),
    "baro": ("baro_d",),
    "ekf": ("ekf_vel_ratio", "ekf_pos_horiz_ratio", "ekf_pos_vert_ratio", "ekf_hagl_ratio", "ekf_gps_glitch"),
}
EVIDENCE_FIELDS = tuple(f for s in EVIDENCE_SOURCES for f in (*EVIDENCE_VALUES[s], f"{s}_age", f"{s}_valid"))
EVIDENCE_DIM = len(EVIDENCE_FIELDS)
EVIDENCE_BLOCKS = _blocks(**{s: len(EVIDENCE_VALUES[s]) + 2 for s in EVIDENCE_SOURCES})  # whole block per source
EVIDENCE_AGE = {s: EVIDENCE_FIELDS.index(f"{s}_age") for s in EVIDENCE_SOURCES}
EVIDENCE_VALID = {s: EVIDENCE_FIELDS.index(f"{s}_valid") for s in EVIDENCE_SOURCES}
# Older than this (s) a source is not valid: a few periods of the slowest usual stream rate.
EVIDENCE_MAX_AGE = {"flow": 0.5, "imu": 0.2, "mag": 0.5, "gps": 1.0, "baro": 0.5, "ekf": 3.0}
# A source whose quality field reads 0 measured nothing (a flow sensor that lost the ground's texture): not valid.
EVIDENCE_QUALITY = {"flow": EVIDENCE_VALUES["flow"].index("flow_quality")}


def evidence_index(name: str) -> int:
    """Position of a field of E_t, e.g. ``evidence_index("flow_vx")``."""
    return EVIDENCE_FIELDS.index(name)


def build_evidence(**sources: tuple[tuple[float, ...], float] | None) -> np.ndarray:
    """E_t from each source's ``(values, age_s)`` (values in ``EVIDENCE_VALUES`` order); a source left out
    or None is absent (zeros, valid 0); one older than ``EVIDENCE_MAX_AGE`` keeps its values, valid 0."""
    e = np.zeros(EVIDENCE_DIM, dtype=np.float32)
    for name, src in sources.items():
        if name not in EVIDENCE_BLOCKS:
            raise ValueError(f"unknown evidence source {name!r}; expected one of {', '.join(EVIDENCE_SOURCES)}")
        if src is None:
            continue
        values, age = src
        start = EVIDENCE_BLOCKS[name].start
        n = len(EVIDENCE_VALUES[name])
        if len(values) != n:
            raise ValueError(f"evidence source {name!r} takes {n} values, got {len(values)}")
        e[start:start + n] = values
        e[start + n] = age
        ok = 0.0 <= age <= EVIDENCE_MAX_AGE[name] and all(math.isfinite(v) for v in values)
        if name in EVIDENCE_QUALITY and not values[EVIDENCE_QUALITY[name]] > 0.0:
            ok = False
        e[start + n + 1] = 1.0 if ok else 0.0
    return np.nan_to_num(e, nan=0.0, posinf=0.0, neginf=0.0)
