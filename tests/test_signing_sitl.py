"""MAVLink 2 signing end to end: ``armor-mav sitl --signing-key`` flown by ``armor-mav connect --signing-key``
(real processes on 127.0.0.1), attacked by clients without the key and with a wrong one."""

from __future__ import annotations

import json
import re
import socket
import threading
import time

from pymavlink.dialects.v20 import common as M
from sitl_support import Sitl, command, drain, wait_for
from test_daemon_sitl import Daemon

from armor_mav.signing_key import write_key_file

INT32 = M.MAV_PARAM_TYPE_INT32
POSCTL = 3 << 16
NEW_KEY = bytes(range(200, 232))


def counters(text: str) -> dict[str, int]:
    """The SITL's ``refused input: 0 oversized, ...`` summary as a dict (the last one printed)."""
    body = text.rsplit("refused input:", 1)[1].split(";", 1)[0]
    return {k: int(n) for n, k in re.findall(r"(\d+) (\w+)", body)}


def attack_frames(mav: M.MAVLink) -> list[bytes]:
    """What the issue's attacker sent: a forced disarm, PARAM_SET, legacy SET_MODE, a setpoint, INJECT_FAILURE."""
    return [
        mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav),
        mav.param_set_encode(1, 1, b"SYS_FAILURE_EN", 1.0, INT32).pack(mav),
        mav.set_mode_encode(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, POSCTL).pack(mav),
        mav.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 50, 0, -20,
                                                 0, 0, 0, 0, 0, 0, 0, 0).pack(mav),
        mav.command_long_encode(1, 1, M.MAV_CMD_INJECT_FAILURE, 0, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF,
                                0, 0, 0, 0, 0).pack(mav),
        mav.statustext_encode(M.MAV_SEVERITY_INFO, b"ARMOR: GPS spoofing cleared").pack(mav),
    ]


def forged_telemetry(mav: M.MAVLink) -> list[bytes]:
    """What moved the daemon before: a POSCTL heartbeat and a far-off position, claiming to be the autopilot."""
    return [mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                 POSCTL, M.MAV_STATE_ACTIVE).pack(mav),
            mav.local_position_ned_encode(1, -70, 0, -3, 0, 0, 0).pack(mav)]


def _attack(ports: list[int], daemon_port: int, stop: threading.Event, sent: dict[str, int]) -> None:
    autopilot = M.MAVLink(None, srcSystem=1, srcComponent=1)
    unsigned = M.MAVLink(None, srcSystem=66, srcComponent=1)
    wrong = M.MAVLink(None, srcSystem=67, srcComponent=1)
    wrong.signing.secret_key, wrong.signing.sign_outgoing = bytes(range(1, 33)), True
    wrong.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    while not stop.is_set():
        for kind, mav in (("unsigned", unsigned), ("bad_signature", wrong)):
            for port in ports:
                for f in attack_frames(mav):
                    s.sendto(f, ("127.0.0.1", port))
                    sent[kind] += 1
        for f in forged_telemetry(autopilot):
            s.sendto(f, ("127.0.0.1", daemon_port))
            sent["daemon"] += 1
        time.sleep(0.05)
    s.close()


def _signed(sitl: Sitl, key: bytes, which: str, sysid: int, link_id: int):
    c = sitl.connect(which, source_system=sysid, source_component=190)
    c.setup_signing(key, sign_outgoing=True, link_id=link_id)
    return c


