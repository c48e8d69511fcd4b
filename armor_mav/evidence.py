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
    rng = max(0.1, -float(e.pos[2]) + float(sim.autopilot.home[2]))
    gp, gv = r.gps_pos.tolist(), r.gps_vel.tolist()
    gps_age = _age(steps, dt, hz, cfg.gps_hz)
    ratio = float(e.gps_innovation) / sim.estimator.cfg.gps_gate
    return build_evidence(
        flow=((fx, fy, rng, 1.0), _age(steps, dt, hz, cfg.flow_hz)),
        imu=((*r.accel.tolist(), *r.gyro.tolist()), 0.0),
        mag=((float(r.mag_heading),), _age(steps, dt, hz, cfg.mag_hz)),
        gps=((gp[0], gp[1], gp[2], gv[0], gv[1]), gps_age),
        baro=((-float(r.baro_alt),), _age(steps, dt, hz, cfg.baro_hz)),
        ekf=((0.0, ratio, 0.0, 0.0, 1.0 if e.gps_rejected else 0.0), gps_age),
    )
