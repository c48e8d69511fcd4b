"""E_t, the sensor evidence: its layout, its decoders, and the env and the daemon building the same vector."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from armor_mav import evidence as ev
from armor_mav import observation as oc
from armor_mav.daemon.vehicle_state import VehicleState
from simulator.attacks import load_scenario
from simulator.autopilot import Mode, PositionTarget
from simulator.rotations import euler_from_matrix
from simulator.sitl.config import SitlConfig
from simulator.sitl.messages import MessageBuilders
from simulator.sitl.state import build_state

# What the messages' encodings allow: lat/lon 1e-7 deg (1.1 cm), GPS speed 1 cm/s and course 0.01 deg,
# origin altitude 1 mm; float32 elsewhere. Heading: the daemon de-tilts the field with the estimated
# attitude where the SITL tilted it with the true one.
TOL = {"gps_n": 0.02, "gps_e": 0.02, "gps_d": 0.002, "gps_vn": 0.02, "gps_ve": 0.02, "baro_d": 0.002}
F32 = 1e-4  # relative, for the float32 fields
SLOW = 0.2  # m/s: the SITL reports no GPS course (cog unknown) at or below this ground speed


def test_layout_is_blocks_of_values_age_valid():
    assert len(oc.EVIDENCE_FIELDS) == oc.EVIDENCE_DIM == oc.EVIDENCE_BLOCKS["ekf"].stop
    for s in oc.EVIDENCE_SOURCES:
        block = oc.EVIDENCE_FIELDS[oc.EVIDENCE_BLOCKS[s]]
        assert block == (*oc.EVIDENCE_VALUES[s], f"{s}_age", f"{s}_valid")


def test_missing_stale_and_non_finite_sources_are_not_valid():
    e = oc.build_evidence(imu=((0, 0, -9.8, 0, 0, 0), 0.01), gps=((1, 2, 3, 4, 5), 5.0),
                          flow=((math.nan, 0.0, 3.0, 1.0), 0.0))
    v = oc.EVIDENCE_VALID
    assert e[v["imu"]] == 1.0 and e[oc.evidence_index("acc_z")] == pytest.approx(-9.8)
    assert e[v["gps"]] == 0.0 and e[oc.evidence_index("gps_e")] == 2.0  # stale: values kept, not valid
    assert e[v["flow"]] == 0.0 and np.all(np.isfinite(e))  # NaN: zero, not valid
    assert e[v["mag"]] == 0.0 and not np.any(e[oc.EVIDENCE_BLOCKS["mag"]])  # absent: all zero
    with pytest.raises(ValueError, match="takes 1 values"):
        oc.build_evidence(mag=((1.0, 2.0), 0.0))
    with pytest.raises(ValueError, match="unknown evidence source"):
        oc.build_evidence(sonar=((1.0,), 0.0))


def test_decoders():
    assert ev.flow_body_velocity(-0.02, 0.04, 100_000, 5.0) == pytest.approx((2.0, 1.0))
    vn, ve = ev.gps_velocity_ned(500, 9000)
    assert vn == pytest.approx(0.0, abs=1e-9) and ve == pytest.approx(5.0)
    assert ev.gps_velocity_ned(10, ev.COURSE_UNKNOWN) == (0.0, 0.0)
    assert ev.ekf_values(0.1, 1.2, 0.3, 0.0, mavlink.ESTIMATOR_GPS_GLITCH)[-1] == 1.0


def _sitl(injection: str, scenario: str | None):
    st = build_state(SitlConfig(seed=7, injection=injection, scenario=scenario))
    sim = st.sim
    sim.reset(7, airborne_alt=6.0, schedule=load_scenario(scenario) if scenario else None)
    sim.autopilot.set_mode(Mode.OFFBOARD, sim.estimate)
    sim.autopilot.set_target(PositionTarget(pos=np.array([12.0, -6.0, -8.0])))
    return st, sim


def _tilt_error(sim) -> float:
    """Largest of the estimate's roll and pitch errors (rad)."""
    true = euler_from_matrix(sim.truth.rot)
    return max(abs(sim.estimate.euler[i] - true[i]) for i in (0, 1))