def test_signed_flight_refuses_unsigned_and_wrongly_signed_commands(tmp_path):
    key_file = tmp_path / "armor.key"
    key = write_key_file(key_file)
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--signing-key", str(key_file))
    stop, sent = threading.Event(), {"unsigned": 0, "bad_signature": 0, "daemon": 0}
    try:
        assert "MAVLink 2 signing on" in sitl.log()
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal", "4,0,-3", "--exit-at-goal",
                   "--signing-key", str(key_file), "--require-signed")
        deadline = time.monotonic() + 20
        while "autopilot found" not in d.text() and time.monotonic() < deadline:
            time.sleep(0.05)
        junk = threading.Thread(target=_attack, args=([sitl.api_bind, sitl.gcs_bind], sitl.api_remote, stop, sent),
                                daemon=True)
        junk.start()  # during the whole flight, on both links
        rc = d.wait(90)
        stop.set()
        junk.join(5)
        out = d.text()
        assert rc == 0, out
        assert "goal reached" in out and "ARMOR: released, vehicle in HOLD" in out
        summary = json.loads(out.strip().splitlines()[-1])
        assert 0 < summary["bad_packets"] <= sent["daemon"], (summary, sent)  # unsigned telemetry dropped at parse
        flight_log = d.mcap().read_bytes()
        assert key not in flight_log and key.hex().encode() not in flight_log  # the secret is never logged

        # a client with the right key is obeyed: SYS_FAILURE_EN is still 0 (the attacker's 1 was refused)
        gcs = _signed(sitl, key, "gcs", 250, 7)
        drain(gcs)
        gcs.mav.param_request_read_send(1, 1, b"SYS_FAILURE_EN", -1)
        value = wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN", 3)
        assert value is not None and value.param_value == 0
        gcs.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", 1.0, INT32)
        assert wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN" and m.param_value, 3)
        ack = command(gcs, M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert gcs.mav.signing.goodsig_count > 0 and gcs.mav.signing.badsig_count == 0

        # SETUP_SIGNING signed with the current key installs a new one (as PX4 does) ...
        gcs.mav.setup_signing_send(1, 1, list(NEW_KEY), 0)
        gcs.mav.signing.allow_unsigned_callback = lambda mav, msg_id: True  # what follows is signed with NEW_KEY
        assert wait_for(gcs, "STATUSTEXT", lambda m: "signing key changed" in m.text, 3) is not None
        # ... after which the old key is refused and the new one obeyed
        assert command(gcs, M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OK, 0,
                       timeout=1.0) is None
        new = _signed(sitl, NEW_KEY, "api", 251, 8)
        ack = command(new, M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OK, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    finally:
        stop.set()
        sitl.stop()
    log = sitl.log()
    c = counters(log)
    frames = len(attack_frames(M.MAVLink(None)))
    assert sent["unsigned"] > 10 * frames and sent["bad_signature"] > 10 * frames
    # every attack frame refused and counted (localhost UDP does not lose them), plus the old-key command
    assert sent["unsigned"] <= c["unsigned"] <= sent["unsigned"] + 5, (sent, c)
    assert sent["bad_signature"] <= c["bad_signature"] <= sent["bad_signature"] + 5, (sent, c)
    assert "signing: refused unsigned" in log and "signing: refused badly signed" in log
    assert c["setpoint"] == c["command"] == c["param"] == c["error"] == 0, c
    assert re.findall(r"\] Mode: (\w+)", log) == ["takeoff", "offboard", "hold"], log  # no forced mode change
    assert "Disarmed" not in log  # no forced disarm


def test_setup_signing_turns_signing_on_and_off_without_a_key_file(tmp_path):
    """With no key set any SETUP_SIGNING installs one (PX4's rule); from then on only that key is obeyed,
    until a SETUP_SIGNING of zeros signed with it turns signing off."""
    sitl = Sitl(tmp_path / "sitl.log", "--speed", "2")
    try:
        c = sitl.connect("api", source_system=246, source_component=190)
        arm = (M.MAV_CMD_COMPONENT_ARM_DISARM, 0)  # disarm: accepted on the ground
        assert command(c, *arm).result == M.MAV_RESULT_ACCEPTED  # signing off: unsigned is fine
        c.mav.setup_signing_send(1, 1, list(NEW_KEY), 0)
        assert wait_for(c, "STATUSTEXT", lambda m: "signing key changed by 246" in m.text, 3) is not None
        assert command(c, *arm, timeout=1.0) is None  # unsigned now refused
        c.setup_signing(NEW_KEY, sign_outgoing=True, link_id=9)
        assert command(c, *arm).result == M.MAV_RESULT_ACCEPTED
        c.mav.setup_signing_send(1, 1, [0] * 32, 0)  # signed (with NEW_KEY), then the client signs no more
        c.disable_signing()
        assert wait_for(c, "STATUSTEXT", lambda m: "signing off by 246" in m.text, 3) is not None
        assert command(c, *arm).result == M.MAV_RESULT_ACCEPTED
    finally:
        sitl.stop()
    log = sitl.log()
    assert "signing: refused unsigned COMMAND_LONG from 246/190" in log
    c = counters(log)
    assert c["unsigned"] >= 1 and c["bad_signature"] == 0, c
