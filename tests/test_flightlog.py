"""MCAP flight logs: round trip, Foxglove schemas, and what survives a crash."""

from __future__ import annotations

import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.flightlog import FlightLog, read_flight

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _attitude(i: int):
    m = MAV.attitude_encode(i, 0.1, float("nan"), 0.3, 0.0, 0.0, 0.0)
    m.pack(MAV)
    return m


def test_round_trip_with_schemas_and_metadata(tmp_path):
    p = tmp_path / "f.mcap"
    log = FlightLog(p, {"controller": "pid", "config": {"rate_hz": 30.0}})
    for i in range(50):
        log.mavlink("rx", _attitude(i))
        log.write("/armor/tick", {"tick": i, "obs": [float(i), float("inf")]})
        log.pose((1.0, 2.0, -3.0), (0.0, 0.0, 0.0))
        log.location(47.0, 8.0, 500.0)
    log.text("ARMOR: GPS spoofing suspected (p=0.93)")
    log.close()
    with pytest.raises(FileExistsError):
        FlightLog(p)  # a flight is never overwritten
    fd = read_flight(p)
    assert fd.complete and fd.error is None
    assert len(fd.on("/armor/tick")) == 50 and len(fd.on("/mavlink/rx/ATTITUDE")) == 50
    att = fd.on("/mavlink/rx/ATTITUDE")[7].data
    assert att["time_boot_ms"] == 7 and att["pitch"] is None and att["_src"][:2] == [1, 1]  # NaN -> null
    assert fd.on("/armor/tick")[3].data["obs"] == [3.0, None]
    assert fd.metadata["flight"] == {"controller": "pid", "config": {"rate_hz": 30.0}}
    assert fd.schemas["/foxglove/pose"] == "foxglove.PoseInFrame"
    assert fd.schemas["/foxglove/tf"] == "foxglove.FrameTransform"
    assert fd.schemas["/foxglove/gps"] == "foxglove.LocationFix"
    assert fd.schemas["/foxglove/log"] == "foxglove.Log"
    assert fd.schemas["/mavlink/rx/ATTITUDE"] == "mavlink.ATTITUDE"
    pose = fd.on("/foxglove/pose")[0].data
    # NED (1, 2, -3) is ENU (2, 1, 3); yaw 0 (north) is a quarter turn from ENU's x (east)
    assert pose["frame_id"] == "map" and pose["pose"]["position"] == {"x": 2.0, "y": 1.0, "z": 3.0}
    q = pose["pose"]["orientation"]
    assert q["z"] == pytest.approx(2 ** -0.5) and q["w"] == pytest.approx(2 ** -0.5)


WRITER = """
import os, sys, time
from armor_mav.flightlog import FlightLog
log = FlightLog(sys.argv[1], {"controller": "pid"}, flush_s=0.1)
for i in range(400):
    log.write("/armor/tick", {"tick": i})
    time.sleep(0.001)
log.flush()
for i in range(400, 450):   # these are still in the open chunk when the process dies
    log.write("/armor/tick", {"tick": i})
os._exit(9)
"""


def test_a_killed_writer_leaves_a_readable_log(tmp_path):
    p = tmp_path / "crash.mcap"
    r = subprocess.run([sys.executable, "-c", WRITER, str(p)], timeout=60)
    assert r.returncode == 9
    fd = read_flight(p)
    assert not fd.complete and fd.error
    ticks = [m.data["tick"] for m in fd.on("/armor/tick")]
    assert ticks == list(range(len(ticks))) and 400 <= len(ticks) < 450
    assert fd.metadata["flight"]["controller"] == "pid"
    # cut in the middle of a chunk: everything before that chunk still reads
    data = p.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    cut = read_flight(tmp_path / "cut.mcap")
    assert 0 < len(cut.on("/armor/tick")) < len(ticks)


def test_not_a_flight_log(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    with pytest.raises(ValueError, match="not a readable MCAP"):
        read_flight(bad)
    with pytest.raises(FileNotFoundError):
        read_flight(tmp_path / "missing.mcap")
