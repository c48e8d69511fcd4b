"""The ArduPilot dialect's messages: an ArduCopter HEARTBEAT and AUTOPILOT_VERSION, SIMSTATE (164) as
the simulator's truth, EKF_STATUS_REPORT (193) from our estimator's GPS gate, and the data-stream groups
of REQUEST_DATA_STREAM, and OPTICAL_FLOW in ArduPilot's units in place of OPTICAL_FLOW_RAD. Everything else is the
shared builders' (``messages.py``)."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as apm

from simulator.airframe import GRAVITY
from simulator.rotations import euler_from_matrix
from simulator.sitl import ardupilot_modes as modes
from simulator.sitl.messages import MAVLINK_VERSION, MESSAGE_NAMES, MessageBuilders
from simulator.sitl.state import SitlState
from simulator.sitl.tcp_link import SERIAL_PROFILE, TRUTH_PROFILE

M = apm
# REQUEST_DATA_STREAM stream id -> the messages of that group we build (ArduPilot's groups, GCS_Common.cpp:
# RAW_SENSORS has RAW_IMU there, HIGHRES_IMU here; RC_CHANNELS has nothing here).
STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: ("HIGHRES_IMU",),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"),
    M.MAV_DATA_STREAM_RC_CHANNELS: (),
    M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "SIMSTATE"),
    M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    M.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT", "OPTICAL_FLOW"),
}
STREAM_GROUPS[M.MAV_DATA_STREAM_ALL] = tuple(n for g in list(STREAM_GROUPS.values()) for n in g)
DEFAULT_GROUP_HZ = 4.0  # every group until a client asks otherwise (the rate MAVProxy asks for; our choice)
DEFAULT_RATES = {SERIAL_PROFILE: {n: DEFAULT_GROUP_HZ for n in STREAM_GROUPS[M.MAV_DATA_STREAM_ALL]}}
DEFAULT_RATES[TRUTH_PROFILE] = {**DEFAULT_RATES[SERIAL_PROFILE], "HIL_STATE_QUATERNION": 30, "DEBUG_FLOAT_ARRAY": 30}
MAX_STREAM_HZ = 50.0  # REQUEST_DATA_STREAM rates above this are taken as this
# ArduPilot has no OPTICAL_FLOW_RAD to send (it streams OPTICAL_FLOW, ``optical_flow`` below)
NAMES = {**{k: v for k, v in MESSAGE_NAMES.items() if v != "OPTICAL_FLOW_RAD"}, M.MAVLINK_MSG_ID_SIMSTATE: "SIMSTATE",
         M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: "EKF_STATUS_REPORT"}
EKF_OK = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL | M.EKF_POS_HORIZ_ABS
          | M.EKF_POS_VERT_ABS | M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS)
EKF_NO_POSITION = M.EKF_ATTITUDE | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS | M.EKF_CONST_POS_MODE
ARDUCOPTER_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255  # what AUTOPILOT_VERSION claims: 4.5.7, official


class ArduPilotMessages(MessageBuilders):
    names = NAMES

    def __init__(self, state: SitlState) -> None:
        super().__init__(state)
        self.builders["SIMSTATE"] = self.simstate
        self.builders["EKF_STATUS_REPORT"] = self.ekf_status_report
        self.builders["OPTICAL_FLOW"] = self.optical_flow
        del self.builders["OPTICAL_FLOW_RAD"]

    def heartbeat(self) -> M.MAVLink_heartbeat_message:
        ap = self.sim.autopilot
        mode = self.state.front_mode or modes.STABILIZE
        status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           modes.base_mode(mode, ap.armed), mode, status, MAVLINK_VERSION)

    def optical_flow(self) -> M.MAVLink_optical_flow_message:
        """OPTICAL_FLOW as ArduPilot fills it (GCS_MAVLINK::send_opticalflow): the flow rates about the sensor's x
        and y axes (rad/s; moving along +x body turns the image about +y, along +y about -x) with the body rates
        added, the same less the body rates in ``flow_comp_m_x/y`` (rad/s, whatever the field's name says),
        ``flow_x/y`` the rates truncated to integers, and the EKF's height above ground (here the estimate's
        height over the flat ground) as ``ground_distance``."""
        r = self.sim.readings
        h, quality = max(0.05, float(r.flow_range)), round(255 * float(r.flow_quality))
        fx, fy = r.flow_vel
        comp_x, comp_y = -fy / h, fx / h
        rate_x, rate_y = comp_x + float(r.gyro[0]), comp_y + float(r.gyro[1])
        hagl = max(0.0, -float(self.sim.estimate.pos[2]))
        return M.MAVLink_optical_flow_message(self._us() // 1000, 0, int(rate_x), int(rate_y), comp_x, comp_y,
                                              quality, hagl, rate_x, rate_y)

    def simstate(self) -> M.MAVLink_simstate_message:
        """The simulator's truth: attitude, body specific force, body rates, position."""
        s = self.sim.truth
        roll, pitch, yaw = euler_from_matrix(s.rot)
        f = s.rot.T @ (s.acc - [0.0, 0.0, GRAVITY])
        lat, lon, _ = self.origin.to_global(*s.pos)
        return M.MAVLink_simstate_message(float(roll), float(pitch), float(yaw), *map(float, f), *map(float, s.rates),
                                          int(lat * 1e7), int(lon * 1e7))

    def ekf_status_report(self) -> M.MAVLink_ekf_status_report_message:
        """Flags from the estimator (GPS_GLITCHING while its gate rejects the fix); the variances carry the
        gate ratio, as ArduPilot's carry its test ratios."""
        e, st = self.sim.estimate, self.state
        positioned = st.gps_enabled and "LOCAL_POSITION_NED" not in st.boot.withheld(self.sim.time)
        flags = EKF_OK if positioned else EKF_NO_POSITION
        if e.gps_rejected:
            flags |= M.EKF_GPS_GLITCHING
        ratio = float(e.gps_innovation) / self.sim.estimator.cfg.gps_gate if positioned else 0.0
        return M.MAVLink_ekf_status_report_message(flags, ratio, ratio, 0.1, 0.05, 0.0, 0.0)

    def autopilot_version(self) -> M.MAVLink_autopilot_version_message:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        uid = int.from_bytes(b"ARMOR", "big")
        return M.MAVLink_autopilot_version_message(caps, ARDUCOPTER_VERSION, 0, 0, 0, list(b"armorsim"), [0] * 8,
                                                   [0] * 8, 0, 0, uid, [0] * 18)


def stream_interval(rate_hz: int, start: bool) -> float | None:
    """REQUEST_DATA_STREAM's rate as an interval (s); None stops the group."""
    if not start or rate_hz <= 0 or not math.isfinite(rate_hz):
        return None
    return 1.0 / min(float(rate_hz), MAX_STREAM_HZ)
