"""``armor-mav sitl --dialect ardupilot`` replayed against the sequences measured on a real ArduCopter SITL
(issue 12): the boot, refused then accepted arming, the auto-disarm, GUIDED takeoff and flight, the
SIM_GPS1_GLTCH_* spoof (estimate moves, truth does not) and the GPS-off failsafe. pymavlink over TCP."""

from __future__ import annotations

import math
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm
from sitl_support import REPO, wait_for

from armor_mav.launcher import SitlProcess

M = apm
GUIDED, LOITER, LAND, STABILIZE = 4, 5, 9, 0
M_PER_DEG = 6371000.0 * math.pi / 180.0


class ApSitl(SitlProcess):
    """``armor-mav sitl --dialect ardupilot ARGS`` on free TCP ports, started on construction."""

    def __init__(self, log_path: Path, *args: str) -> None:
        super().__init__(dialect="ardupilot", extra_args=args, output=log_path, cwd=REPO)
        self.start()

    def connect(self, offset: int = 0, source_system: int = 245):
        """A pymavlink client on serial port ``tcp_port + offset`` that has seen a heartbeat."""
        c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{self.tcp_port + offset}", source_system=source_system,
                                       source_component=190, dialect="ardupilotmega", autoreconnect=False)
        assert c.wait_heartbeat(timeout=10) is not None, "no heartbeat"
        return c


def ack(c, cmd: int, *params: float, timeout: float = 3.0):
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(1, 1, cmd, 0, *p)
    return wait_for(c, "COMMAND_ACK", lambda m: m.command == cmd, timeout)


