"""A pymavlink ground station flies ``armor-mav sitl``: command acks, offboard rules, failsafes, auto-disarm."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil
from sitl_support import Sitl, command, drain, wait_for

from simulator.sitl import DEFAULT_HOME

M = mavutil.mavlink
NAN = float("nan")
MASK_POS = 0x09F8  # MAVSDK set_position_ned


def _mode(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _wait_mode(c, main: int, sub: int, timeout: float = 5.0, pump=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pump:
            pump()
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
        if hb is not None and hb.get_srcComponent() == 1 and _mode(hb) == (main, sub):
            return hb
    return None


def _setpoint(c, x: float, y: float, z: float, frame: int = M.MAV_FRAME_LOCAL_NED) -> None:
    c.mav.set_position_target_local_ned_send(0, 1, 1, frame, MASK_POS, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)


@pytest.fixture
def gcs(tmp_path):
    s = Sitl(tmp_path / "sitl.log", "--speed", "4", "--seed", "2", "--sensors", "white")  # mechanics: white noise
    c = s.connect("api")
    yield s, c
    c.close()
    s.stop()


def test_commands_offboard_rules_and_failsafes(gcs):
    sitl, c = gcs
    c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 3.0, 9)
    assert wait_for(c, "PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == 3.0
    # refused while disarmed / out of range
    assert command(c, M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    hb = _wait_mode(c, 4, 3)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
    assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED  # idempotent
    assert command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 5.0).result == M.MAV_RESULT_DENIED  # 5 m AMSL
    assert command(c, M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7).result == M.MAV_RESULT_ACCEPTED
    assert _wait_mode(c, 4, 2) is not None  # AUTO.TAKEOFF
    assert _wait_mode(c, 4, 3, timeout=10) is not None  # takeoff complete -> AUTO.LOITER
    drain(c)
    lp = wait_for(c, "LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-3.0, abs=0.4)
    assert wait_for(c, "EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED  # in the air
    # OFFBOARD only while setpoints arrive
    assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    _setpoint(c, 0, 0, -3, frame=M.MAV_FRAME_GLOBAL)  # unsupported frame: dropped with a STATUSTEXT
    assert wait_for(c, "STATUSTEXT", lambda m: "frame 0 unsupported" in m.text, 3) is not None
    assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    _setpoint(c, 3, 0, -3)
    assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == M.MAV_RESULT_ACCEPTED
    last = [0.0]

    def stream():
        if time.monotonic() - last[0] > 0.05:
            _setpoint(c, 3, 0, -3)
            last[0] = time.monotonic()

    assert _wait_mode(c, 6, 0, pump=stream) is not None
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        stream()
        c.recv_match(blocking=True, timeout=0.02)
    drain(c)
    lp = wait_for(c, "LOCAL_POSITION_NED")
    assert lp.x > 1.5  # flying to the setpoint
    # the companion stops: after COM_OF_LOSS_T (1 s simulated) the vehicle holds
    hold = _wait_mode(c, 4, 3, timeout=3)
    assert hold is not None and hold.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert "Failsafe: offboard signal lost" in sitl.log()
    # RTL acks and shows; back to hold
    assert command(c, M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
    assert _wait_mode(c, 4, 5) is not None
    assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 4, 3).result == M.MAV_RESULT_ACCEPTED
    # goto (QGC / MAVSDK goto_location): DO_REPOSITION as COMMAND_INT, 4 m north at 3 m above home
    drain(c)
    here = wait_for(c, "LOCAL_POSITION_NED")
    lat, lon, _ = DEFAULT_HOME.to_global(here.x + 4.0, here.y, 0.0)
    assert command(c, M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1).result == M.MAV_RESULT_ACCEPTED
    assert command(c, M.MAV_CMD_DO_CHANGE_SPEED, 1, 500.0, -1).result == M.MAV_RESULT_DENIED
    c.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, NAN,
                           int(lat * 1e7), int(lon * 1e7), 3.0)
    ack = wait_for(c, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION, 3)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    time.sleep(2.5)
    drain(c)
    there = wait_for(c, "LOCAL_POSITION_NED")
    assert there.x - here.x == pytest.approx(4.0, abs=0.6) and there.z == pytest.approx(-3.0, abs=0.5)
    # COM_OBL_RC_ACT = 4: offboard loss lands, then the vehicle disarms by itself
    c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", 5.6e-45, M.MAV_PARAM_TYPE_INT32)  # byte-wise 4
    assert wait_for(c, "PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT") is not None
    _setpoint(c, 0, 0, -3)
    assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == M.MAV_RESULT_ACCEPTED
    assert _wait_mode(c, 4, 6, timeout=4) is not None  # AUTO.LAND after the loss
    deadline = time.monotonic() + 20
    disarmed = None
    while time.monotonic() < deadline and disarmed is None:
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        if hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            disarmed = hb
    assert disarmed is not None
    log = sitl.log()
    assert log.index("Landing detected") < log.index("Disarmed")


def test_attitude_and_body_velocity_setpoints(gcs):
    sitl, c = gcs
    assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert command(c, M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7).result == M.MAV_RESULT_ACCEPTED
    assert _wait_mode(c, 4, 3, timeout=10) is not None
    assert _wait_mode(c, 4, 3, timeout=10) is not None
    # body-frame velocity (MAVSDK set_velocity_body mask) with the vehicle yawed 90 deg: body x is east
    yaw = math.pi / 2
    _setpoint(c, 0, 0, -2.5)

    def face_east():
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x09F8, 0, 0, -2.5, 0, 0, 0,
                                                 0, 0, 0, yaw, 0)

    assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == M.MAV_RESULT_ACCEPTED
    t_end = time.monotonic() + 2.0  # turn to face east
    while time.monotonic() < t_end:
        face_east()
        c.recv_match(blocking=True, timeout=0.05)
    drain(c)
    start = wait_for(c, "LOCAL_POSITION_NED")
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_NED, 0x05C7, 0, 0, 0, 2.0, 0, 0,
                                                 0, 0, 0, 0, 0)
        c.recv_match(blocking=True, timeout=0.05)
    drain(c)
    end = wait_for(c, "LOCAL_POSITION_NED")
    assert end.y - start.y > 3.0 and abs(end.x - start.x) < 1.5
    # attitude + thrust (MAVSDK set_attitude mask 7): 10 deg roll at about hover thrust tilts it
    q_roll = [math.cos(math.radians(5)), math.sin(math.radians(5)), 0.0, 0.0]
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        c.mav.set_attitude_target_send(0, 1, 1, 7, q_roll, 0, 0, 0, 0.58)
        c.recv_match(blocking=True, timeout=0.05)
    drain(c)
    att = wait_for(c, "ATTITUDE")
    assert att.roll == pytest.approx(math.radians(10), abs=math.radians(4))
    _setpoint(c, end.x, end.y, -2.5)
    assert _wait_mode(c, 6, 0) is not None


@pytest.mark.parametrize("injection", ["estimator", "observation"])
def test_gps_spoof_by_parameters_for_each_injection_point(tmp_path, injection):
    """estimator: the autopilot flies the spoofed estimate, so the truth moves away; observation: only the
    reported position moves (the paper's setting)."""
    s = Sitl(tmp_path / "sitl.log", "--speed", "4", "--injection", injection, "--truth-on-companion")
    c = s.connect("api")
    try:
        assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert command(c, M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7).result == 0
        assert _wait_mode(c, 4, 2) is not None and _wait_mode(c, 4, 3, timeout=10) is not None
        for name, value in (("ATK_DIR", 90.0), ("ATK_MAG", 8.0), ("ATK_RATE", 2.0), ("ATK_DUR", 30.0)):
            c.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            assert wait_for(c, "PARAM_VALUE", lambda m, n=name: m.param_id == n, 3) is not None
        c.mav.param_set_send(1, 1, b"ATK_ENABLE", 1.4e-45, M.MAV_PARAM_TYPE_INT32)
        assert wait_for(c, "STATUSTEXT", lambda m: m.text.startswith("ATTACK START gps drift"), 3) is not None
        time.sleep(2.5)  # 10 s simulated: the 8 m offset is complete and the loops have settled
        drain(c)
        est = wait_for(c, "GLOBAL_POSITION_INT")
        truth = wait_for(c, "HIL_STATE_QUATERNION")
        est_e = DEFAULT_HOME.to_local(est.lat / 1e7, est.lon / 1e7, DEFAULT_HOME.alt)[1]
        true_e = DEFAULT_HOME.to_local(truth.lat / 1e7, truth.lon / 1e7, DEFAULT_HOME.alt)[1]
        assert est_e - true_e == pytest.approx(8.0, abs=1.5)
        if injection == "estimator":
            assert true_e < -6.0 and abs(est_e) < 2.0  # dragged west; still believes it is at the hold point
        else:
            assert abs(true_e) < 1.0 and est_e > 6.5  # holds its true position; reports the spoof
    finally:
        c.close()
        s.stop()
