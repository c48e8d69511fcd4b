"""Building E_t (the sensor evidence of :mod:`armor_mav.observation`) from a simulation or from MAVLink fields.

Pure functions on plain numbers, so the env and the daemon share them: ``evidence_from_simulation`` reads
a :class:`simulator.world.Simulation` by duck typing (no simulator import), the decoders turn MAVLink
message fields into E_t's frames and units. The daemon assembles its E_t in
:meth:`armor_mav.daemon.vehicle_state.VehicleState.evidence`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from armor_mav import observation as oc
from armor_mav.observation import build_evidence

COURSE_UNKNOWN = 65535  # GPS_RAW_INT.cog when the receiver reports no course
QUALITY_MAX = 255.0  # OPTICAL_FLOW_RAD.quality of a perfect image


def flow_body_velocity(integrated_x: float, integrated_y: float, integration_time_us: int,
                       distance: float) -> tuple[float, float]:
    """Body FRD horizontal velocity (m/s) from OPTICAL_FLOW_RAD: motion along +x shows as +integrated_y,
    along +y as -integrated_x (angles in rad over the integration time, at ``distance`` m)."""
    if integration_time_us <= 0:
        return (math.nan, math.nan)
    k = distance / (integration_time_us * 1e-6)
    return (integrated_y * k, -integrated_x * k)


def flow_body_velocity_ardupilot(comp_x: float, comp_y: float, ground_distance: float, roll: float,
                                 pitch: float) -> tuple[float, float]:
    """Body FRD horizontal velocity (m/s) from ArduPilot's OPTICAL_FLOW. ArduPilot fills ``flow_comp_m_x/y`` with the
    body-rate-compensated flow as angular rates (rad/s; its flow rate about the sensor's x axis is -v_y / range,
    about y +v_x / range) and ``ground_distance`` with its EKF's height above ground; range is that height along
    the tilted sensor axis."""
    tilt = math.cos(roll) * math.cos(pitch)
    if ground_distance <= 0.0 or tilt < 0.1:
        return (math.nan, math.nan)
    rng = ground_distance / tilt
    return (comp_y * rng, -comp_x * rng)


def gps_velocity_ned(vel_cm_s: int, cog_cdeg: int) -> tuple[float, float]:
    """North, east ground velocity (m/s) from GPS_RAW_INT's speed and course (no course: speed 0, so
    below the receiver's course threshold the velocity reads 0)."""
    if cog_cdeg == COURSE_UNKNOWN:
        return (0.0, 0.0)
    v, c = vel_cm_s / 100.0, math.radians(cog_cdeg / 100.0)
    return (v * math.cos(c), v * math.sin(c))


def heading_from_mag(mag_body: tuple[float, float, float], roll: float, pitch: float) -> float:
    """Tilt-compensated magnetic heading (rad) from the body-frame field and the attitude's roll and pitch
    (declination taken as zero)."""
    mx, my, mz = mag_body
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    y1 = cr * my - sr * mz  # field with roll, then pitch, taken out: level frame rotated by the heading
    z2 = sr * my + cr * mz
    x1 = cp * mx + sp * z2
    return math.atan2(-y1, x1)


def ekf_values(vel_ratio: float, pos_horiz_ratio: float, pos_vert_ratio: float, hagl_ratio: float,
               flags: int) -> tuple[float, ...]:
    """E_t's ekf values from ESTIMATOR_STATUS fields. A NaN test ratio means the check does not run (PX4 sends
    NaN for the height-above-ground ratio without a range finder): it reads as 0, a check with nothing to
    report, so one unused check does not make the whole block invalid."""
    glitch = 1.0 if flags & mavlink.ESTIMATOR_GPS_GLITCH else 0.0
    ratios = tuple(0.0 if math.isnan(r) else r for r in (vel_ratio, pos_horiz_ratio, pos_vert_ratio, hagl_ratio))
    return (*ratios, glitch)


def _age(steps: int, dt: float, physics_hz: float, hz: float) -> float:
    """Seconds since the last sample of a sensor sampled every round(physics_hz / hz) steps from step 0."""
    period = max(1, round(physics_hz / hz))
    return ((steps - 1) % period) * dt if steps > 0 else 0.0


def evidence_from_simulation(sim: Any) -> np.ndarray:
    """E_t from the readings the estimator received at the simulation's last step (attacked ones
    included) and the estimator's GPS gate; the same quantities the SITL streams."""
    r, e, cfg = sim.readings, sim.estimate, sim.sensors.cfg
    steps, dt, hz = sim.steps, sim.dt, sim.sensors.physics_hz
    fx, fy = r.flow_vel.tolist()
    gp, gv = r.gps_pos.tolist(), r.gps_vel.tolist()
    gps_age = _age(steps, dt, hz, cfg.gps_hz)
    ratio = float(e.gps_innovation) / sim.estimator.cfg.gps_gate
    return build_evidence(
        flow=((fx, fy, float(r.flow_range), float(r.flow_quality)), _age(steps, dt, hz, cfg.flow_hz)),
        imu=((*r.accel.tolist(), *r.gyro.tolist()), 0.0),
        mag=((float(r.mag_heading),), _age(steps, dt, hz, cfg.mag_hz)),
        gps=((gp[0], gp[1], gp[2], gv[0], gv[1]), gps_age),
        baro=((-float(r.baro_alt),), _age(steps, dt, hz, cfg.baro_hz)),
        ekf=((0.0, ratio, 0.0, 0.0, 1.0 if e.gps_rejected else 0.0), gps_age),
    )