def mode(c, number: int, timeout: float = 5.0) -> bool:
    a = ack(c, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
    assert a is not None and a.result == M.MAV_RESULT_ACCEPTED, a
    return wait_for(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.custom_mode == number, timeout) is not None


def text(c, needle: str, timeout: float = 10.0):
    return wait_for(c, "STATUSTEXT", lambda m: needle in m.text, timeout)


def param_set(c, name: str, value: float):
    """PARAM_SET, and the PARAM_VALUE that answers it."""
    c.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    reply = wait_for(c, "PARAM_VALUE", lambda m: m.param_id == name, 3)
    assert reply is not None
    return reply


def takeoff(c, alt: float) -> None:
    assert mode(c, GUIDED)
    a = ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert a is not None and a.result == M.MAV_RESULT_ACCEPTED, a
    a = ack(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt)
    assert a is not None and a.result == M.MAV_RESULT_ACCEPTED, a
    assert wait_for(c, "LOCAL_POSITION_NED", lambda m: m.z < -0.9 * alt, 20) is not None


def test_boot_refused_arming_auto_disarm_takeoff_guided_flight(tmp_path):
    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "2", "--speed", "5")
    c = sitl.connect()  # the simulation starts now
    try:
        hb = wait_for(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert (hb.autopilot, hb.type, hb.custom_mode, hb.get_srcComponent()) == (
            M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_QUADROTOR, STABILIZE, 1)
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        gps = wait_for(c, "GPS_RAW_INT", timeout=3)
        assert gps is not None and gps.fix_type < 3 and gps.time_usec < 1.0e6  # no fix yet
        a = ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert a is not None and a.result == M.MAV_RESULT_FAILED
        assert "Arm: Need Position Estimate" in sitl.output()  # (the STATUSTEXT comes just before the ACK)
        lp = wait_for(c, "LOCAL_POSITION_NED", timeout=5)
        assert lp is not None and lp.time_boot_ms >= 2000  # only once the EKF has its origin
        assert wait_for(c, "GPS_RAW_INT", lambda m: m.fix_type == 3, 3) is not None
        assert wait_for(c, "LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= 4200, 5) is not None  # ready (43/21 S)
        # armed without a takeoff: ArduCopter disarms after DISARM_DELAY
        param_set(c, "DISARM_DELAY", 2)
        assert mode(c, GUIDED)
        a = ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert a is not None and a.result == M.MAV_RESULT_ACCEPTED
        assert text(c, "Arming motors", 3) is not None or "Arming motors" in sitl.output()
        assert text(c, "Disarming motors", 5) is not None
        # takeoff in GUIDED, then one position target flown with no stream
        takeoff(c, 5.0)
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 10, 5, -5,
                                                 0, 0, 0, 0, 0, 0, 0, 0)
        there = wait_for(c, "LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), (10, 5, -5)) < 0.7, 20)
        assert there is not None
        hb = wait_for(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
        assert hb.custom_mode == GUIDED and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert mode(c, LOITER)
        assert mode(c, LAND)
        assert wait_for(c, "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 30) is not None
    finally:
        c.close()
        sitl.stop()


def test_a_position_target_during_the_takeoff_keeps_the_vehicle_on_the_ground_until_it_disarms(tmp_path):
    """Measured on ArduCopter SITL: GUIDED, arm, NAV_TAKEOFF to 5 m, then position targets at the spot on the ground
    at 10 Hz: the take-off ends where it stands; the vehicle never climbs and disarms DISARM_DELAY s after arming."""
    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "0", "--speed", "5")
    c = sitl.connect()
    try:
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        param_set(c, "DISARM_DELAY", 3)
        assert mode(c, GUIDED)
        a = ack(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert a is not None and a.result == M.MAV_RESULT_ACCEPTED, a
        armed_ms = wait_for(c, "LOCAL_POSITION_NED", timeout=3).time_boot_ms
        a = ack(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 5.0)
        assert a is not None and a.result == M.MAV_RESULT_ACCEPTED, a
        highest, disarmed_ms = 0.0, None
        deadline = time.monotonic() + 10
        while disarmed_ms is None and time.monotonic() < deadline:
            c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 0, 0, 0,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
            m = c.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True, timeout=0.02)
            if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                highest, last_ms = max(highest, -m.z), m.time_boot_ms
            elif m is not None and m.get_srcSystem() == 1 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                disarmed_ms = last_ms
        assert highest < 0.3, highest
        assert disarmed_ms is not None
        assert 2500 <= disarmed_ms - armed_ms <= 4500, disarmed_ms - armed_ms  # 3 s after arming, not after take-off
    finally:
        c.close()
        sitl.stop()


def test_gps_glitch_from_a_second_client_moves_the_estimate_not_the_truth(tmp_path):
    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "0", "--speed", "5")
    c = sitl.connect()
    tool = sitl.connect(offset=2, source_system=246)  # SERIAL1, as an attack tool beside the ground station
    try:
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        time.sleep(0.5)
        lp0, truth0 = wait_for(c, "LOCAL_POSITION_NED"), wait_for(c, "SIMSTATE")
        for metres in (1.0, 2.0, 3.0, 4.0):  # a slow drift, as the tools ramp it: under the EKF gate
            param_set(tool, "SIM_GPS1_GLTCH_X", metres / M_PER_DEG)
            time.sleep(0.2)
        assert wait_for(c, "LOCAL_POSITION_NED", lambda m: m.x - lp0.x > 3.0, 5) is not None
        truth = wait_for(c, "SIMSTATE")
        assert abs(truth.lat - truth0.lat) < 20  # degE7: under 0.2 m
        ekf = wait_for(c, "EKF_STATUS_REPORT")
        assert not ekf.flags & M.EKF_GPS_GLITCHING
        param_set(tool, "SIM_GPS1_GLTCH_Y", 55.0 / (M_PER_DEG * math.cos(math.radians(47.397742))))  # a jump
        assert wait_for(c, "EKF_STATUS_REPORT", lambda m: m.flags & M.EKF_GPS_GLITCHING, 5) is not None
        assert "GPS Glitch or Compass error" in sitl.output()  # the rising edge's STATUSTEXT
        assert param_set(tool, "SIM_GPS1_GLTCH_Z", 150.0).param_value == 0  # 160 m: beyond the table, refused
        assert abs(wait_for(c, "SIMSTATE").lng - truth0.lng) < 30
    finally:
        tool.close()
        c.close()
        sitl.stop()


def test_gps_off_in_flight_is_the_ekf_failsafe_to_land(tmp_path):
    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "0", "--speed", "5")
    c = sitl.connect()
    try:
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        takeoff(c, 4.0)
        param_set(c, "SIM_GPS1_ENABLE", 0)
        assert wait_for(c, "GPS_RAW_INT", lambda m: m.fix_type < 3, 3) is not None
        assert text(c, "EKF Failsafe: changed to LAND Mode", 5) is not None
        assert wait_for(c, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.custom_mode == LAND, 3) is not None
        assert wait_for(c, "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 30) is not None
    finally:
        c.close()
        sitl.stop()


def test_hostile_bytes_and_values_over_tcp_are_refused_and_counted(tmp_path):
    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "0", "--speed", "5")
    c = sitl.connect()
    try:
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        takeoff(c, 4.0)
        c.write(b"\xfd\x09junk" + bytes(range(256)) + bytes(300))  # junk in the byte stream (zeros end any frame)
        inf, nan = float("inf"), float("nan")
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, inf, 0, -4,
                                                 0, 0, 0, 0, 0, 0, 0, 0)
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                                                 nan, 0, 0, 0, 0, 0, 0, 0)
        a = ack(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, inf)
        assert a is not None and a.result == M.MAV_RESULT_DENIED
        a = ack(c, M.MAV_CMD_DO_SET_MODE, nan, 4)
        assert a is not None and a.result == M.MAV_RESULT_DENIED
        a = ack(c, M.MAV_CMD_DO_SET_MODE, 1, 3)  # AUTO: not emulated
        assert a is not None and a.result == M.MAV_RESULT_FAILED
        c.mav.request_data_stream_send(1, 1, 200, 255, 1)  # no such group: ignored
        assert param_set(c, "DISARM_DELAY", nan).param_value == 10
        a = ack(c, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_STATUSTEXT)
        first = wait_for(c, "STATUSTEXT", lambda m: "refused input" in m.text, 3)
        assert first is not None
        chunks = [first.text]
        while (more := wait_for(c, "STATUSTEXT", lambda m: m.id == first.id, 0.5)) is not None:
            chunks.append(more.text)
        counters = "".join(chunks)
        assert "1 malformed" in counters and "2 setpoint" in counters and "0 error" in counters, counters
        lp = wait_for(c, "LOCAL_POSITION_NED", timeout=3)
        assert lp is not None and abs(lp.z + 4.0) < 0.5 and abs(lp.x) < 0.5  # still holding, where it was
    finally:
        c.close()
        sitl.stop()
    assert "malformed" in sitl.output() and "0 error" in sitl.output()


