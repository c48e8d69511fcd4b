"""MAVLink messages built from the SITL's state: pure builders, one message object per call.

Estimate-based messages (ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ...) report what
the vehicle believes; sensor messages (GPS_RAW_INT, HIGHRES_IMU, OPTICAL_FLOW_RAD, ...) carry the
readings the estimator received - attacked, when an attack is active. The builders only read the
state; the server packs each message once for all links.
"""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from simulator.autopilot import Mode
from simulator.rotations import quaternion_from_matrix
from simulator.sitl import px4_modes
from simulator.sitl.state import SitlState
from simulator.sitl.truth import attack_state_message, i16, truth_message, u16

M = mavlink
# Earth magnetic field in NED (gauss), roughly central Europe; declination taken as zero.
MAG_FIELD_NED = np.array([0.21, 0.0, 0.43])
MAG_FIELD_NED_T = tuple(MAG_FIELD_NED.tolist())
MAVLINK_VERSION = 3  # HEARTBEAT.mavlink_version, as every MAVLink 2 autopilot sends it

# SYS_STATUS: the sensors and controllers present, enabled and (but GPS, see sys_status) healthy
SENSORS_PRESENT = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
                   | M.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_GEOFENCE | M.MAV_SYS_STATUS_AHRS
                   | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK)
# HIGHRES_IMU.fields_updated: accel, gyro, mag, absolute pressure, pressure altitude, temperature
HIGHRES_IMU_FIELDS = (M.HIGHRES_IMU_UPDATED_XACC | M.HIGHRES_IMU_UPDATED_YACC | M.HIGHRES_IMU_UPDATED_ZACC
                      | M.HIGHRES_IMU_UPDATED_XGYRO | M.HIGHRES_IMU_UPDATED_YGYRO | M.HIGHRES_IMU_UPDATED_ZGYRO
                      | M.HIGHRES_IMU_UPDATED_XMAG | M.HIGHRES_IMU_UPDATED_YMAG | M.HIGHRES_IMU_UPDATED_ZMAG
                      | M.HIGHRES_IMU_UPDATED_ABS_PRESSURE | M.HIGHRES_IMU_UPDATED_PRESSURE_ALT
                      | M.HIGHRES_IMU_UPDATED_TEMPERATURE)
FLOW_INTEGRATION = 0.1  # s of OPTICAL_FLOW_RAD integration
# ESTIMATOR_STATUS.flags of a healthy EKF2 with GPS: attitude, velocity, relative and absolute position, predictions
ESTIMATOR_OK = (M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT
                | M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_POS_VERT_ABS
                | M.ESTIMATOR_PRED_POS_HORIZ_REL | M.ESTIMATOR_PRED_POS_HORIZ_ABS)
BATTERY_MV = 16200  # a full 4S pack, held constant
CURRENT_ARMED_CA, CURRENT_DISARMED_CA = 1500, 50  # battery current, cA
UINT16_UNKNOWN = 65535  # "unknown" in a uint16 field (GPS course, cell voltages)

# Every message a builder exists for: streamable, or sent on request.
BUILT = ("SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
         "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION", "ALTITUDE", "HIGHRES_IMU", "ODOMETRY",
         "OPTICAL_FLOW_RAD", "OPTICAL_FLOW", "BATTERY_STATUS", "VFR_HUD", "SYSTEM_TIME", "HIL_STATE_QUATERNION",
         "DEBUG_FLOAT_ARRAY", "AUTOPILOT_VERSION", "HEARTBEAT", "GPS_GLOBAL_ORIGIN", "ESTIMATOR_STATUS")
MESSAGE_NAMES = {getattr(M, f"MAVLINK_MSG_ID_{name}"): name for name in BUILT}  # message id -> name


