"""The realistic sensor error model (simulator/sensors.py): wandering GPS, IMU biases, flow errors, dropouts."""

import numpy as np

from armor_mav import observation as oc
from armor_mav.evidence import evidence_features
from simulator.sensors import SensorConfig, SensorSuite

HZ = 240.0
IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def fly_straight(seed: int, seconds: float, cfg: SensorConfig | None = None, vel=(2.0, 0.0, 0.0), alt=5.0):
    """Sample a vehicle flying level at ``vel`` and ``alt``; returns the GPS errors, gyro and accel readings
    and flow samples (velocity, quality, range) over time."""
    s = SensorSuite(HZ, seed, cfg)
    gps, gyro, accel, flow = [], [], [], []
    for k in range(int(seconds * HZ)):
        t = k / HZ
        pos = (vel[0] * t, vel[1] * t, -alt)
        r = s.sample(pos, vel, (0.0, 0.0, 0.0), IDENTITY, (0.0, 0.0, 0.0), False)
        gyro.append(r.gyro)
        accel.append(r.accel)
        if r.new_gps:
            gps.append(np.subtract(r.gps_pos, pos))
        if r.new_flow:
            flow.append((*r.flow_vel, r.flow_quality, r.flow_range))
    return np.array(gps), np.array(gyro), np.array(accel), np.array(flow)


def test_gps_error_wanders_about_a_metre_and_is_not_white():
    gps, _, _, _ = fly_straight(seed=1, seconds=600.0)
    err = gps[:, :2]
    assert 0.4 < float(np.std(err)) < 1.6  # about a metre (SensorConfig.gps_wander_std)
    x = err[:, 0] - err[:, 0].mean()
    lag = 10  # one second of 10 Hz fixes
    corr = float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))
    assert corr > 0.8  # a second apart the error is nearly the same: it wanders, it is not white noise
    white, _, _, _ = fly_straight(seed=1, seconds=60.0, cfg=SensorConfig.white())
    w = white[:, 0] - white[:, 0].mean()
    assert abs(float(np.dot(w[:-lag], w[lag:]) / np.dot(w, w))) < 0.2  # the old model: white


def test_imu_turn_on_bias_is_constant_in_a_flight_and_differs_between_flights():
    biases = []
    for seed in (1, 2):
        _, gyro, accel, _ = fly_straight(seed=seed, seconds=10.0)
        first, second = gyro[: len(gyro) // 2].mean(0), gyro[len(gyro) // 2:].mean(0)
        assert np.allclose(first, second, atol=1e-3)  # the in-run bias wanders only slowly
        biases.append(np.concatenate([gyro.mean(0), accel.mean(0) - (0.0, 0.0, -9.81)]))
    assert np.abs(biases[0] - biases[1]).max() > 0.01
    _, gyro, _, _ = fly_straight(seed=1, seconds=10.0, cfg=SensorConfig.white())
    assert np.abs(gyro.mean(0)).max() < 1e-3  # no bias in the white-noise model


def test_flow_has_a_per_flight_scale_error_and_quality_drops():
    _, _, _, flow = fly_straight(seed=4, seconds=120.0)
    good = flow[flow[:, 2] > 0]
    dropped = flow[flow[:, 2] == 0]
    assert len(dropped) > 0 and np.all(dropped[:, :2] == 0.0)  # a drop reports no flow, quality 0
    scale = float(good[:, 0].mean()) / 2.0
    assert 0.85 < scale < 1.15 and abs(scale - 1.0) > 1e-3  # a few percent off, not exact
    assert abs(float(good[:, 3].mean()) - 5.0) < 0.05  # the range finder sees the height
    cfg = SensorConfig(flow_dropouts_per_s=0.0)
    _, _, _, flow = fly_straight(seed=4, seconds=60.0, cfg=cfg)
    assert np.all(flow[:, 2] == 1.0)


def test_flow_quality_zero_makes_the_flow_evidence_invalid():
    ok = oc.build_evidence(flow=((1.0, 0.0, 5.0, 1.0), 0.0))
    dropped = oc.build_evidence(flow=((0.0, 0.0, 5.0, 0.0), 0.0))
    assert ok[oc.EVIDENCE_VALID["flow"]] == 1.0 and dropped[oc.EVIDENCE_VALID["flow"]] == 0.0
    obs = np.zeros(oc.OBS_DIM, np.float32)
    obs[oc.OBS_VEL] = (2.0, 0.0, 0.0)
    assert evidence_features(obs, dropped)[2] == 0.0  # the student is told the flow is missing
    f = evidence_features(obs, ok)
    assert f[2] == 1.0 and abs(f[0] - 1.0) < 1e-6  # estimate 2 m/s north, flow 1 m/s: residual 1 m/s