def _daemon_evidence(st, names) -> np.ndarray:
    """E_t as the daemon builds it from the SITL's messages, packed and parsed as on the wire."""
    b = MessageBuilders(st)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    vs = VehicleState(sysid=1, kind="px4")
    for name in ("GPS_GLOBAL_ORIGIN", "ATTITUDE", *names):
        msg = mav.parse_char(b.builders[name]().pack(mav))
        assert vs.update(msg), name
    return vs.evidence(st.sim.steps * st.sim.dt)


SCENARIO = """
[[attack]]
sensor = "gps"
pattern = "drift"
magnitude = 8.0
start = 1.0
duration = 20.0
direction = [0.6, 0.8, 0.0]
rate = 1.0
"""


@pytest.mark.parametrize("injection", ["estimator", "observation"])
def test_env_and_daemon_build_the_same_evidence(tmp_path, injection):
    scen = tmp_path / "gps.toml"
    scen.write_text(SCENARIO)
    st, sim = _sitl(injection, str(scen))
    names = ("OPTICAL_FLOW_RAD", "HIGHRES_IMU", "GPS_RAW_INT", "ALTITUDE", "ESTIMATOR_STATUS")
    spoofed = False
    for k in range(150):  # 5 s, the spoof drifting from 1 s on
        sim.step(8)
        if k % 10:
            continue
        env_e = ev.evidence_from_simulation(sim)
        dae_e = _daemon_evidence(st, names)
        for s in ("flow", "imu", "mag", "gps", "baro", "ekf"):
            assert dae_e[oc.EVIDENCE_VALID[s]] == env_e[oc.EVIDENCE_VALID[s]] == 1.0, s
            for f in oc.EVIDENCE_VALUES[s]:
                i = oc.evidence_index(f)
                tol = TOL.get(f, F32 * max(1.0, abs(float(env_e[i]))))
                if f == "mag_heading":  # de-tilted with the estimated attitude: its tilt error, x |B_down / B_north|
                    tol = 0.01 + 3.0 * _tilt_error(sim)
                if f in ("gps_vn", "gps_ve") and math.hypot(*env_e[oc.evidence_index("gps_vn"):][:2]) <= SLOW:
                    tol = SLOW  # below this ground speed GPS_RAW_INT carries no course
                assert abs(float(dae_e[i]) - float(env_e[i])) <= tol, (k, f, dae_e[i], env_e[i])
        gps = env_e[oc.EVIDENCE_BLOCKS["gps"]][:2]
        spoofed |= float(np.linalg.norm(gps - sim.truth.pos[:2])) > 2.0
    assert spoofed  # the GPS block carries the spoofed fix, in both builders


JUMP = """
[[attack]]
sensor = "gps"
pattern = "stair"
magnitude = 16.0
start = 0.5
duration = 20.0
direction = [1.0, 0.0, 0.0]
step = 8.0
period = 10.0
"""


def test_a_jump_past_the_gate_is_a_glitch_on_both_sides(tmp_path):
    scen = tmp_path / "jump.toml"
    scen.write_text(JUMP)
    st, sim = _sitl("estimator", str(scen))
    glitch, ratio = oc.evidence_index("ekf_gps_glitch"), oc.evidence_index("ekf_pos_horiz_ratio")
    seen = []
    for _ in range(45):  # 1.5 s: the 8 m step at 0.5 s is rejected by the 5 m gate
        sim.step(8)
        env_e = ev.evidence_from_simulation(sim)
        dae_e = _daemon_evidence(st, ("ESTIMATOR_STATUS",))
        assert dae_e[glitch] == env_e[glitch] and dae_e[ratio] == pytest.approx(env_e[ratio], rel=1e-6)
        seen.append(env_e[glitch])
    assert seen[0] == 0.0 and seen[-1] == 1.0 and env_e[ratio] > 1.0


def test_no_flow_sensor_leaves_its_mask_at_zero():
    st, sim = _sitl("estimator", None)
    sim.step(8)
    e = _daemon_evidence(st, ("HIGHRES_IMU", "GPS_RAW_INT", "ALTITUDE"))
    assert e[oc.EVIDENCE_VALID["flow"]] == 0.0 and e[oc.EVIDENCE_VALID["gps"]] == 1.0


