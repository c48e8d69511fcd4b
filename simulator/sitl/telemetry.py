"""Telemetry messages built from the simulation, and PX4's default stream rates.

Estimate-based messages (ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ...) report what
the vehicle believes; sensor messages (GPS_RAW_INT, HIGHRES_IMU, OPTICAL_FLOW_RAD, ...) carry the
readings the estimator received - attacked, when an attack is active. Each builder makes one
message object; the server packs it once per link.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode
from simulator.rotations import quaternion_from_matrix
from simulator.sitl import px4_modes
from simulator.sitl.truth import attack_state_message, truth_message

if TYPE_CHECKING:
    from simulator.sitl.server import SitlServer

M = mavlink
# Earth magnetic field in NED (gauss), roughly central Europe; declination taken as zero.
MAG_FIELD_NED = np.array([0.21, 0.0, 0.43])
MAG_FIELD_NED_T = tuple(MAG_FIELD_NED.tolist())

# SYS_STATUS sensor bits
S_GYRO, S_ACCEL, S_MAG, S_BARO, S_GPS, S_FLOW = 0x1, 0x2, 0x4, 0x8, 0x20, 0x40
S_RATE_CTL, S_ATT_CTL, S_YAW_CTL, S_Z_CTL, S_XY_CTL, S_MOTORS = 0x400, 0x800, 0x1000, 0x2000, 0x4000, 0x8000
S_GEOFENCE, S_AHRS, S_BATTERY, S_PREARM = 0x100000, 0x200000, 0x2000000, 0x10000000
SENSORS_PRESENT = (S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_FLOW | S_RATE_CTL | S_ATT_CTL | S_YAW_CTL
                   | S_Z_CTL | S_XY_CTL | S_MOTORS | S_GEOFENCE | S_AHRS | S_BATTERY | S_PREARM)

# Default stream rates (Hz) per link profile, after PX4's configure_streams_to_default
# (ONBOARD for the API link; NORMAL plus the SITL overrides for the ground-station link).
# HEARTBEAT (1 Hz) is sent separately. "TRUTH" and "ATK_STATE" only go to links with truth on.
DEFAULT_RATES: dict[str, dict[str, float]] = {
    "onboard": {
        "SYS_STATUS": 5, "EXTENDED_SYS_STATE": 5, "ATTITUDE": 100, "ATTITUDE_QUATERNION": 50,
        "LOCAL_POSITION_NED": 30, "GLOBAL_POSITION_INT": 50, "GPS_RAW_INT": 10, "HOME_POSITION": 0.5,
        "ALTITUDE": 10, "HIGHRES_IMU": 50, "ODOMETRY": 30, "OPTICAL_FLOW_RAD": 10, "BATTERY_STATUS": 0.5,
        "VFR_HUD": 10, "SYSTEM_TIME": 1, "HIL_STATE_QUATERNION": 30, "DEBUG_FLOAT_ARRAY": 30,
    },
    "normal": {
        "SYS_STATUS": 1, "EXTENDED_SYS_STATE": 1, "ATTITUDE": 50, "ATTITUDE_QUATERNION": 50,
        "LOCAL_POSITION_NED": 50, "GLOBAL_POSITION_INT": 50, "GPS_RAW_INT": 5, "HOME_POSITION": 0.5,
        "ALTITUDE": 1, "OPTICAL_FLOW_RAD": 10, "BATTERY_STATUS": 0.5, "VFR_HUD": 4, "SYSTEM_TIME": 1,
        "HIL_STATE_QUATERNION": 30, "DEBUG_FLOAT_ARRAY": 30,
    },
}
TRUTH_MESSAGES = ("HIL_STATE_QUATERNION", "DEBUG_FLOAT_ARRAY")


class Telemetry:
    """Message builders over a running :class:`SitlServer`."""

    def __init__(self, server: SitlServer) -> None:
        self.srv = server
        self.builders = {
            "SYS_STATUS": self.sys_status, "EXTENDED_SYS_STATE": self.extended_sys_state,
            "ATTITUDE": self.attitude, "ATTITUDE_QUATERNION": self.attitude_quaternion,
            "LOCAL_POSITION_NED": self.local_position_ned, "GLOBAL_POSITION_INT": self.global_position_int,
            "GPS_RAW_INT": self.gps_raw_int, "HOME_POSITION": self.home_position, "ALTITUDE": self.altitude,
            "HIGHRES_IMU": self.highres_imu, "ODOMETRY": self.odometry, "OPTICAL_FLOW_RAD": self.optical_flow_rad,
            "OPTICAL_FLOW": self.optical_flow, "BATTERY_STATUS": self.battery_status, "VFR_HUD": self.vfr_hud,
            "SYSTEM_TIME": self.system_time, "HIL_STATE_QUATERNION": self.truth, "DEBUG_FLOAT_ARRAY": self.attack,
            "AUTOPILOT_VERSION": self.autopilot_version, "HEARTBEAT": self.heartbeat,
            "GPS_GLOBAL_ORIGIN": self.gps_global_origin,
        }
        self.ids = {getattr(M, f"MAVLINK_MSG_ID_{name}"): name for name in self.builders}

    # ------------------------------------------------------------------ helpers
    @property
    def sim(self):
        return self.srv.sim

    def _ms(self) -> int:
        return round(self.sim.steps * self.sim.dt * 1e3) & 0xFFFFFFFF  # from the step count: no float drift

    def _us(self) -> int:
        return round(self.sim.steps * self.sim.dt * 1e6)

    # ----------------------------------------------------------------- messages
    def heartbeat(self) -> M.MAVLink_heartbeat_message:
        ap = self.sim.autopilot
        status = 4 if ap.armed else 3  # MAV_STATE_ACTIVE / STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                           px4_modes.base_mode(ap.mode, ap.armed), px4_modes.custom_mode(ap.mode),
                                           status, 3)

    def sys_status(self) -> M.MAVLink_sys_status_message:
        health = SENSORS_PRESENT
        if self.sim.estimate.gps_rejected:
            health &= ~S_GPS
        return M.MAVLink_sys_status_message(SENSORS_PRESENT, SENSORS_PRESENT, health, 250, 16200,
                                            1500 if self.sim.autopilot.armed else 50, self.srv.battery_remaining(),
                                            0, 0, 0, 0, 0, 0)

    def extended_sys_state(self) -> M.MAVLink_extended_sys_state_message:
        ap = self.sim.autopilot
        if not ap.armed or (ap.landed and ap.mode != Mode.TAKEOFF):
            landed = M.MAV_LANDED_STATE_ON_GROUND
        elif ap.mode == Mode.TAKEOFF:
            landed = M.MAV_LANDED_STATE_TAKEOFF
        elif ap.mode == Mode.LAND:
            landed = M.MAV_LANDED_STATE_LANDING
        else:
            landed = M.MAV_LANDED_STATE_IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)

    def attitude(self) -> M.MAVLink_attitude_message:
        e = self.sim.estimate
        return M.MAVLink_attitude_message(self._ms(), *e.euler, *e.rates.tolist())

    def attitude_quaternion(self) -> M.MAVLink_attitude_quaternion_message:
        e = self.sim.estimate
        return M.MAVLink_attitude_quaternion_message(self._ms(), *quaternion_from_matrix(e.rot), *e.rates.tolist())

    def local_position_ned(self) -> M.MAVLink_local_position_ned_message:
        e = self.sim.estimate
        return M.MAVLink_local_position_ned_message(self._ms(), *e.pos.tolist(), *e.vel.tolist())

    def global_position_int(self) -> M.MAVLink_global_position_int_message:
        e = self.sim.estimate
        n, east, d = e.pos.tolist()
        lat, lon, alt = self.srv.origin.to_global(n, east, d)
        rel = -(d - float(self.sim.autopilot.home[2]))
        vn, ve, vd = e.vel.tolist()
        hdg = int(math.degrees(e.euler[2]) % 360.0 * 100) % 36000
        return M.MAVLink_global_position_int_message(self._ms(), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                     int(rel * 1000), _i16(vn * 100), _i16(ve * 100), _i16(vd * 100),
                                                     hdg)

    def gps_raw_int(self) -> M.MAVLink_gps_raw_int_message:
        r = self.sim.readings
        lat, lon, alt = self.srv.origin.to_global(*r.gps_pos)
        vel = math.hypot(r.gps_vel[0], r.gps_vel[1])
        cog = int(math.degrees(math.atan2(r.gps_vel[1], r.gps_vel[0])) % 360.0 * 100) if vel > 0.2 else 65535
        return M.MAVLink_gps_raw_int_message(self._us(), M.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7),
                                             int(alt * 1000), 70, 90, _u16(vel * 100), cog, 12, int(alt * 1000),
                                             300, 500, 100, 0)

    def gps_global_origin(self) -> M.MAVLink_gps_global_origin_message:
        o = self.srv.origin
        return M.MAVLink_gps_global_origin_message(int(o.lat * 1e7), int(o.lon * 1e7), int(o.alt * 1000), self._us())

    def home_position(self) -> M.MAVLink_home_position_message:
        h = self.sim.autopilot.home
        lat, lon, alt = self.srv.origin.to_global(*h)
        return M.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), *map(float, h),
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us())

    def altitude(self) -> M.MAVLink_altitude_message:
        e, o = self.sim.estimate, self.srv.origin
        baro_amsl = o.alt + self.sim.readings.baro_alt
        rel = -(e.pos[2] - self.sim.autopilot.home[2])
        return M.MAVLink_altitude_message(self._us(), float(baro_amsl), float(o.alt - e.pos[2]), float(-e.pos[2]),
                                          float(rel), float("nan"), float(-e.pos[2]))

    def highres_imu(self) -> M.MAVLink_highres_imu_message:
        r, rot = self.sim.readings, self.sim.truth.rot
        roll, pitch = math.atan2(rot[2, 1], rot[2, 2]), -math.asin(max(-1.0, min(1.0, rot[2, 0])))
        # field in body axes: NED field rotated by yaw (measured heading), pitch, roll (true tilt)
        bn, be, bd = MAG_FIELD_NED_T
        cy, sy = math.cos(r.mag_heading), math.sin(r.mag_heading)
        cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
        x1, y1 = cy * bn + sy * be, -sy * bn + cy * be
        x2, z2 = cp * x1 - sp * bd, sp * x1 + cp * bd
        mag = (x2, cr * y1 + sr * z2, -sr * y1 + cr * z2)
        alt = self.srv.origin.alt + r.baro_alt
        pressure = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return M.MAVLink_highres_imu_message(self._us(), *r.accel.tolist(), *r.gyro.tolist(), *mag,
                                             float(pressure), 0.0, float(alt), 15.0, 0x1BFF, 0)

    def odometry(self) -> M.MAVLink_odometry_message:
        e = self.sim.estimate
        v_body = e.rot.T @ e.vel
        nan21 = [float("nan")] * 21
        return M.MAVLink_odometry_message(self._us(), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *map(float, e.pos),
                                          [float(x) for x in quaternion_from_matrix(e.rot)], *map(float, v_body),
                                          *map(float, e.rates), nan21, nan21, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 100)

    def _flow_height(self) -> float:
        return max(0.1, -self.sim.estimate.pos[2] + self.sim.autopilot.home[2])

    def optical_flow_rad(self) -> M.MAVLink_optical_flow_rad_message:
        """Integrated flow over 0.1 s: linear motion along +x gives +integrated_y, along +y gives -integrated_x."""
        r, dt, h = self.sim.readings, 0.1, self._flow_height()
        fx, fy = r.flow_vel
        return M.MAVLink_optical_flow_rad_message(self._us(), 0, int(dt * 1e6), float(-fy / h * dt), float(fx / h * dt),
                                                  float(r.gyro[0] * dt), float(r.gyro[1] * dt), float(r.gyro[2] * dt),
                                                  1500, 255, 0, float(h))

    def optical_flow(self) -> M.MAVLink_optical_flow_message:
        r, h = self.sim.readings, self._flow_height()
        fx, fy = r.flow_vel
        return M.MAVLink_optical_flow_message(self._us(), 0, 0, 0, float(fx), float(fy), 255, float(h),
                                              float(-fy / h), float(fx / h))

    def battery_status(self) -> M.MAVLink_battery_status_message:
        volts = [16200] + [65535] * 9
        return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, volts,
                                                1500 if self.sim.autopilot.armed else 50, -1, -1,
                                                self.srv.battery_remaining())

    def vfr_hud(self) -> M.MAVLink_vfr_hud_message:
        e, ap = self.sim.estimate, self.sim.autopilot
        gs = float(math.hypot(e.vel[0], e.vel[1]))
        thr = float(np.mean(ap.rotor_cmd ** 2) * self.sim.airframe.kf / self.sim.airframe.max_motor_thrust)
        return M.MAVLink_vfr_hud_message(gs, gs, int(math.degrees(e.euler[2]) % 360), int(min(100, thr * 100)),
                                         float(self.srv.origin.alt - e.pos[2]), float(-e.vel[2]))

    def system_time(self) -> M.MAVLink_system_time_message:
        return M.MAVLink_system_time_message(int(time.time() * 1e6), self._ms())

    def truth(self) -> M.MAVLink_hil_state_quaternion_message:
        return truth_message(self._us(), self.sim.truth, self.srv.origin)

    def attack(self) -> M.MAVLink_debug_float_array_message:
        return attack_state_message(self._us(), self.sim.attack_state)

    def autopilot_version(self) -> M.MAVLink_autopilot_version_message:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        version = (1 << 24) | (15 << 16) | (4 << 8) | 255  # "PX4 1.15.4", official
        githash = list(b"armorsim")
        return M.MAVLink_autopilot_version_message(caps, version, 0, 0, 0, githash, [0] * 8, [0] * 8, 0, 0,
                                                   0x41524D4F52, [0] * 18)


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def _u16(v: float) -> int:
    return int(max(0, min(65535, round(v))))
