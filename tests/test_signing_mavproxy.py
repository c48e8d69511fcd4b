"""MAVProxy (a real signing client) against ``armor-mav sitl --signing-key``: refused without the key, obeyed
with it, and its ``signing setup`` (a signed SETUP_SIGNING) changes the SITL's key. Skipped without MAVProxy."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_support import Sitl
from test_signing_sitl import counters

from armor_mav.launcher import stop_process
from armor_mav.signing_key import write_key_file

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
pytestmark = pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="MAVProxy not installed")
PASSPHRASE, NEW_PASSPHRASE = "armor-test-passphrase", "armor-test-rotated"


def test_mavproxy_needs_the_key_and_can_rotate_it(tmp_path):
    key_file = tmp_path / "armor.key"
    write_key_file(key_file, hashlib.sha256(PASSPHRASE.encode()).digest())  # MAVProxy's passphrase -> key
    sitl = Sitl(tmp_path / "sitl.log", "--speed", "3", "--signing-key", str(key_file))
    out = tmp_path / "mavproxy.txt"
    mp = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{sitl.gcs_remote}", "--source-system=250",
                           "--nowait", "--streamrate=-1"], stdin=subprocess.PIPE, stdout=out.open("w"),
                          stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env={**os.environ, "HOME": str(tmp_path)})

    def expect(text: str, timeout: float = 20.0, retry: str | None = None, after: int = 0) -> int:
        deadline = time.monotonic() + timeout
        while (at := out.read_text().find(text, after)) < 0:
            assert mp.poll() is None and time.monotonic() < deadline, f"no {text!r} in:\n{out.read_text()}"
            if retry:
                say(retry)
            time.sleep(0.3)
        return at

    def say(cmd: str) -> None:
        mp.stdin.write(cmd + "\n")
        mp.stdin.flush()

    try:
        expect("online system 1")  # our signed heartbeats parse without the key
        say("arm throttle")  # unsigned: refused, and the SITL says so
        expect("signing: refused unsigned COMMAND_LONG")
        assert "COMPONENT_ARM_DISARM: ACCEPTED" not in out.read_text()
        say(f"signing key {PASSPHRASE}")
        expect("Setup signing key")
        mark = len(out.read_text())
        say("arm throttle")
        expect("COMPONENT_ARM_DISARM: ACCEPTED", after=mark)
        say("disarm")
        mark = expect("COMPONENT_ARM_DISARM: ACCEPTED", after=mark) + 1
        expect("COMPONENT_ARM_DISARM: ACCEPTED", after=mark)
        say(f"signing setup {NEW_PASSPHRASE}")  # SETUP_SIGNING signed with the current key, then the new key
        expect("signing key changed by 250")
        mark = len(out.read_text())
        say("arm throttle")
        expect("COMPONENT_ARM_DISARM: ACCEPTED", after=mark)
    finally:
        stop_process(mp, grace_s=5)
        sitl.stop()
    c = counters(sitl.log())
    assert c["unsigned"] >= 1 and c["bad_signature"] == 0, c
