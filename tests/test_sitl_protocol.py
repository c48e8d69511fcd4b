"""pymavlink against a running ``armor-mav sitl``: identity, streams, commands, parameters, robustness."""

from __future__ import annotations

import math
import random
import socket
import struct
import time

import pytest
from pymavlink import mavutil
from sitl_support import Sitl, command, drain, wait_for

from simulator.sitl.params import INT32, PARAMS, REAL32
from simulator.sitl.truth import decode_attack_array

M = mavutil.mavlink
HOLD = (4 << 16) | (3 << 24)


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    s = Sitl(tmp_path_factory.mktemp("sitl") / "sitl.log", "--speed", "2")
    yield s
    s.stop()


@pytest.fixture(scope="module")
def api(sitl):
    c = sitl.connect("api")
    yield c
    c.close()


def _param(c, name: str, timeout: float = 3.0):
    drain(c)
    c.mav.param_request_read_send(1, 1, name.encode(), -1)
    return wait_for(c, "PARAM_VALUE", lambda m: m.param_id == name, timeout)


def _set_param(c, name: str, value: float, kind: int):
    raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if kind == INT32 else float(value)
    drain(c)
    c.mav.param_set_send(1, 1, name.encode(), raw, kind)
    return wait_for(c, "PARAM_VALUE", lambda m: m.param_id == name, 3.0)


def _value(m) -> float:
    if m.param_type == INT32:
        return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
    return m.param_value


def test_heartbeat_identity_and_px4_encoding(api):
    hb = wait_for(api, "HEARTBEAT", timeout=5)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == HOLD and hb.base_mode == 29 and hb.system_status == M.MAV_STATE_STANDBY
    assert api.mavlink20()
    assert mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) == "LOITER"


def test_default_streams_and_sensor_telemetry(api):
    drain(api)
    seen: dict[str, object] = {}
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        m = api.recv_match(blocking=True, timeout=0.2)
        if m is not None:
            seen[m.get_type()] = m
    for name in ("SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                 "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION", "ALTITUDE", "HIGHRES_IMU", "ODOMETRY",
                 "OPTICAL_FLOW_RAD", "BATTERY_STATUS", "VFR_HUD", "SYSTEM_TIME"):
        assert name in seen, f"{name} not streamed"
    # the ground-truth channel is off on the companion link by default
    assert "HIL_STATE_QUATERNION" not in seen and "DEBUG_FLOAT_ARRAY" not in seen
    st = seen["SYS_STATUS"]
    for bit in (0x1, 0x2, 0x4, 0x8, 0x20, 0x10000000):
        assert st.onboard_control_sensors_health & bit
    gps = seen["GPS_RAW_INT"]
    assert gps.fix_type == 3 and gps.satellites_visible >= 6
    assert abs(gps.lat / 1e7 - 47.397742) < 1e-4 and abs(gps.lon / 1e7 - 8.545594) < 1e-4
    imu = seen["HIGHRES_IMU"]
    assert imu.zacc == pytest.approx(-9.81, abs=0.3)  # resting: specific force is up
    assert 900 < imu.abs_pressure < 1013
    assert (imu.xmag, imu.ymag, imu.zmag) == pytest.approx((0.21, 0.0, 0.43), abs=0.01)  # level, facing north
    assert seen["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND


def _rate(c, name: str, sim_seconds: float = 2.0) -> float:
    """Messages per simulated second, from their own timestamps."""
    drain(c)
    stamps = []
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        m = c.recv_match(type=name, blocking=True, timeout=0.2)
        if m is None:
            continue
        stamps.append(m.time_boot_ms)
        if stamps[-1] - stamps[0] >= sim_seconds * 1000:
            break
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)