def _body_to_ned_rows(euler: tuple[float, float, float]) -> tuple[tuple[float, float, float], ...]:
    """The three rows of the body->NED rotation of ZYX Euler angles (roll, pitch, yaw in rad)."""
    roll, pitch, yaw = euler
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def horizontal_acceleration_ned(specific_force: tuple[float, float, float],
                                euler: tuple[float, float, float]) -> np.ndarray:
    """North, east acceleration (m/s^2) from the body-frame specific force (gravity has no horizontal part)."""
    r0, r1, _ = _body_to_ned_rows(euler)
    return np.array([sum(a * f for a, f in zip(r0, specific_force)), sum(a * f for a, f in zip(r1, specific_force))])


def flow_velocity_ned(flow_xy: tuple[float, float], euler: tuple[float, float, float], vz_ned: float) -> np.ndarray:
    """Horizontal NED velocity (m/s) from the body-frame flow velocity, the attitude and the vertical velocity."""
    r0, r1, r2 = _body_to_ned_rows(euler)
    fx, fy = flow_xy
    bz = (vz_ned - r2[0] * fx - r2[1] * fy) / r2[2] if abs(r2[2]) > 0.1 else 0.0
    return np.array([r0[0] * fx + r0[1] * fy + r0[2] * bz, r1[0] * fx + r1[1] * fy + r1[2] * bz])


def body_velocity(vel_ned: tuple[float, float, float], euler: tuple[float, float, float]) -> tuple[float, float]:
    """Body-frame horizontal (x, y) velocity (m/s) of an NED velocity: what a flow sensor would see."""
    r0, r1, r2 = _body_to_ned_rows(euler)
    vn, ve, vd = vel_ned
    return (r0[0] * vn + r1[0] * ve + r2[0] * vd, r0[1] * vn + r1[1] * ve + r2[1] * vd)


# What a student reads of E_t beside O_t: the residuals between the estimate and what the sensors a GPS
# spoofer does not control say (each 0 when its source is not valid), in units of about one typical value.
EVIDENCE_FEATURES = ("flow_res_n", "flow_res_e", "flow_valid", "gps_vel_res_n", "gps_vel_res_e", "mag_res",
                     "ekf_pos_ratio", "ekf_glitch")
N_EVIDENCE_FEATURES = len(EVIDENCE_FEATURES)
_E = {name: oc.evidence_index(name) for name in ("flow_vx", "flow_vy", "gps_vn", "gps_ve", "mag_heading",
                                                 "ekf_pos_horiz_ratio", "ekf_gps_glitch")}
_VALID = oc.EVIDENCE_VALID
FEATURE_CLIP = 5.0


def evidence_features(obs: np.ndarray, evidence: np.ndarray | None) -> np.ndarray:
    """The student's evidence input from O_t and E_t (float32, ``EVIDENCE_FEATURES``): estimated minus flow
    velocity (NED, m/s), flow validity, estimated minus GPS velocity (m/s), estimated minus magnetic heading
    (per 0.5 rad), the EKF's horizontal position test ratio (per 5) and its GPS-glitch flag; all zero
    without E_t."""
    f = np.zeros(N_EVIDENCE_FEATURES, dtype=np.float32)
    if evidence is None:
        return f
    e = evidence
    vn, ve, vd = float(obs[oc.OBS_VEL.start]), float(obs[oc.OBS_VEL.start + 1]), float(obs[oc.OBS_VEL.start + 2])
    if e[_VALID["flow"]] > 0.5:
        euler = (float(obs[oc.OBS_ATT.start]), float(obs[oc.OBS_ATT.start + 1]), float(obs[oc.OBS_YAW]))
        fn, fe = flow_velocity_ned((float(e[_E["flow_vx"]]), float(e[_E["flow_vy"]])), euler, vd)
        f[0], f[1], f[2] = vn - fn, ve - fe, 1.0
    if e[_VALID["gps"]] > 0.5:
        f[3], f[4] = vn - float(e[_E["gps_vn"]]), ve - float(e[_E["gps_ve"]])
    if e[_VALID["mag"]] > 0.5:
        d = float(obs[oc.OBS_YAW]) - float(e[_E["mag_heading"]])
        f[5] = (math.remainder(d, 2.0 * math.pi)) / 0.5
    if e[_VALID["ekf"]] > 0.5:
        f[6] = float(e[_E["ekf_pos_horiz_ratio"]]) / 5.0
        f[7] = float(e[_E["ekf_gps_glitch"]])
    if not np.all(np.isfinite(f)):
        f = np.nan_to_num(f, nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(f, -FEATURE_CLIP, FEATURE_CLIP)
