"""MAVLink tlogs: ``connect --tlog`` writes the standard format, ``armor-mav import FILE.tlog`` reads it back with
pymavlink's mavutil and gives the O_t the daemon logged for the same flight."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Sitl
from test_daemon_sitl import Daemon

from armor_mav import replay
from armor_mav.cli import main
from armor_mav.daemon.recorder import TlogWriter
from armor_mav.observation import EVIDENCE_VALID, observation_from_mavlink

PX4, QUAD = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_QUADROTOR


def _synthetic_tlog(path, seconds: float = 4.0) -> list[tuple]:
    """A PX4 heartbeat, then LOCAL_POSITION_NED + ATTITUDE at 30 Hz and GPS-less HIGHRES_IMU; and a companion's
    frames (component 191) that the import must ignore. Returns the (lp, att) pairs written."""
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    us = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    w, pairs, t0 = TlogWriter(path), [], 1_700_000_000_000_000_000
    parser = mavlink.MAVLink(None)
    w.write(ap.heartbeat_encode(QUAD, PX4, 0, 0, mavlink.MAV_STATE_ACTIVE).pack(ap), t0)
    for k in range(int(seconds * 30)):
        ms, t_ns = 1000 + round(k * 1000 / 30), t0 + int((k + 1) * 1e9 / 30)
        att = ap.attitude_encode(ms, 0.01 * k, -0.02, 0.5 + 0.001 * k, 0.1, 0.2, 0.3)
        lp = ap.local_position_ned_encode(ms, 0.1 * k, -0.05 * k, -3.0, 3.0, -1.5, 0.0)
        att_buf, lp_buf = att.pack(ap), lp.pack(ap)
        w.write(att_buf, t_ns)
        w.write(lp_buf, t_ns + 1000)
        imu = ap.highres_imu_encode(ms * 1000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0x3F)
        w.write(imu.pack(ap), t_ns + 2000)
        w.write(us.local_position_ned_encode(ms, 99, 99, 99, 0, 0, 0).pack(us), t_ns + 3000)  # not the autopilot
        pairs.append((parser.decode(bytearray(lp_buf)), parser.decode(bytearray(att_buf))))  # as sent: float32
    w.close()
    return pairs


def test_tlog_format_is_what_mavutil_reads(tmp_path):
    path = tmp_path / "f.tlog"
    pairs = _synthetic_tlog(path, 1.0)
    raw = path.read_bytes()
    (t_us,) = struct.unpack(">Q", raw[:8])
    assert t_us == 1_700_000_000_000_000 and raw[8] == mavlink.PROTOCOL_MARKER_V2
    conn = mavutil.mavlink_connection(str(path))
    lps = []
    while (m := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
        lps.append(m)
    assert len(lps) == 2 * len(pairs)
    assert lps[0]._timestamp == pytest.approx(1_700_000_000 + 1 / 30 + 1e-6, abs=1e-6)


def test_import_of_a_tlog_builds_o_t_from_the_autopilots_messages(tmp_path, capsys):
    path, out = tmp_path / "f.tlog", tmp_path / "f.mcap"
    pairs = _synthetic_tlog(path)
    assert main(["import", str(path), "--out", str(out), "--goal", "1,2,-5"]) == 0
    assert "missing      GPS_RAW_INT" in capsys.readouterr().out
    fl = replay.load(out)
    assert len(fl.t) == len(pairs)  # 30 Hz telemetry: every LOCAL_POSITION_NED is a tick
    for i, (lp, att) in enumerate(pairs):
        assert fl.t[i] == lp.time_boot_ms / 1000
        np.testing.assert_array_equal(fl.obs[i], observation_from_mavlink(lp, att, (1.0, 2.0, -5.0)))
    ev = np.array([tk["evidence"] for tk in fl.ticks])
    # the first tick comes before the first HIGHRES_IMU: imu not valid there, as in the daemon
    assert ev[0, EVIDENCE_VALID["imu"]] == 0.0 and ev[1:, EVIDENCE_VALID["imu"]].min() == 1.0
    assert ev[:, EVIDENCE_VALID["gps"]].max() == 0.0
    with open(out, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert {"/armor/tick", "/foxglove/pose", "/foxglove/tf"} <= topics


@pytest.mark.timeout(180)
def test_connect_tlog_of_a_sitl_flight_imports_to_the_daemons_own_o_t(tmp_path):
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--seed", "3")
    tlog = tmp_path / "flight.tlog"
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal", "6,0,-4", "--exit-at-goal",
                   "--tlog", str(tlog))
        rc = d.wait(90)
    finally:
        sitl.stop()
    assert rc == 0, d.text()
    flown = replay.load(d.mcap())
    out = tmp_path / "imported.mcap"
    assert main(["import", str(tlog), "--out", str(out), "--goal", "6,0,-4"]) == 0
    imp = replay.load(out)
    at = {t: i for i, t in enumerate(imp.t)}
    both = [(i, at[t]) for i, t in enumerate(flown.t) if t in at]
    assert len(both) >= 0.95 * len(flown.t) and len(flown.t) > 60, (len(both), len(flown.t))
    same = [np.array_equal(flown.obs[i], imp.obs[j]) for i, j in both]
    assert all(same), f"{same.count(False)} of {len(both)} ticks differ"
    ev_same = [np.array_equal(np.asarray(flown.ticks[i]["evidence"], float), np.asarray(imp.ticks[j]["evidence"],
                                                                                         float)) for i, j in both]
    print(f"{len(both)} of {len(flown.t)} daemon ticks in the import; E_t equal on {sum(ev_same)}")


def test_import_without_pyulog_is_a_one_line_hint(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "pyulog", None)  # as on a core install
    log = tmp_path / "x.ulg"
    log.write_bytes(b"ULog\x01\x12\x35")
    assert main(["import", str(log), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "pip install 'armor-mav[logs]'" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


def test_connect_tlog_refuses_an_existing_file_and_no_log_dir(tmp_path, capsys):
    old = tmp_path / "old.tlog"
    old.write_bytes(b"")
    assert main(["connect", "udpin:127.0.0.1:1", "--tlog", str(old), "--log-dir", str(tmp_path)]) == 2
    assert "never overwritten" in capsys.readouterr().err
    assert main(["connect", "udpin:127.0.0.1:1", "--tlog", str(tmp_path / "new.tlog"), "--log-dir", ""]) == 2
    assert "needs --log-dir" in capsys.readouterr().err