def test_ardupilot_messages_and_stamps_on_another_clock():
    from pymavlink.dialects.v20 import ardupilotmega as apm

    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    vs = VehicleState(sysid=1, kind="ardupilot")
    wire = [mav.gps_global_origin_encode(473977420, 85455940, 488000),
            mav.attitude_encode(10_000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0),
            mav.scaled_imu_encode(10_000, 0, 0, -1000, 10, 0, 0, 210, 0, 430),  # level, at rest, heading 0
            mav.ekf_status_report_encode(apm.EKF_GPS_GLITCHING, 0.1, 1.4, 0.2, 0.3, 0.0),
            # ArduPilot stamps GPS_RAW_INT with UNIX time: the age comes from the arrival instead
            mav.gps_raw_int_encode(1_765_000_000_000_000, mavlink.GPS_FIX_TYPE_3D_FIX, 473977420, 85455940,
                                   493000, 70, 90, 100, 9000, 12)]
    for m in wire:
        assert vs.update(mav.parse_char(m.pack(mav)))
    e = vs.evidence(10.02)
    assert e[oc.evidence_index("acc_z")] == pytest.approx(-9.80665) and e[oc.EVIDENCE_AGE["imu"]] == pytest.approx(0.02)
    assert e[oc.evidence_index("mag_heading")] == pytest.approx(0.0, abs=1e-6)
    assert e[oc.evidence_index("ekf_pos_horiz_ratio")] == pytest.approx(1.4) and e[oc.evidence_index("ekf_gps_glitch")]
    assert e[oc.EVIDENCE_VALID["gps"]] == 1.0 and e[oc.EVIDENCE_AGE["gps"]] < 0.5
    assert e[oc.evidence_index("gps_d")] == pytest.approx(-5.0) and e[oc.evidence_index("gps_ve")] == pytest.approx(1.0)
    assert e[oc.EVIDENCE_VALID["flow"]] == 0.0 and e[oc.EVIDENCE_VALID["baro"]] == 0.0  # not sent: absent


def test_a_check_that_does_not_run_leaves_the_ekf_block_valid():
    """PX4 sends NaN for the height-above-ground test ratio without a range finder."""
    from armor_mav.evidence import ekf_values

    vals = ekf_values(0.3, 0.5, 0.2, float("nan"), 0)
    assert vals == (0.3, 0.5, 0.2, 0.0, 0.0)
    assert ekf_values(float("inf"), 0.5, 0.2, 0.1, 0)[0] == float("inf")  # not finite stays not finite


def test_ardupilot_optical_flow_decodes_to_the_envs_flow_velocity():
    """The ArduPilot dialect streams OPTICAL_FLOW as ArduPilot does (compensated flow in rad/s, the EKF's height
    above ground) and has no OPTICAL_FLOW_RAD; the daemon's decode of it gives the env's body flow velocity, to the
    range finder's noise and the tilt (ArduPilot's ground distance is a height, not the measured range)."""
    from pymavlink.dialects.v20 import ardupilotmega as apm

    from simulator.sitl.ardupilot_messages import NAMES, ArduPilotMessages

    st, sim = _sitl("estimator", None)
    b = ArduPilotMessages(st)
    assert "OPTICAL_FLOW_RAD" not in b.builders and mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD not in NAMES
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    vs = VehicleState(sysid=1, kind="ardupilot")
    checked = 0
    for k in range(150):
        sim.step(8)
        if k % 10 or sim.readings.flow_quality == 0.0:
            continue
        for name in ("ATTITUDE", "OPTICAL_FLOW"):
            assert vs.update(mav.parse_char(b.builders[name]().pack(mav))), name
        dae_e, env_e = vs.evidence(sim.steps * sim.dt), ev.evidence_from_simulation(sim)
        assert dae_e[oc.EVIDENCE_VALID["flow"]] == 1.0
        for f in ("flow_vx", "flow_vy"):
            i = oc.evidence_index(f)
            assert abs(float(dae_e[i]) - float(env_e[i])) <= 0.05 + 0.1 * abs(float(env_e[i])), (k, f)
        checked += 1
    assert checked >= 10
