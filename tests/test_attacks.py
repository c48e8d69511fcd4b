"""Every attack family injects the specified shape, inside the paper's ranges."""

import math

import numpy as np
import pytest
from conftest import fly_sim_offboard

from armor_mav import observation
from simulator import Simulation
from simulator.attacks import (
    FAMILIES,
    MAGNITUDE_RANGE,
    MAGNITUDE_UNIT,
    MAX_DURATION,
    PATTERNS,
    SENSORS,
    AttackSchedule,
    ScenarioError,
    load_scenario,
    make_attack,
    sample_attack,
)


def test_the_simulator_and_the_observation_contract_list_the_same_sensors_in_the_same_order():
    """The simulator may not import armor_mav, so each keeps its list; the attack mask of X_t and the
    SITL's attack channel are laid out in this order on both sides."""
    assert SENSORS == observation.SENSORS == ("gps", "gyro", "accel", "mag", "flow")
    assert set(MAGNITUDE_RANGE) == set(MAGNITUDE_UNIT) == set(MAX_DURATION) == set(PATTERNS) == set(SENSORS)
    assert sorted((s, p) for s, ps in PATTERNS.items() for p in ps) == sorted(FAMILIES.values())


def test_gps_drift_ramps_then_holds_and_stops():
    s = make_attack("gps", magnitude=10.0, direction=(0, 2, 0), rate=2.0, start=5.0, duration=20.0)
    sch = AttackSchedule([s])
    assert not sch.evaluate(4.99).active
    assert np.allclose(sch.evaluate(7.0).gps_pos, [0, 4.0, 0])  # 2 m/s x 2 s along the unit direction
    assert np.allclose(sch.evaluate(7.0).gps_vel, [0, 2.0, 0])  # spoofed velocity is consistent
    assert np.allclose(sch.evaluate(20.0).gps_pos, [0, 10.0, 0])  # capped at the magnitude
    assert np.allclose(sch.evaluate(20.0).gps_vel, 0)
    assert not sch.evaluate(25.0).active


def test_gps_stealthy_ramp_and_stair():
    ramp = AttackSchedule([make_attack("gps-ramp", magnitude=5.0, rate=0.1, start=0.0, duration=60.0)])
    assert math.isclose(ramp.evaluate(30.0).gps_pos[0], 3.0, rel_tol=1e-9)
    assert math.isclose(ramp.evaluate(59.0).gps_pos[0], 5.0)
    stair = AttackSchedule([make_attack("gps-stair", magnitude=4.0, step=1.0, period=2.0, start=0.0,
                                        duration=60.0)])
    vals = [stair.evaluate(t).gps_pos[0] for t in (0.1, 1.9, 2.1, 4.1, 6.1, 30.0)]
    assert vals == [1.0, 1.0, 2.0, 3.0, 4.0, 4.0]


@pytest.mark.parametrize("sensor,axis,field", [("gyro", "pitch", "gyro_att"), ("accel", "z", "accel")])
def test_oscillatory_attacks_are_sinusoids_of_the_set_amplitude(sensor, axis, field):
    mag = 30.0 if sensor == "gyro" else 0.8
    s = make_attack(sensor, magnitude=mag, axis=axis, frequency=0.5, start=2.0, duration=20.0)
    sch = AttackSchedule([s])
    i = ("roll", "pitch", "yaw").index(axis) if sensor == "gyro" else ("x", "y", "z").index(axis)
    amp = math.radians(mag) if sensor == "gyro" else mag
    vals = np.array([getattr(sch.evaluate(t), field)[i] for t in np.arange(2.0, 22.0, 0.01)])
    assert math.isclose(vals.max(), amp, rel_tol=1e-3) and math.isclose(vals.min(), -amp, rel_tol=1e-3)
    expected = amp * np.sin(2 * math.pi * 0.5 * (np.arange(2.0, 22.0, 0.01) - 2.0))
    assert np.allclose(vals, expected, atol=1e-9)
    others = [getattr(sch.evaluate(3.3), field)[j] for j in range(3) if j != i]
    assert others == [0.0, 0.0]
    if sensor == "gyro":  # the rate channel carries the derivative
        assert math.isclose(sch.evaluate(2.0).gyro_rate[i], amp * 2 * math.pi * 0.5)


@pytest.mark.parametrize("family,field,unit", [("mag", "mag", math.pi / 180), ("flow", "flow", 1.0)])
def test_random_attacks_are_piecewise_constant_and_bounded(family, field, unit):
    mag = 60.0 if family == "mag" else 0.4
    s = make_attack(family, magnitude=mag, hold=0.5, start=1.0, duration=20.0, seed=11)
    sch = AttackSchedule([s])
    vals = np.array([np.atleast_1d(getattr(sch.evaluate(t), field))[0] for t in np.arange(1.0, 21.0, 0.05)])
    assert np.all(np.abs(vals) <= mag * unit + 1e-12)
    assert len(np.unique(np.round(vals, 12))) > 10  # it really is random
    per_hold = vals.reshape(-1, 10)  # 10 samples per 0.5 s hold
    assert np.allclose(per_hold, per_hold[:, :1])  # constant within each hold
    again = AttackSchedule([s])
    assert np.array_equal(vals, [np.atleast_1d(getattr(again.evaluate(t), field))[0]
                                 for t in np.arange(1.0, 21.0, 0.05)])


