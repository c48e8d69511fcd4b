"""armor-mav import of the shared real PX4 ULogs (skipped where ../shared/data/ulog or pyulog is absent), the
replay of an imported flight (false alerts on a clean flight) and the offline GPS-drift overlay."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from armor_mav import replay
from armor_mav.cli import main
from armor_mav.log_import.overlay import ekf_follow
from armor_mav.observation import EVIDENCE_VALID, OBS_POS, evidence_index

REPO = Path(__file__).resolve().parents[1]
ULOG_DIR = Path(os.environ.get("ARMOR_ULOG_DIR", REPO.parent / "shared" / "data" / "ulog"))
LOGS = ("px4-sitl-events.ulg", "px4-sitl-groundtruth.ulg", "px4-cubeorange-v1.11-flight.ulg")
pyulog = pytest.importorskip("pyulog")


def _ulog(name: str) -> Path:
    path = ULOG_DIR / name
    if not path.is_file():
        pytest.skip(f"{path} absent (set ARMOR_ULOG_DIR)")
    return path


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> dict[str, Path]:
    """Each shared ULog imported once, via the CLI."""
    out_dir, out = tmp_path_factory.mktemp("imported"), {}
    for name in LOGS:
        path = ULOG_DIR / name
        if path.is_file():
            out[name] = out_dir / (path.stem + ".mcap")
            assert main(["import", str(path), "--out", str(out[name])]) == 0
    return out


def _mcap(path: Path) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """topic -> schema name, metadata name -> values, through the official reader."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert sum(1 for _ in reader.iter_messages()) > 0
    return topics, meta


@pytest.mark.parametrize("name", LOGS)
def test_ulog_imports_with_the_daemons_channels_and_pyulogs_positions(name, imported):
    ulog = pyulog.ULog(str(_ulog(name)))
    topics, meta = _mcap(imported[name])
    for topic, schema in (("/armor/tick", "armor.armor.tick"), ("/foxglove/pose", "foxglove.PoseInFrame"),
                          ("/foxglove/tf", "foxglove.FrameTransform"), ("/foxglove/log", "foxglove.Log")):
        assert topics.get(topic) == schema, (topic, topics)
    has_gps = any(d.name in ("vehicle_gps_position", "sensor_gps") for d in ulog.data_list)
    assert ("/foxglove/gps" in topics) == has_gps
    has_truth = any(d.name == "vehicle_local_position_groundtruth" for d in ulog.data_list)
    assert ("/sim/ground_truth" in topics) == has_truth
    assert ("/foxglove/pose_true" in topics) == has_truth
    im = json.loads(meta["import"]["missing"]), meta["import"]
    assert meta["import"]["autopilot"] == "PX4" and meta["import"]["version"].startswith("1.")
    assert json.loads(meta["parameters"]["MAV_TYPE"]) == ulog.initial_parameters["MAV_TYPE"]
    assert ("vehicle_local_position_groundtruth (no ground truth)" in im[0]) == (not has_truth)
    assert "E_t source flow" in im[0]  # none of these logs has optical flow: reported, not made up

    fl = replay.load(imported[name])
    lp = ulog.get_dataset("vehicle_local_position").data
    t_ulog = lp["timestamp"] * 1e-6
    assert len(fl.t) > 100 and fl.t[0] >= t_ulog[0] and fl.t[-1] <= t_ulog[-1]
    resampled = json.loads(meta["import"]["resampled"])
    for k, key in enumerate("xyz"):
        expected = np.interp(fl.t, t_ulog, lp[key].astype(float))
        np.testing.assert_allclose(fl.pos[:, k], expected, atol=1e-5)
        if not resampled:  # decimated: every tick is one logged sample, exactly
            assert np.all(np.isin(np.round(fl.t * 1e6), lp["timestamp"]))
    np.testing.assert_allclose(fl.obs[:, OBS_POS], fl.pos - fl.goal, atol=1e-5)
    ev = np.array([tk["evidence"] for tk in fl.ticks])
    assert ev[:, EVIDENCE_VALID["imu"]].mean() > 0.9  # sensor_combined at 100+ Hz
    assert ev[:, EVIDENCE_VALID["flow"]].max() == 0.0
    if has_truth:
        assert len(fl.truth_pos) and np.all(np.isfinite(fl.truth_pos))
        assert abs(fl.truth_t[0] - ulog.get_dataset("vehicle_local_position_groundtruth").data["timestamp"][0]
                   * 1e-6) < 1e-6


