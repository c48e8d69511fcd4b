"""In-process checks of the SITL's encodings: PX4 modes, parameters, geodesy, setpoints, the attack channel."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from armor_mav.observation import build_privileged
from simulator.attacks import AttackSchedule, ScenarioError, make_attack
from simulator.autopilot import Mode
from simulator.estimator import EstimatedState
from simulator.rotations import matrix_from_euler
from simulator.sitl import px4_modes
from simulator.sitl.attack_control import AttackAnnouncer, spec_from_params
from simulator.sitl.geo import GeoOrigin, parse_home
from simulator.sitl.params import BY_NAME, INT32, REAL32, ParamTable, decode_value, encode_value
from simulator.sitl.setpoints import SetpointError, attitude_target, position_target_local
from simulator.sitl.transport import parse_link
from simulator.sitl.truth import attack_array, decode_attack_array

NAN = float("nan")


def test_px4_custom_modes_match_the_reference_table():
    # values from PX4's px4_custom_mode.h
    assert px4_modes.custom_mode(Mode.HOLD) == 50593792
    assert px4_modes.custom_mode(Mode.TAKEOFF) == 33816576
    assert px4_modes.custom_mode(Mode.LAND) == 100925440
    assert px4_modes.custom_mode(Mode.RTL) == 84148224
    assert px4_modes.custom_mode(Mode.OFFBOARD) == 393216
    assert px4_modes.custom_mode(Mode.POSITION) == 196608
    assert px4_modes.base_mode(Mode.HOLD, False) == 29 and px4_modes.base_mode(Mode.HOLD, True) == 157
    for mode in Mode:
        assert px4_modes.mode_from_px4(*px4_modes.decode_custom_mode(px4_modes.custom_mode(mode))) == mode
    assert px4_modes.mode_from_px4(1, 0) is None  # MANUAL needs RC
    assert px4_modes.mode_from_px4(4, 0) is None  # AUTO without sub-mode = MISSION, not emulated


def test_int_params_are_bytewise_and_c_cast_is_understood():
    spec = BY_NAME["COM_OBL_RC_ACT"]
    raw = encode_value(spec, 4)
    assert raw == pytest.approx(5.6e-45, rel=0.01)
    assert decode_value(spec, raw, INT32) == 4
    assert decode_value(spec, 4.0, INT32) == 4  # C-cast
    assert decode_value(spec, 0.0, INT32) == 0
    real = BY_NAME["MIS_TAKEOFF_ALT"]
    assert decode_value(real, 5.0, REAL32) == 5.0
    assert decode_value(real, struct.unpack("<f", struct.pack("<i", 7))[0], INT32) == 7


def test_param_table_refuses_and_keeps_the_old_value():
    t = ParamTable()
    assert t.set("MIS_TAKEOFF_ALT", 5.0) is None and t["MIS_TAKEOFF_ALT"] == 5.0
    for bad in (1000.0, -1.0, NAN, math.inf):
        assert t.set("MIS_TAKEOFF_ALT", bad) is not None
        assert t["MIS_TAKEOFF_ALT"] == 5.0
    assert "read-only" in t.set("MAV_SYS_ID", 2)
    assert "integer" in t.set("ATK_SENSOR", 1.5)
    assert t.set("ATK_RATE", float(np.float32(0.01))) is None  # float32 image of the lower limit


def test_geo_round_trip_and_home_parsing():
    o = GeoOrigin(47.397742, 8.545594, 488.0)
    lat, lon, alt = o.to_global(100.0, -50.0, -20.0)
    assert alt == pytest.approx(508.0)
    n, e, d = o.to_local(lat, lon, alt)
    assert (n, e, d) == pytest.approx((100.0, -50.0, -20.0), abs=1e-6)
    assert parse_home("1.5,2.5,3") == GeoOrigin(1.5, 2.5, 3.0)
    for bad in ("1,2", "a,b,c", "95,0,0", "0,200,0", "0,0,nan"):
        with pytest.raises(ValueError):
            parse_home(bad)


def test_link_parsing():
    s = parse_link("14580:14540", "api")
    assert (s.bind_port, s.remote_port, s.profile, s.truth) == (14580, 14540, "onboard", False)
    assert parse_link("1:2:normal", "x").truth
    for bad in ("14580", "a:b", "0:1", "1:2:fast", "1:2:3:4"):
        with pytest.raises(ValueError):
            parse_link(bad, "x")


def _sp(mask, frame=1, **kw):
    f = dict(x=NAN, y=NAN, z=NAN, vx=NAN, vy=NAN, vz=NAN, afx=NAN, afy=NAN, afz=NAN, yaw=NAN, yaw_rate=NAN)
    f.update(kw)
    return SimpleNamespace(type_mask=mask, coordinate_frame=frame, **f)


def test_setpoint_masks_as_mavsdk_sends_them():
    est = EstimatedState(rot=matrix_from_euler(0, 0, math.pi / 2), euler=(0.0, 0.0, math.pi / 2))
    t = position_target_local(_sp(0x09F8, x=1, y=2, z=-3, yaw=0.5), est)  # set_position_ned
    assert list(t.pos) == [1, 2, -3] and t.vel is None and t.acc is None and t.yaw == 0.5 and t.yaw_rate is None
    t = position_target_local(_sp(0x09C7, vx=1, vy=0, vz=0, yaw=0.0), est)  # set_velocity_ned
    assert t.pos is None and list(t.vel) == [1, 0, 0]
    t = position_target_local(_sp(0x0C3F, afx=0.5, afy=0, afz=0), est)  # set_acceleration_ned
    assert list(t.acc) == [0.5, 0, 0] and t.yaw is None
    t = position_target_local(_sp(0x05C7, frame=8, vx=2, vy=0, vz=0, yaw_rate=0.1), est)  # set_velocity_body
    assert t.vel == pytest.approx([0, 2, 0], abs=1e-9) and t.yaw_rate == 0.1 and t.yaw is None
    with pytest.raises(SetpointError, match="frame 3"):
        position_target_local(_sp(0x09F8, frame=3, x=1, y=2, z=3), est)
    with pytest.raises(SetpointError, match="force"):
        position_target_local(_sp(0x0C3F | 0x200, afx=1, afy=0, afz=0), est)
    with pytest.raises(SetpointError, match="invalid"):
        position_target_local(_sp(0x0FFF), est)


def test_attitude_target_modes():
    half = math.radians(10) / 2
    m = SimpleNamespace(type_mask=7, q=[math.cos(half), 0, 0, math.sin(half)], thrust=0.6,
                        body_roll_rate=0, body_pitch_rate=0, body_yaw_rate=0)
    t = attitude_target(m, 0.5)
    assert t.euler[2] == pytest.approx(math.radians(10)) and t.thrust == 0.6 and t.rates is None
    m = SimpleNamespace(type_mask=128, q=[1, 0, 0, 0], thrust=0.4, body_roll_rate=0.1, body_pitch_rate=0.2,
                        body_yaw_rate=0.3)
    t = attitude_target(m, 0.5)
    assert t.rates == (0.1, 0.2, 0.3) and t.euler is None
    with pytest.raises(SetpointError):
        attitude_target(SimpleNamespace(type_mask=7, q=[0, 0, 0, 0], thrust=0.5), 0.5)
    with pytest.raises(SetpointError):
        attitude_target(SimpleNamespace(type_mask=7, q=[1, 0, 0, 0], thrust=1.5), 0.5)


def test_attack_channel_gives_the_same_privileged_vector():
    sched = AttackSchedule([make_attack("gps", magnitude=5.0, rate=1.0, start=0.0, duration=10.0),
                            make_attack("gyro", magnitude=20.0, axis="pitch", frequency=1.0, start=1.0)])
    st = sched.evaluate(2.3)
    decoded = decode_attack_array(np.float32(attack_array(st)).tolist())
    assert decoded.active == ("gps", "gyro")
    assert np.allclose(build_privileged(decoded), build_privileged(st), atol=1e-5)
    assert not build_privileged(decode_attack_array(attack_array(sched.evaluate(50.0)))).any()


def test_attack_parameters_build_valid_specs_or_refuse():
    v = ParamTable().values
    spec = spec_from_params(v, start=3.0)
    assert (spec.sensor, spec.pattern, spec.magnitude, spec.start) == ("gps", "drift", 5.0, 3.0)
    v.update(ATK_SENSOR=1, ATK_AXIS=2, ATK_MAG=30.0)
    spec = spec_from_params(v, start=0.0)
    assert (spec.sensor, spec.pattern, spec.axis) == ("gyro", "oscillatory", "yaw")
    v.update(ATK_SENSOR=2, ATK_MAG=30.0)  # accel: 30 m/s^2 is outside the paper's range
    with pytest.raises(ScenarioError):
        spec_from_params(v, start=0.0)
    v.update(ATK_SENSOR=1, ATK_PATTERN=1)  # gyro has no drift pattern
    with pytest.raises(ScenarioError):
        spec_from_params(v, start=0.0)


def test_announcer_reports_each_start_and_end_once():
    sched = AttackSchedule([make_attack("gps", magnitude=5.0, start=1.0, duration=2.0)])
    a = AttackAnnouncer()
    assert a.update(sched, 0.5) == []
    assert [k for k, _ in a.update(sched, 1.5)] == ["start"]
    assert a.update(sched, 2.0) == []
    assert [k for k, _ in a.update(sched, 3.5)] == ["end"]
    sched.add(make_attack("mag", magnitude=20.0, start=4.0))
    a.update(sched, 4.5)
    sched.stop("mag", 5.0)
    assert [(k, s.sensor) for k, s in a.update(sched, 5.0)] == [("end", "mag")]


def test_fast_framing_is_byte_identical_to_pymavlink():
    from pymavlink.dialects.v20 import common as mavlink

    from simulator.sitl.transport import frame_crc, pack_template

    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 3.0, 0.0, 0.0, 0.0),
            mavlink.MAVLink_statustext_message(6, b"ATTACK START gps", 0, 0),
            mavlink.MAVLink_debug_float_array_message(5, b"ATK_STATE", 1, [1.0] + [0.0] * 57),
            mavlink.MAVLink_heartbeat_message(2, 12, 29, 50593792, 3, 3)]
    for seq, m in enumerate(msgs, start=7):
        ref.seq = seq
        want = m.pack(ref)
        frame = bytearray(pack_template(m))
        frame[4] = seq
        crc = frame_crc(frame, m.crc_extra)
        frame[-2:] = bytes((crc & 0xFF, crc >> 8))
        assert bytes(frame) == want
        assert ref.decode(bytearray(frame)).get_type() == m.get_type()


def test_failure_units_are_px4s_numbers():
    from simulator.sitl.attack_control import FAILURE_UNITS, failure_supported

    assert FAILURE_UNITS == {0: "gyro", 1: "accel", 2: "mag", 4: "gps", 5: "flow"}  # MAVLink FAILURE_UNIT values
    assert failure_supported(4, 4) and failure_supported(0, 0) and failure_supported(5, 1)
    assert not failure_supported(3, 4)  # baro
    assert not failure_supported(4, 3)  # GARBAGE


def test_attack_control_keeps_seeds_and_atk_enable_in_step():
    from simulator.sitl.attack_control import AttackControl

    clock = {"t": 2.0}
    sim = SimpleNamespace(schedule=AttackSchedule(), attack_time=lambda: clock["t"])
    params = ParamTable()
    ctl = AttackControl(sim, params, seed=3)
    assert ctl.seed == 3001
    spec = ctl.inject_failure(4, 4)  # GPS, WRONG
    assert (spec.sensor, spec.pattern, spec.start) == ("gps", "drift", 2.0) and ctl.seed == 3002
    assert [(e.kind, e.text) for e in ctl.events()] == [("start", "ATTACK START gps drift 10 m 60s")]
    assert ctl.inject_failure(4, 0) is None  # OK ends it
    assert [(e.kind, e.ended_param_attack) for e in ctl.events()] == [("end", False)]
    params.set("ATK_SENSOR", 3)
    params.set("ATK_MAG", 20.0)
    params.set("ATK_DUR", 1.0)
    params.set("ATK_ENABLE", 1)
    assert ctl.set_enable(1) is None and ctl.param_attack.sensor == "mag" and ctl.seed == 3003
    assert [e.kind for e in ctl.events()] == ["start"]
    clock["t"] = 3.5  # the one-second attack is over
    events = ctl.events()
    assert [(e.kind, e.ended_param_attack) for e in events] == [("end", True)]
    assert events[0].text == "ATTACK END mag random"
    assert params["ATK_ENABLE"] == 0 and ctl.param_attack is None
    params.set("ATK_MAG", 1000.0)
    assert "refused" in ctl.set_enable(1) and ctl.param_attack is None


def test_message_builders_cover_every_message_and_only_read_the_state():
    from simulator.sitl import SitlConfig
    from simulator.sitl.messages import BUILT, MESSAGE_NAMES, MessageBuilders
    from simulator.sitl.state import build_state

    state = build_state(SitlConfig(seed=2))
    try:
        builders = MessageBuilders(state)
        assert set(builders.builders) == set(BUILT) == set(MESSAGE_NAMES.values())
        before = (state.sim.steps, dict(state.params.values), state.armed_time, state.attacks.seed)
        for name in BUILT:
            msg = builders.builders[name]()
            assert msg.get_type() == name and MESSAGE_NAMES[msg.get_msgId()] == name
        assert (state.sim.steps, dict(state.params.values), state.armed_time, state.attacks.seed) == before
    finally:
        state.sim.close()
