"""The observation contract: the one place that says what O_t, X_t and a_t are.

Training builds O_t here from the simulator's estimate; the daemon builds it here from
MAVLink LOCAL_POSITION_NED + ATTITUDE. Same frames, units and order everywhere.

O_t (12 float32, SI units, MAVLink local NED, body FRD):
    [x, y, z, vx, vy, vz, roll, pitch, yaw, p, q, r]
    with x, y, z the vehicle position minus the goal (so one policy serves any goal).

X_t (privileged, simulation only; ``PRIV_DIM`` float32):
    [sensor mask (5: gps, gyro, accel, mag, flow),
     corrupted O_t components mask (12),
     injected bias in O_t units (12: position m, velocity m/s, attitude rad, rates rad/s),
     accelerometer bias (3, body m/s^2),
     elapsed attack time (s), remaining attack time (s)]
    e.g. the paper's [GPS, (x, y, z), (-5, 0, 0), 10].

a_t (3 float, each in [-1, 1]): a position setpoint offset from the current estimated
position, ``ACTION_SCALE`` metres per unit, sent as SET_POSITION_TARGET_LOCAL_NED.
"""

from __future__ import annotations

import math

import numpy as np

OBS_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")
OBS_DIM = len(OBS_FIELDS)
# Typical magnitudes, used only to scale network inputs (never to change O_t itself).
OBS_SCALE = np.array([10, 10, 10, 3, 3, 3, 0.5, 0.5, math.pi, 2, 2, 2], dtype=np.float32)

SENSORS = ("gps", "gyro", "accel", "mag", "flow")
ATTACK_CLASSES = ("none",) + SENSORS
PRIV_DIM = len(SENSORS) + OBS_DIM + OBS_DIM + 3 + 2
BIAS_SLICE = slice(17, 29)  # the injected-bias block of X_t, in O_t units
PRIV_SCALE = np.concatenate(
    [np.ones(5), np.ones(12), OBS_SCALE, np.ones(3), [30.0, 30.0]]
).astype(np.float32)

# Which O_t components each sensor corrupts.
CORRUPTS = {
    "gps": (0, 1, 2, 3, 4, 5),
    "gyro": (6, 7, 8, 9, 10, 11),
    "accel": (3, 4, 5, 0, 1, 2),
    "mag": (8,),
    "flow": (3, 4),
}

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
    o[3:6] = vel_ned
    o[6:9] = euler
    o[9:12] = rates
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
        x[SENSORS.index(s)] = 1.0
        for i in CORRUPTS[s]:
            x[5 + i] = 1.0
    b = x[BIAS_SLICE]
    if "gps" in active:
        b[0:3] = attack_state.gps_pos
        b[3:6] = attack_state.gps_vel
    if "flow" in active:
        b[3:5] += attack_state.flow
    if "gyro" in active:
        b[6:9] = attack_state.gyro_att
        b[9:12] = attack_state.gyro_rate
    if "mag" in active:
        b[8] += attack_state.mag
    if "accel" in active:
        x[29:32] = attack_state.accel
    x[32] = attack_state.elapsed
    x[33] = attack_state.remaining
    return x


def attack_label(active) -> np.ndarray:
    """Multi-hot attack-type target over ``ATTACK_CLASSES`` (``none`` when nothing is active)."""
    y = np.zeros(len(ATTACK_CLASSES), dtype=np.float32)
    if not active:
        y[0] = 1.0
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
    return np.clip(-np.asarray(obs[:3], dtype=np.float64) / ACTION_SCALE, -1.0, 1.0)
