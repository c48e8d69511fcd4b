"""Through a PX4-like boot: ``armor-mav sitl --boot-delay S`` (no position estimate, then refused arming) and
``armor-mav connect`` waiting it out, retrying the arming, taking off and flying (both real subprocesses)."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Sitl, command, drain, wait_for
from test_daemon_sitl import Daemon

from armor_mav.flightlog import read_flight
from simulator.sitl import SitlConfig
from simulator.sitl.boot import ARM_DENIED, GPS_CHECKS, NO_POSITION

M = mavlink


def test_the_sitl_boots_without_a_position_estimate_then_refuses_arming_until_ready(tmp_path):
    sitl = Sitl(tmp_path / "sitl.log", "--speed", "2", "--boot-delay", "3")
    c = sitl.connect()
    try:
        # 0 .. 3 s: attitude, no position estimate, no origin; arming refused
        assert wait_for(c, "ATTITUDE", timeout=3) is not None
        assert wait_for(c, "LOCAL_POSITION_NED", lambda m: m.time_boot_ms < 2500, timeout=0.5) is None
        ack = command(c, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        # 3 .. 6 s: the position estimate is there, arming still refused for the GPS checks
        lp = wait_for(c, "LOCAL_POSITION_NED", timeout=5)
        assert lp is not None and lp.time_boot_ms >= 3000
        ack = command(c, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        time.sleep(1.1)  # the SITL announces a refusal at most once a wall second
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        # from 6 s on: ready
        assert wait_for(c, "LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= 6100, timeout=5) is not None
        ack = command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        drain(c, 0.2)
    finally:
        c.close()
        sitl.stop()
    log = sitl.log()
    assert NO_POSITION in log and GPS_CHECKS in log and log.count(ARM_DENIED) == 2


def test_boot_delay_must_be_a_sane_number():
    for bad in (-1.0, float("nan"), 1e6):
        with pytest.raises(ValueError, match="--boot-delay"):
            SitlConfig(boot_delay=bad).validate()


def test_connect_waits_out_the_boot_retries_arming_and_flies(tmp_path):
    """The daemon waits for the position estimate, shows PX4's pre-arm refusals once each, arms when PX4 lets it.

    The boot (4 s of wall time to the position estimate, 8 s to arming) is long enough for the daemon to start
    (its imports) on a loaded machine before the SITL is ready."""
    sitl = Sitl(tmp_path / "sitl.log", "--speed", "2", "--boot-delay", "8", "--seed", "3")
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal", "3,0,-3", "--exit-at-goal")
        rc = d.wait(90)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 0, out
    assert "waiting up to 120 s for the autopilot's position estimate" in out and "position estimate after" in out
    assert "arming refused (TEMPORARILY_REJECTED: " in out and "armed after" in out
    assert out.count(f"autopilot: {GPS_CHECKS}") == 1 and out.count(f"autopilot: {ARM_DENIED}") == 1, out
    assert "goal reached" in out and "ARMOR: released, vehicle in HOLD" in out
    fd = read_flight(d.mcap())
    raw = [m.data["text"] for m in fd.on("/mavlink/rx/STATUSTEXT")]
    assert GPS_CHECKS in raw and ARM_DENIED[:50] in raw  # every STATUSTEXT as received (a long one in chunks)
    texts = [m.data["message"] for m in fd.on("/foxglove/log")]
    assert ARM_DENIED in texts and GPS_CHECKS in texts  # and the autopilot's texts, joined, in the log
    assert fd.on("/mavlink/rx/ESTIMATOR_STATUS")