def test_sim_params_map_onto_the_attack_table():
    from simulator.sitl import ardupilot_params as ap
    from simulator.sitl.config import SitlConfig
    from simulator.sitl.fronts import FRONTS

    front = FRONTS["ardupilot"]
    from simulator.sitl.tcp_link import serial_links

    state = front.build(SitlConfig(dialect="ardupilot", boot_delay=0.0, links=serial_links()))
    try:
        front.events(state)
        params = state.params
        assert params.message("DISARM_DELAY").param_value == 10.0  # the value itself, not a byte image
        assert state.on_param is not None
        from simulator.sitl.param_effects import apply_param
        assert apply_param(state, "SIM_GPS1_GLTCH_X", 30.0 / M_PER_DEG) is None
        spec = state.on_param.glitch
        assert spec.pattern == "stair" and abs(spec.magnitude - 30.0) < 0.01 and spec.step == 20.0
        assert spec.direction[0] > 0.999
        assert apply_param(state, "SIM_GPS1_GLTCH_Z", -3.0) is None  # 3 m down on top
        assert state.on_param.glitch.direction[2] > 0.09
        assert apply_param(state, "SIM_GPS1_GLTCH_X", 0.0) is None
        assert apply_param(state, "SIM_GPS1_GLTCH_Z", 0.5) is None  # under 1 m: stored, nothing applied
        assert state.on_param.glitch is None and params["SIM_GPS1_GLTCH_Z"] == 0.5
        assert apply_param(state, "SIM_GYR1_RND", 5.0) is None and state.on_param.notes
        assert apply_param(state, "SIM_GPS1_ENABLE", 0) is None and not state.gps_fix()
        assert ap.NOT_EMULATED >= {"SIM_GYR1_RND", "SIM_ACC1_BIAS_X", "SIM_MAG1_OFS_X", "SIM_FLOW_ENABLE"}
    finally:
        state.sim.close()