def test_set_message_interval_per_link(api):
    assert _rate(api, "LOCAL_POSITION_NED") == pytest.approx(30, rel=0.1)
    ack = command(api, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert _rate(api, "LOCAL_POSITION_NED") == pytest.approx(10, rel=0.1)
    assert command(api, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0).result == 0
    assert _rate(api, "LOCAL_POSITION_NED") == pytest.approx(30, rel=0.1)
    # truth stays off on the companion link
    ack = command(api, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 100000)
    assert ack.result == M.MAV_RESULT_DENIED
    ack = command(api, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100000)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_request_message_and_legacy_capabilities(api):
    for cmd, p1 in ((M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                    (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)):
        drain(api)
        assert command(api, cmd, p1).result == M.MAV_RESULT_ACCEPTED
        v = wait_for(api, "AUTOPILOT_VERSION", timeout=3)
        assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and v.flight_sw_version >> 24 == 1
    for cmd, p1 in ((M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION), (M.MAV_CMD_GET_HOME_POSITION, 0)):
        assert command(api, cmd, p1).result == 0
        home = wait_for(api, "HOME_POSITION", timeout=3)
        assert abs(home.latitude / 1e7 - 47.397742) < 1e-5 and abs(home.altitude / 1000 - 488.0) < 0.5
    assert command(api, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE).result == 0
    mi = wait_for(api, "MESSAGE_INTERVAL", timeout=3)
    assert mi.message_id == M.MAVLINK_MSG_ID_ATTITUDE and mi.interval_us == 10000


def test_unknown_and_misaddressed_commands(api):
    ack = command(api, 31337)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED and ack.target_system == 245 and ack.target_component == 190
    assert command(api, M.MAV_CMD_DO_SET_MODE, 1, 4, 3, target_component=42, timeout=1.0) is None
    # COMMAND_INT works too
    api.mav.command_int_send(1, 1, 0, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                             0, 0, 0, 0, 0, 0)
    ack = wait_for(api, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE, 3)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    # modes we do not emulate are refused as PX4 refuses them
    assert command(api, M.MAV_CMD_DO_SET_MODE, 1, 1, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert command(api, M.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == M.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoints


def test_parameter_list_read_and_every_set(api):
    drain(api)
    api.mav.param_request_list_send(1, 1)
    got = {}
    deadline = time.monotonic() + 5
    while len(got) < len(PARAMS) and time.monotonic() < deadline:
        m = api.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None:
            got[m.param_id] = m
    assert set(got) == {p.name for p in PARAMS}
    assert all(m.param_count == len(PARAMS) for m in got.values())
    for p in PARAMS:
        m = got[p.name]
        assert m.param_type == p.kind and _value(m) == pytest.approx(p.default)
        if p.name == "ATK_ENABLE":
            continue
        # in range: accepted and echoed; out of range: refused, old value echoed
        new = p.lo if p.default != p.lo else p.hi
        echo = _set_param(api, p.name, new, p.kind)
        if p.readonly:
            assert _value(echo) == pytest.approx(p.default), p.name
            continue
        assert _value(echo) == pytest.approx(new), p.name
        bad = p.hi + (1 if p.kind == INT32 else abs(p.hi) + 1.0)
        echo = _set_param(api, p.name, bad, p.kind)
        assert _value(echo) == pytest.approx(new), p.name
        echo = _set_param(api, p.name, p.default, p.kind)
        assert _value(echo) == pytest.approx(p.default), p.name
    # unknown names are ignored (no PARAM_VALUE), as PX4 does
    drain(api)
    api.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, REAL32)
    assert wait_for(api, "PARAM_VALUE", timeout=1.0) is None
    # read by index; NaN refused
    drain(api)
    api.mav.param_request_read_send(1, 1, b"", 0)
    assert wait_for(api, "PARAM_VALUE", lambda m: m.param_index == 0, 3).param_id == PARAMS[0].name
    assert _value(_set_param(api, "MIS_TAKEOFF_ALT", float("nan"), REAL32)) == pytest.approx(2.5)
    # a C-cast integer client (1.0 for 1) is understood
    drain(api)
    api.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", 1.0, INT32)
    assert _value(wait_for(api, "PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN", 3)) == 1
    assert _value(_set_param(api, "SYS_FAILURE_EN", 0, INT32)) == 0


def test_failure_injection_gating_and_units(api):
    _set_param(api, "SYS_FAILURE_EN", 0, INT32)
    assert command(api, M.MAV_CMD_INJECT_FAILURE, 4, 4, 0).result == M.MAV_RESULT_DENIED
    _set_param(api, "SYS_FAILURE_EN", 1, INT32)
    assert command(api, M.MAV_CMD_INJECT_FAILURE, 3, 4, 0).result == M.MAV_RESULT_UNSUPPORTED  # baro
    assert command(api, M.MAV_CMD_INJECT_FAILURE, 4, 3, 0).result == M.MAV_RESULT_UNSUPPORTED  # garbage
    for unit in (0, 1, 2, 4, 5):  # gyro accel mag gps flow
        drain(api)
        assert command(api, M.MAV_CMD_INJECT_FAILURE, unit, 4, 0).result == M.MAV_RESULT_ACCEPTED
        assert wait_for(api, "STATUSTEXT", lambda m: m.text.startswith("ATTACK START"), 3) is not None
        assert command(api, M.MAV_CMD_INJECT_FAILURE, unit, 0, 0).result == M.MAV_RESULT_ACCEPTED
        assert wait_for(api, "STATUSTEXT", lambda m: m.text.startswith("ATTACK END"), 3) is not None
    _set_param(api, "SYS_FAILURE_EN", 0, INT32)


def test_attack_parameters_drive_the_sensors_and_truth_channel(sitl, api):
    gcs = sitl.connect("gcs")
    try:
        for name, v, kind in (("ATK_SENSOR", 0, INT32), ("ATK_PATTERN", 3, INT32), ("ATK_MAG", 4.0, REAL32),
                              ("ATK_STEP", 2.0, REAL32), ("ATK_PERIOD", 1.0, REAL32), ("ATK_DIR", 90.0, REAL32),
                              ("ATK_DUR", 5.0, REAL32)):
            assert _value(_set_param(api, name, v, kind)) == pytest.approx(v)
        drain(api)
        gps0 = wait_for(api, "GPS_RAW_INT", timeout=3)
        assert _value(_set_param(api, "ATK_ENABLE", 1, INT32)) == 1
        assert wait_for(api, "STATUSTEXT", lambda m: "ATTACK START gps stair" in m.text, 3) is not None
        drain(gcs)
        st = wait_for(gcs, "DEBUG_FLOAT_ARRAY", lambda m: decode_attack_array(m.data).active == ("gps",), 5)
        assert st is not None and st.name == "ATK_STATE"
        # 2 m stairs every 1 s up to 4 m, towards the east: the reported GPS moves east, the truth does not
        time.sleep(1.5)
        drain(api)
        drain(gcs)
        gps1 = wait_for(api, "GPS_RAW_INT", timeout=3)
        truth = wait_for(gcs, "HIL_STATE_QUATERNION", timeout=3)
        east = (gps1.lon - gps0.lon) / 1e7 * math.pi / 180 * 6371000 * math.cos(math.radians(47.397742))
        assert east > 3.0
        assert abs(truth.lon / 1e7 - 8.545594) < 2e-6
        # the attack ends after ATK_DUR and ATK_ENABLE falls back to 0
        end = wait_for(api, "PARAM_VALUE", lambda m: m.param_id == "ATK_ENABLE" and _value(m) == 0, 8)
        assert end is not None
        # an invalid combination is refused (accel has no stair pattern)
        _set_param(api, "ATK_SENSOR", 2, INT32)
        drain(api)
        api.mav.param_set_send(1, 1, b"ATK_ENABLE", struct.unpack("<f", struct.pack("<i", 1))[0], INT32)
        # the reason is longer than one STATUSTEXT: it comes in chunks sharing an id (MAVLink 2)
        chunks = []
        while (m := wait_for(api, "STATUSTEXT", lambda m: m.id != 0, 2)) is not None:
            chunks.append(m)
            if len(m.text) < 50:
                break
        assert _value(_param(api, "ATK_ENABLE")) == 0
        assert len(chunks) >= 2 and len({m.id for m in chunks}) == 1
        assert [m.chunk_seq for m in chunks] == list(range(len(chunks)))
        assert "not defined for accel" in "".join(m.text for m in chunks)
        _set_param(api, "ATK_SENSOR", 0, INT32)
    finally:
        gcs.close()


def test_small_protocols(api):
    drain(api)
    api.mav.mission_request_list_send(1, 1, 0)
    assert wait_for(api, "MISSION_COUNT", timeout=3).count == 0
    api.mav.timesync_send(0, 123456789)
    ts = wait_for(api, "TIMESYNC", lambda m: m.ts1 == 123456789, 3)
    assert ts.tc1 > 0
    api.mav.ping_send(42, 7, 0, 0)
    assert wait_for(api, "PING", lambda m: m.seq == 7 and m.target_system == 245, 3) is not None
    api.mav.file_transfer_protocol_send(0, 1, 1, [0, 0, 0, 4] + [0] * 247)
    ftp = wait_for(api, "FILE_TRANSFER_PROTOCOL", timeout=3)
    assert ftp.payload[3] == 129  # NAK


def test_malformed_and_random_bytes_do_not_crash(sitl, api):
    rng = random.Random(5)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(300)]
    good = api.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(api.mav)
    frames += [good[:-2] + b"\x00\x00", good[:10], b"\xfd" * 280, b"\xfe\x09" + bytes(20)]
    ids = [mid for mid in M.mavlink_map if mid < 65536]
    for _ in range(400):  # well-formed frames (valid CRC) with random payloads: fuzz every decoder and handler
        mid = rng.choice(ids + [76, 75, 23, 20, 21, 84, 82, 86, 11, 111, 4, 110, 43, 45, 44] * 10)
        cls = M.mavlink_map[mid]
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(1, cls.unpacker.size + 1)))
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 245, 190, mid & 0xFFFF, mid >> 16)
        crc = mavutil.x25crc(hdr[1:] + payload)
        crc.accumulate(struct.pack("B", cls.crc_extra))
        frames.append(hdr + payload + struct.pack("<H", crc.crc))
    for k, f in enumerate(frames):
        s.sendto(f, ("127.0.0.1", sitl.api_bind))
        if k % 50 == 49:
            time.sleep(0.02)  # stay under the SITL's socket buffer so the frames are really parsed
    s.close()
    time.sleep(0.5)
    assert sitl.proc.poll() is None
    assert command(api, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == 0