class MessageBuilders:
    """One builder per message in :data:`BUILT`, reading a :class:`SitlState`; ``builders`` maps name -> builder."""

    names = MESSAGE_NAMES  # message id -> name, of what can be streamed or asked for

    def __init__(self, state: SitlState) -> None:
        self.state = state
        self.sim = state.sim
        self.origin = state.origin
        self.builders = {
            "SYS_STATUS": self.sys_status, "EXTENDED_SYS_STATE": self.extended_sys_state,
            "ATTITUDE": self.attitude, "ATTITUDE_QUATERNION": self.attitude_quaternion,
            "LOCAL_POSITION_NED": self.local_position_ned, "GLOBAL_POSITION_INT": self.global_position_int,
            "GPS_RAW_INT": self.gps_raw_int, "HOME_POSITION": self.home_position, "ALTITUDE": self.altitude,
            "HIGHRES_IMU": self.highres_imu, "ODOMETRY": self.odometry, "OPTICAL_FLOW_RAD": self.optical_flow_rad,
            "OPTICAL_FLOW": self.optical_flow, "BATTERY_STATUS": self.battery_status, "VFR_HUD": self.vfr_hud,
            "SYSTEM_TIME": self.system_time, "HIL_STATE_QUATERNION": self.truth, "DEBUG_FLOAT_ARRAY": self.attack,
            "AUTOPILOT_VERSION": self.autopilot_version, "HEARTBEAT": self.heartbeat,
            "GPS_GLOBAL_ORIGIN": self.gps_global_origin, "ESTIMATOR_STATUS": self.estimator_status,
        }

    # ------------------------------------------------------------------ helpers
    def _ms(self) -> int:
        return round(self.sim.steps * self.sim.dt * 1e3) & 0xFFFFFFFF  # from the step count: no float drift

    def _us(self) -> int:
        return round(self.sim.steps * self.sim.dt * 1e6)

    def _current(self) -> int:
        return CURRENT_ARMED_CA if self.sim.autopilot.armed else CURRENT_DISARMED_CA

    # ----------------------------------------------------------------- messages
    def heartbeat(self) -> M.MAVLink_heartbeat_message:
        ap = self.sim.autopilot
        status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                           px4_modes.base_mode(ap.mode, ap.armed), px4_modes.custom_mode(ap.mode),
                                           status, MAVLINK_VERSION)

    def sys_status(self) -> M.MAVLink_sys_status_message:
        health = SENSORS_PRESENT
        if self.sim.estimate.gps_rejected:
            health &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        return M.MAVLink_sys_status_message(SENSORS_PRESENT, SENSORS_PRESENT, health, 250, BATTERY_MV,
                                            self._current(), self.state.battery_remaining(), 0, 0, 0, 0, 0, 0)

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
        lat, lon, alt = self.origin.to_global(n, east, d)
        rel = -(d - float(self.sim.autopilot.home[2]))
        vn, ve, vd = e.vel.tolist()
        hdg = int(math.degrees(e.euler[2]) % 360.0 * 100) % 36000
        return M.MAVLink_global_position_int_message(self._ms(), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                     int(rel * 1000), i16(vn * 100), i16(ve * 100), i16(vd * 100),
                                                     hdg)

    def gps_raw_int(self) -> M.MAVLink_gps_raw_int_message:
        r = self.sim.readings
        lat, lon, alt = self.origin.to_global(*r.gps_pos)
        vel = math.hypot(r.gps_vel[0], r.gps_vel[1])
        cog = int(math.degrees(math.atan2(r.gps_vel[1], r.gps_vel[0])) % 360.0 * 100) if vel > 0.2 else UINT16_UNKNOWN
        fixed = self.state.gps_fix()
        fix, sats = (M.GPS_FIX_TYPE_3D_FIX, 12) if fixed else (M.GPS_FIX_TYPE_NO_FIX, 0)
        return M.MAVLink_gps_raw_int_message(self._us(), fix, int(lat * 1e7), int(lon * 1e7),
                                             int(alt * 1000), 70, 90, u16(vel * 100), cog, sats, int(alt * 1000),
                                             300, 500, 100, 0)

    def gps_global_origin(self) -> M.MAVLink_gps_global_origin_message:
        o = self.origin
        return M.MAVLink_gps_global_origin_message(int(o.lat * 1e7), int(o.lon * 1e7), int(o.alt * 1000), self._us())

    def home_position(self) -> M.MAVLink_home_position_message:
        h = self.sim.autopilot.home
        lat, lon, alt = self.origin.to_global(*h)
        return M.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), *map(float, h),
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us())

    def altitude(self) -> M.MAVLink_altitude_message:
        e, o = self.sim.estimate, self.origin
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
        alt = self.origin.alt + r.baro_alt
        pressure = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return M.MAVLink_highres_imu_message(self._us(), *r.accel.tolist(), *r.gyro.tolist(), *mag,
                                             float(pressure), 0.0, float(alt), 15.0, HIGHRES_IMU_FIELDS, 0)

    def odometry(self) -> M.MAVLink_odometry_message:
        e = self.sim.estimate
        v_body = e.rot.T @ e.vel
        nan21 = [float("nan")] * 21
        return M.MAVLink_odometry_message(self._us(), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *map(float, e.pos),
                                          [float(x) for x in quaternion_from_matrix(e.rot)], *map(float, v_body),
                                          *map(float, e.rates), nan21, nan21, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 100)

    def optical_flow_rad(self) -> M.MAVLink_optical_flow_rad_message:
        """Integrated flow: linear motion along +x gives +integrated_y, along +y gives -integrated_x."""
        r, dt = self.sim.readings, FLOW_INTEGRATION
        h, quality = max(0.05, float(r.flow_range)), round(255 * float(r.flow_quality))
        fx, fy = r.flow_vel
        return M.MAVLink_optical_flow_rad_message(self._us(), 0, int(dt * 1e6), float(-fy / h * dt), float(fx / h * dt),
                                                  float(r.gyro[0] * dt), float(r.gyro[1] * dt), float(r.gyro[2] * dt),
                                                  1500, quality, 0, h)

    def optical_flow(self) -> M.MAVLink_optical_flow_message:
        r = self.sim.readings
        h, quality = max(0.05, float(r.flow_range)), round(255 * float(r.flow_quality))
        fx, fy = r.flow_vel
        return M.MAVLink_optical_flow_message(self._us(), 0, 0, 0, float(fx), float(fy), quality, h,
                                              float(-fy / h), float(fx / h))

    def estimator_status(self) -> M.MAVLink_estimator_status_message:
        """The estimator's GPS gate as EKF2 reports its checks: pos_horiz_ratio = horizontal innovation / gate
        (above 1: rejected, flags GPS_GLITCH); the other checks do not exist here and read 0."""
        e, sim = self.sim.estimate, self.sim
        flags = ESTIMATOR_OK | (M.ESTIMATOR_GPS_GLITCH if e.gps_rejected else 0)
        ratio = float(e.gps_innovation) / sim.estimator.cfg.gps_gate
        sx, _, sz = (math.hypot(a, b) for a, b in zip(sim.sensors.cfg.gps_pos_std, sim.sensors.cfg.gps_wander_std))
        return M.MAVLink_estimator_status_message(self._us(), flags, 0.0, ratio, 0.0, 0.0, 0.0, 0.0, float(sx),
                                                  float(sz))

    def battery_status(self) -> M.MAVLink_battery_status_message:
        volts = [BATTERY_MV] + [UINT16_UNKNOWN] * 9
        return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, volts,
                                                self._current(), -1, -1, self.state.battery_remaining())

    def vfr_hud(self) -> M.MAVLink_vfr_hud_message:
        e, ap = self.sim.estimate, self.sim.autopilot
        gs = float(math.hypot(e.vel[0], e.vel[1]))
        thr = float(np.mean(ap.rotor_cmd ** 2) * self.sim.airframe.kf / self.sim.airframe.max_motor_thrust)
        return M.MAVLink_vfr_hud_message(gs, gs, int(math.degrees(e.euler[2]) % 360), int(min(100, thr * 100)),
                                         float(self.origin.alt - e.pos[2]), float(-e.vel[2]))

    def system_time(self) -> M.MAVLink_system_time_message:
        return M.MAVLink_system_time_message(int(time.time() * 1e6), self._ms())

    def truth(self) -> M.MAVLink_hil_state_quaternion_message:
        return truth_message(self._us(), self.sim.truth, self.origin)

    def attack(self) -> M.MAVLink_debug_float_array_message:
        return attack_state_message(self._us(), self.sim.attack_state)

    def autopilot_version(self) -> M.MAVLink_autopilot_version_message:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        version = (1 << 24) | (15 << 16) | (4 << 8) | 255  # "PX4 1.15.4", official
        githash = list(b"armorsim")
        uid = int.from_bytes(b"ARMOR", "big")
        return M.MAVLink_autopilot_version_message(caps, version, 0, 0, 0, githash, [0] * 8, [0] * 8, 0, 0, uid,
                                                   [0] * 18)

