"""``armor-mav sitl`` as a process: bad input, signals, scenario files, lockstep determinism."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil
from sitl_support import REPO, Sitl, command, drain, free_udp_ports, wait_for

M = mavutil.mavlink
NAN = float("nan")


def _cli(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "armor_mav.cli", "sitl", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


@pytest.mark.parametrize("args, message", [
    (["--home", "47.3,8.5"], "--home must be LAT,LON,ALT"),
    (["--speed", "0"], "--speed must be a positive"),
    (["--api-link", "14580"], "BIND_PORT:REMOTE_PORT"),
    (["--scenario", "/nonexistent.toml"], "does not exist"),
    (["--airframe", "nosuch"], "unknown airframe"),
])
def test_bad_input_is_one_line_and_exit_2(args, message):
    r = _cli(*args)
    assert r.returncode == 2, r
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and message in err[0], r.stderr


def test_port_in_use_is_reported():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        port = s.getsockname()[1]
        a, b = free_udp_ports(2)
        r = _cli("--api-link", f"{port}:{a}", "--gcs-link", f"{b}:{a + 1}")
        assert r.returncode == 2 and f"cannot bind UDP 127.0.0.1:{port}" in r.stderr
    finally:
        s.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signals_stop_cleanly(tmp_path, sig):
    s = Sitl(tmp_path / "sitl.log", "--speed", "2")
    time.sleep(0.5)
    s.proc.send_signal(sig)
    assert s.proc.wait(10) == 0
    s.stop()
    assert "armor-mav sitl stopped: simulated" in s.log()


def test_duration_runs_faster_than_real_time(tmp_path):
    a, b, c, d = free_udp_ports(4)
    t0 = time.monotonic()
    r = _cli("--speed", "10", "--duration", "10", "--quiet", "--api-link", f"{a}:{b}", "--gcs-link", f"{c}:{d}")
    assert r.returncode == 0 and "simulated 10.00 s" in r.stdout
    assert time.monotonic() - t0 < 8.0


def test_scenario_file_times_are_relative_to_arming(tmp_path):
    scen = tmp_path / "mag.toml"
    scen.write_text('reference = "arming"\n[[attack]]\nfamily = "mag"\nmagnitude = 40.0\nstart = 3.0\n'
                    'duration = 2.0\n')
    s = Sitl(tmp_path / "sitl.log", "--speed", "4", "--scenario", str(scen))
    try:
        c = s.connect("api")
        time.sleep(1.0)  # 4 s simulated, disarmed: nothing happens
        assert "ATTACK START" not in s.log()
        assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        start = wait_for(c, "STATUSTEXT", lambda m: m.text.startswith("ATTACK START mag"), 5)
        end = wait_for(c, "STATUSTEXT", lambda m: m.text.startswith("ATTACK END mag"), 5)
        assert start is not None and end is not None
        lines = {ln.split("] ", 1)[1]: float(ln[1:ln.index("s]")]) for ln in s.log().splitlines() if "s] " in ln}
        assert lines["ATTACK START mag random 40 deg 2s"] - lines["Armed"] == pytest.approx(3.0, abs=0.1)
        assert lines["ATTACK END mag random"] - lines["Armed"] == pytest.approx(5.0, abs=0.1)
        c.close()
    finally:
        s.stop()


def _lockstep_flight(tmp_path, seed: int, periods: int = 120) -> list[tuple]:
    """Arm, take off and fly north, one setpoint per period, waiting for each period's telemetry."""
    s = Sitl(tmp_path / f"lockstep{seed}.log", "--lockstep", "--lockstep-timeout", "0", "--seed", str(seed),
             "--truth-on-companion")
    try:
        c = s.connect("api")
        assert command(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert command(c, M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 7).result == 0
        track, last = [], -1
        for k in range(periods):
            if k == 61:  # (before this period's setpoint: command() reads away queued telemetry first)
                assert command(c, M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == 0
            c.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x09F8, 2.0 if k > 60 else 0.0, 0, -2.5,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
            m = wait_for(c, "LOCAL_POSITION_NED", lambda m, last=last: m.time_boot_ms > last, 5)
            assert m is not None, f"no telemetry for period {k}"
            last = m.time_boot_ms
            track.append((m.time_boot_ms, m.x, m.y, m.z))
        truth = wait_for(c, "HIL_STATE_QUATERNION", timeout=3)
        # the controller stopped: simulated time must stand still
        drain(c)
        time.sleep(0.5)
        late = [m for m in iter(c.recv_msg, None) if m.get_type() == "LOCAL_POSITION_NED"]
        assert late == []
        c.close()
        return track + [(truth.time_usec, truth.lat, truth.lon, truth.alt)]
    finally:
        s.stop()


def test_lockstep_is_deterministic(tmp_path):
    a = _lockstep_flight(tmp_path, seed=4)
    b = _lockstep_flight(tmp_path, seed=4)
    c = _lockstep_flight(tmp_path, seed=5)
    assert a[-2][0] == 120 * 8 * 1000 // 240  # exactly one 1/30 s period per setpoint
    assert a[-2][3] < -2.0 and a[-2][1] > 0.5  # it took off and flew north
    assert a == b
    assert a != c  # the seed matters, so equality above is not trivial


def test_extra_link_and_idle_lockstep_free_runs_at_real_time(tmp_path):
    extra_bind, extra_remote = free_udp_ports(2)
    s = Sitl(tmp_path / "sitl.log", "--lockstep", "--lockstep-timeout", "0.3", "--link",
             f"{extra_bind}:{extra_remote}:normal")
    try:
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{extra_remote}", source_system=246, source_component=190)
        assert c.wait_heartbeat(timeout=10) is not None
        assert wait_for(c, "HIL_STATE_QUATERNION", timeout=3) is not None  # normal profile: truth on
        drain(c)
        a = wait_for(c, "ATTITUDE", timeout=3)
        t0 = time.monotonic()
        time.sleep(1.0)
        drain(c)
        b = wait_for(c, "ATTITUDE", timeout=3)
        rate = (b.time_boot_ms - a.time_boot_ms) / 1000.0 / (time.monotonic() - t0)
        assert 0.6 < rate < 1.3, rate  # no controller: simulated time runs at about real time
        c.close()
    finally:
        s.stop()
