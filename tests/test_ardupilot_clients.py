"""Real clients against ``armor-mav sitl --dialect ardupilot``: ``armor-mav connect`` through the boot to a goal,
MAVProxy as a ground station, and (opt-in) the same ``connect`` flight against a real ArduCopter SITL binary.

The opt-in test runs only when ``ARMOR_ARDUPILOT_SITL`` names an ``arducopter`` SITL executable (built with
ArduPilot's own SITL instructions; this repository holds none of it). ``ARMOR_ARDUPILOT_DEFAULTS`` may name
the parameter defaults file to pass it (``--defaults``)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_daemon_sitl import Daemon
from test_sitl_ardupilot import ApSitl

from armor_mav.flightlog import read_flight
from armor_mav.launcher import stop_process

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


FLIGHT = ("--controller", "pid", "--takeoff", "5", "--goal", "10,5,-5", "--exit-at-goal")


def test_connect_boots_arms_takes_off_and_arrives(tmp_path):
    """The daemon connects (which starts the simulation), waits out the EKF origin, retries the refused arming,
    takes off the ArduPilot way and arrives; it hands back in LOITER and logs SIMSTATE as truth."""
    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "2", "--speed", "1")
    try:
        d = Daemon(sitl, tmp_path, *FLIGHT, url=sitl.connect_url)
        rc = d.wait(90)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 0, out + sitl.output()
    assert "autopilot found: system 1, ardupilot" in out and "position estimate after" in out
    assert "arming refused (FAILED: Arm: Need Position Estimate)" in out and "armed after" in out
    assert "goal reached" in out and "ARMOR: released, vehicle in LOITER" in out
    assert "Arming motors" in sitl.output()
    fd = read_flight(d.mcap())
    assert fd.on("/mavlink/rx/SIMSTATE") and fd.on("/mavlink/rx/EKF_STATUS_REPORT")


@pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
def test_mavproxy_connects_lists_parameters_and_flies(tmp_path):
    sitl = ApSitl(tmp_path / "sitl.log", "--boot-delay", "1", "--speed", "2")
    out = tmp_path / "mavproxy.txt"
    mp = subprocess.Popen([MAVPROXY, f"--master=tcp:127.0.0.1:{sitl.tcp_port}", "--source-system=250", "--nowait"],
                          stdin=subprocess.PIPE, stdout=out.open("w"), stderr=subprocess.STDOUT, text=True,
                          cwd=tmp_path)

    def expect(text: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while text not in out.read_text():
            assert mp.poll() is None and time.monotonic() < deadline, f"no {text!r} in:\n{out.read_text()}"
            time.sleep(0.2)

    def say(cmd: str) -> None:
        mp.stdin.write(cmd + "\n")
        mp.stdin.flush()

    try:
        expect("Received 33 parameters")
        expect("EKF3 IMU0 is using GPS")
        say("param show SIM_GPS1_GLTCH_X")
        expect("SIM_GPS1_GLTCH_X")
        say("mode GUIDED")
        expect("GUIDED>")
        time.sleep(1.5)  # ready to arm at 43/21 of the boot delay
        say("arm throttle")
        expect("COMPONENT_ARM_DISARM: ACCEPTED")
        say("takeoff 4")
        expect("NAV_TAKEOFF: ACCEPTED")
        say("mode LAND")
        expect("LAND>")
        expect("DISARMED", timeout=30)
    finally:
        stop_process(mp, grace_s=5)
        sitl.stop()


@pytest.mark.skipif(not os.environ.get("ARMOR_ARDUPILOT_SITL"), reason="set ARMOR_ARDUPILOT_SITL to an arducopter SITL")
def test_connect_flies_a_real_arducopter_sitl(tmp_path):
    binary = os.environ["ARMOR_ARDUPILOT_SITL"]
    instance = next(i for i in range(50) if _tcp_free(5760 + 10 * i))  # ArduPilot's -I N: ports 5760 + 10 N
    port = 5760 + 10 * instance
    cmd = [binary, "--model", "quad", "--home", "47.397742,8.545594,488,0", "-I", str(instance)]
    if os.environ.get("ARMOR_ARDUPILOT_DEFAULTS"):
        cmd += ["--defaults", os.environ["ARMOR_ARDUPILOT_DEFAULTS"]]
    log = (tmp_path / "arducopter.log").open("w")
    ap = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        time.sleep(2)
        assert ap.poll() is None, (tmp_path / "arducopter.log").read_text()
        d = Daemon(None, tmp_path, *FLIGHT, "--ready-timeout", "180", url=f"tcp:127.0.0.1:{port}")
        rc = d.wait(300)
        assert rc == 0, d.text()
        assert "goal reached" in d.text()
    finally:
        stop_process(ap, grace_s=5)
        log.close()