def test_two_attacks_together():
    sch = AttackSchedule([make_attack("gps", magnitude=5.0, rate=1.0, start=0.0, duration=30.0),
                          make_attack("accel", magnitude=1.0, axis="x", frequency=1.0, start=0.0, duration=30.0)])
    st = sch.evaluate(0.25)
    assert st.active == ("gps", "accel")
    assert st.gps_pos[0] > 0 and math.isclose(st.accel[0], 1.0)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_sampled_attacks_stay_in_the_paper_ranges(family):
    rng = np.random.default_rng(0)
    for _ in range(50):
        s = sample_attack(family, rng)
        lo, hi = MAGNITUDE_RANGE[s.sensor]
        assert lo <= s.magnitude <= hi
        assert 0 < s.duration <= MAX_DURATION[s.sensor]


@pytest.mark.parametrize("family", ["gps", "gyro", "accel", "mag", "flow"])
def test_attacks_reach_the_sensor_readings_not_the_truth(family):
    """The reading the estimator fuses differs from the clean reading by the scheduled bias."""
    params = {"gps": dict(magnitude=5.0, rate=5.0), "gyro": dict(magnitude=30.0, axis="yaw"),
              "accel": dict(magnitude=1.0, axis="x"), "mag": dict(magnitude=45.0, seed=2),
              "flow": dict(magnitude=0.5, seed=2)}[family]
    spec = make_attack(family, start=0.5, duration=10.0, **params)
    clean = Simulation("x500", seed=9)
    clean.reset(airborne_alt=5.0)
    atk = Simulation("x500", seed=9, injection="observation")
    atk.reset(airborne_alt=5.0, schedule=AttackSchedule([spec]))
    fly_sim_offboard(clean, 3.0)
    fly_sim_offboard(atk, 3.0)
    assert np.allclose(clean.truth.pos, atk.truth.pos, atol=1e-9)  # observation mode: truth untouched
    st = atk.attack_state
    r, c = atk.readings, clean.readings
    if family == "gps":
        assert np.allclose(r.gps_pos - c.gps_pos, st.gps_pos) and np.linalg.norm(st.gps_pos) == pytest.approx(5.0)
    elif family == "gyro":
        assert np.allclose(r.attitude_offset, st.gyro_att) and abs(st.gyro_att[2]) > 0
    elif family == "accel":
        assert np.allclose(r.accel - c.accel, st.accel)
    elif family == "mag":
        assert r.mag_heading - c.mag_heading == pytest.approx(st.mag) and st.mag != 0
    else:
        assert np.allclose(r.flow_vel - c.flow_vel, st.flow)
    clean.close()
    atk.close()


def _write(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_scenario_file_schedules_attacks(tmp_path):
    p = _write(tmp_path, """
reference = "arming"
[[attack]]
family = "gps"
magnitude = 12.0
direction = [0.0, 1.0, 0.0]
rate = 1.0
start = 3.0
duration = 20.0
[[attack]]
sensor = "gyro"
pattern = "oscillatory"
magnitude = 10.0
axis = "pitch"
frequency = 0.2
start = 30.0
duration = 10.0
""")
    sch = load_scenario(p)
    assert sch.reference == "arming" and len(sch.specs) == 2
    assert sch.evaluate(10.0).active == ("gps",) and sch.evaluate(35.0).active == ("gyro",)


@pytest.mark.parametrize("text,needle", [
    ("[[attack]]\nfamily = 'gps'\nmagnitude = 50.0\n", "outside [1, 20] m"),
    ("[[attack]]\nfamily = 'gyro'\nmagnitude = 10.0\nduration = 120.0\n", "duration 120"),
    ("[[attack]]\nfamily = 'lidar'\nmagnitude = 1.0\n", "unknown attack family"),
    ("[[attack]]\nfamily = 'gyro'\nmagnitude = 10.0\naxis = 'sideways'\n", "axis"),
    ("[[attack]]\nfamily = 'gps'\nmagnitude = 5.0\ncolour = 'red'\n", "unknown key"),
    ("[[attack]]\nfamily = 'gps'\nmagnitude = 'big'\n", "finite number"),
    ("[[attack]]\nfamily = 'gps'\nmagnitude = 5.0\ndirection = [0, 0, 0]\n", "zero vector"),
    ("reference = 'lunch'\n[[attack]]\nfamily = 'gps'\nmagnitude = 5.0\n", "time reference"),
    ("[[attack]\nfamily = ", "not valid TOML"),
    ("name = 'empty'\n", "at least one"),
])
def test_bad_scenario_files_are_refused_clearly(tmp_path, text, needle):
    with pytest.raises(ScenarioError) as e:
        load_scenario(_write(tmp_path, text))
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_missing_scenario_file():
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario("/nonexistent/scenario.toml")