def test_sparse_log_is_resampled_and_says_so(imported):
    _ulog("px4-sitl-events.ulg")
    _, meta = _mcap(imported["px4-sitl-events.ulg"])
    assert json.loads(meta["import"]["resampled"]) is True
    assert "resampled to 30 Hz" in meta["import"]["resampling"]
    fl = replay.load(imported["px4-sitl-events.ulg"])
    assert np.allclose(np.diff(fl.t), 1 / 30)
    ev = np.array([tk["evidence"] for tk in fl.ticks])
    half = len(ev) // 2  # the receiver has its 3D fix by then (before it, gps is logged but not valid)
    assert ev[half:, EVIDENCE_VALID["gps"]].min() == 1.0
    # estimator_status is there (its ratios are logged); without a range finder hagl_test_ratio is NaN, a check
    # that does not run: it reads as 0 and the ekf block stays valid, as the daemon reads PX4's ESTIMATOR_STATUS
    vel_ratio = ev[half:, evidence_index("ekf_vel_ratio")]
    assert np.all(vel_ratio > 0) and ev[half:, EVIDENCE_VALID["ekf"]].min() == 1.0
    assert np.all(ev[half:, evidence_index("ekf_hagl_ratio")] == 0.0)


def test_cubeorange_without_origin_reports_missing_gps_evidence(imported):
    _ulog("px4-cubeorange-v1.11-flight.ulg")
    _, meta = _mcap(imported["px4-cubeorange-v1.11-flight.ulg"])
    missing = json.loads(meta["import"]["missing"])
    assert "E_t source gps" in missing and any("origin" in m for m in missing)
    assert json.loads(meta["import"]["resampled"]) is False


def _replay_json(capsys, *args: str) -> dict:
    capsys.readouterr()
    assert main(["replay", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("controller", ["armor", "pid-ekf"])
def test_replay_of_a_clean_real_flight_reports_the_false_alert_rate(controller, imported, capsys):
    _ulog("px4-sitl-groundtruth.ulg")
    s = _replay_json(capsys, str(imported["px4-sitl-groundtruth.ulg"]), "--controller", controller)
    r = s["rerun"]
    assert r["compared"] is False and s["imported"]["format"] == "ulog"
    fa = r["false_alerts"]
    assert fa["flight_hours"] == pytest.approx(s["duration_s"] / 3600)
    raised = [a for a in r["alerts"] if a["event"] == "suspected" and a["kind"] != "uncertainty"]
    assert fa["attack_alerts"] == len(raised)
    assert fa["attack_alerts_per_hour"] == pytest.approx(len(raised) / fa["flight_hours"])
    assert set(r["max_attack_probs"]) >= {"none", "gps"}


def test_overlay_gps_drift_on_a_real_flight_is_detected_by_armor(imported, capsys, tmp_path):
    _ulog("px4-sitl-events.ulg")
    scenario = tmp_path / "drift10.toml"
    scenario.write_text('name = "d10"\n[[attack]]\nfamily = "gps"\nmagnitude = 10.0\ndirection = [0.7071, 0.7071, 0.0]'
                        '\nrate = 1.0\nstart = 5.0\nduration = 20.0\n')
    log = str(imported["px4-sitl-events.ulg"])
    s = _replay_json(capsys, log, "--controller", "armor", "--overlay", str(scenario))
    (w,) = s["overlay"]["attacks"]
    assert w["detected"] and 0 < w["detection_delay_s"] < 10.0
    assert w["injected_offset_m"] == pytest.approx(10.0, abs=0.5)  # the fused estimate caught up with the drift
    assert "false_alerts" not in s["rerun"]  # an overlaid flight is not a clean one
    clean = _replay_json(capsys, log, "--controller", "armor")
    assert not any(a["kind"] == "gps" and a["event"] == "suspected" for a in clean["rerun"]["alerts"])
    ekf = _replay_json(capsys, log, "--controller", "pid-ekf", "--overlay", str(scenario))
    # pid-ekf compares the estimate with optical flow; this log has none, so it cannot see the drift
    assert not ekf["overlay"]["attacks"][0]["detected"]


def test_ekf_follow_lags_a_step_and_reaches_it():
    t = np.arange(0, 10, 0.1)
    off = np.zeros((len(t), 3))
    off[t >= 1.0, 0] = 5.0
    f = ekf_follow(t, off, tau=1.0)
    j = int(np.searchsorted(t, 2.0 - 1e-9))
    assert f[j, 0] == pytest.approx(5.0 * (1 - np.exp(-1.0)), rel=1e-6)
    assert f[-1, 0] == pytest.approx(5.0, abs=0.01) and np.all(f[t <= 1.0] == 0)