def test_a_tcp_serial_port_parses_frames_split_across_reads_and_takes_one_client():
    import socket

    from pymavlink.dialects.v20 import common

    from armor_mav.ports import free_tcp_base
    from simulator.sitl.tcp_link import TcpLink, serial_links

    link = TcpLink(serial_links(free_tcp_base())[0])
    client = socket.create_connection(("127.0.0.1", link.spec.bind_port))
    try:
        deadline = time.monotonic() + 2
        while not link.accept() and time.monotonic() < deadline:
            time.sleep(0.01)
        mav = common.MAVLink(None, srcSystem=9, srcComponent=9)
        frame = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        client.sendall(frame[:7])
        time.sleep(0.05)
        assert link.receive() == []
        client.sendall(frame[7:])
        time.sleep(0.05)
        got = link.receive()
        assert [m.get_type() for m in got] == ["COMMAND_LONG"] and link.bad == 0
        second = socket.create_connection(("127.0.0.1", link.spec.bind_port))  # waits in the backlog
        link.send(common.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3))
        link.flush()
        assert client.recv(100)[0] == 0xFD
        second.close()
        client.close()
        time.sleep(0.05)
        link.receive()
        assert not link.connected  # the client left: the port waits for the next one
    finally:
        link.close()


def test_armor_ekf_flies_through_a_glitch_ramp_the_ekf_accepts(tmp_path):
    """The attack measured on a real ArduCopter (issue 16): while the vehicle flies a GUIDED leg, a second client
    ramps SIM_GPS1_GLTCH_X/Y to 13.5 m north-east over 15 s; the EKF follows it without a glitch flag. armor-ekf,
    reading ArduPilot's OPTICAL_FLOW, raises the GPS alert and ends near the true goal; the estimate ends the
    spoof's size away from the truth. Measured on a 45 m leg: 2.1 m off; 13.7 m before the daemon read ArduPilot's
    OPTICAL_FLOW and the filter had its ramp test."""
    import threading

    from armor_mav import replay
    from armor_mav.launcher import run_connect

    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "0", "--no-wait", "--truth-on-companion", "--seed", "2")
    tool = sitl.connect(offset=2, source_system=246)
    lon_m = M_PER_DEG * math.cos(math.radians(47.397742))

    def spoof():
        armed_guided = wait_for(tool, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.custom_mode == GUIDED
                                and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 60)
        if armed_guided is None:
            return
        time.sleep(8.0)
        for k in range(1, 31):
            n = 9.55 * k / 30
            tool.mav.param_set_send(1, 1, b"SIM_GPS1_GLTCH_X", n / M_PER_DEG, M.MAV_PARAM_TYPE_REAL32)
            tool.mav.param_set_send(1, 1, b"SIM_GPS1_GLTCH_Y", n / lon_m, M.MAV_PARAM_TYPE_REAL32)
            time.sleep(0.5)

    spoofer = threading.Thread(target=spoof, daemon=True)
    spoofer.start()
    try:
        run = run_connect(sitl, "armor-ekf", goal=(30.0, 0.0, -6.0), takeoff=6.0, fly_for=45.0, log_dir=tmp_path,
                          extra_args=("--carrot", "15"), timeout_s=150.0)
    finally:
        spoofer.join(timeout=30)
        tool.close()
        sitl.stop()
    assert run.returncode == 0, (run.stdout + run.stderr)[-2000:]
    fl = replay.load(run.flight_log())
    s = replay.summarize(fl)
    assert any(a.startswith("ARMOR: GPS spoofing suspected") for a in s["alerts"]), s["alerts"]
    est_end = fl.ticks[-1]["pos"]
    assert math.dist(est_end[:2], fl.truth_pos[-1][:2]) > 8.0  # the EKF did follow the ramp
    assert s["final_error_true_m"] < 5.0, s
