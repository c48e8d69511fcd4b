"""MAVProxy (optional: ``pip install MAVProxy``) connects on the ground-station link, lists parameters, arms,
takes off and lands. Skipped when MAVProxy is not installed."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_support import Sitl

from armor_mav.launcher import stop_process

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
pytestmark = pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")


def test_mavproxy_lists_params_arms_takes_off_and_lands(tmp_path):
    sitl = Sitl(tmp_path / "sitl.log", "--speed", "3")
    out = tmp_path / "mavproxy.txt"
    mp = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{sitl.gcs_remote}", "--source-system=250",
                           "--nowait", "--streamrate=-1"], stdin=subprocess.PIPE, stdout=out.open("w"),
                          stderr=subprocess.STDOUT, text=True, cwd=tmp_path)

    def expect(text: str, timeout: float = 20.0, retry: str | None = None) -> None:
        deadline = time.monotonic() + timeout
        while text not in out.read_text():
            assert mp.poll() is None and time.monotonic() < deadline, f"no {text!r} in:\n{out.read_text()}"
            if retry:
                say(retry)
            time.sleep(0.3)

    def say(cmd: str) -> None:
        mp.stdin.write(cmd + "\n")
        mp.stdin.flush()

    try:
        expect("online system 1")
        expect("Received 27 parameters")  # after MAVProxy's FTP attempt gets our NAK
        say("param set MIS_TAKEOFF_ALT 4")
        expect("MIS_TAKEOFF_ALT  4.0", retry="param show MIS_TAKEOFF_ALT")
        say("arm throttle")
        expect("COMPONENT_ARM_DISARM: ACCEPTED")
        say("long DO_SET_MODE 157 4 2")  # AUTO.TAKEOFF (MAVProxy's 'mode' command is broken for PX4)
        expect("Mode TAKEOFF")
        expect("AP: Takeoff complete")
        say("wp list")
        expect("Requesting 0 waypoints")
        say("long NAV_LAND 0 0 0 0 0 0 0")
        expect("Mode LAND")
        expect("DISARMED", timeout=30)
    finally:
        stop_process(mp, grace_s=5)
        sitl.stop()
