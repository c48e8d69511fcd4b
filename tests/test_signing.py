"""MAVLink 2 signing, in-process: the key file (both parsers), the SITL's links, the daemon's connection."""

from __future__ import annotations

import dataclasses
import os
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M

from armor_mav import signing_key
from armor_mav.cli import main
from armor_mav.daemon.connection import LinkSigning, MavlinkConnection, parse_url
from armor_mav.ports import free_udp_ports
from simulator.sitl import signing
from simulator.sitl.refusals import Refusals
from simulator.sitl.transport import LinkSpec, Outbox, UdpLink

KEY, OTHER = bytes(range(1, 33)), bytes(range(101, 133))


def _client(key: bytes | None, sysid: int = 66, link_id: int = 3) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.robust_parsing = True
    if key is not None:
        signing.set_key(mav.signing, key, link_id)
    return mav


@pytest.mark.parametrize("text, ok", [
    (KEY.hex(), True), ("# comment\n\n" + KEY.hex().upper() + "\n# more\n", True), ("  " + KEY.hex() + "  \n", True),
    ("", False), ("# only a comment\n", False), (KEY.hex()[:-2], False), (KEY.hex() + "00", False),
    (KEY.hex()[:-1] + "g", False), (KEY.hex() + "\n" + KEY.hex(), False), ("00" * 32, False),
    ("0x" + KEY.hex()[2:], False),
])
def test_key_parser_takes_exactly_one_private_hex_key(text, ok):
    """The one key-file reader (``armor-mav sitl`` and ``connect`` both use it)."""
    if ok:
        assert signing_key.parse_key(text, "k") == KEY
    else:
        with pytest.raises(ValueError, match="^k: "):
            signing_key.parse_key(text, "k")


def test_key_new_writes_a_private_file_and_both_sides_read_it(tmp_path, capsys):
    path = tmp_path / "armor.key"
    assert main(["key", "new", str(path)]) == 0
    assert os.stat(path).st_mode & 0o777 == 0o600
    key = signing_key.read_key_file(path)
    assert len(key) == 32 and any(key)
    assert main(["key", "new", str(path)]) == 2  # never overwrites
    assert "exists" in capsys.readouterr().err
    assert signing_key.read_key_file(path) == key
    os.chmod(path, 0o644)
    with pytest.raises(ValueError, match="chmod 600"):
        signing_key.read_key_file(path)
    with pytest.raises(ValueError, match="cannot read"):
        signing_key.read_key_file(tmp_path / "missing.key")


@pytest.mark.parametrize("command", ["sitl", "connect"])
def test_a_bad_key_file_is_a_one_line_error(tmp_path, capsys, command):
    bad = tmp_path / "bad.key"
    bad.write_text("not a key\n")
    bad.chmod(0o600)
    assert main([command, "--signing-key", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "hex characters" in err, err
    assert main(["connect", "--require-signed"]) == 2
    assert "--require-signed needs --signing-key" in capsys.readouterr().err


class _Pair:
    """A SITL link (signing with KEY) and a raw socket standing in for a client."""

    def __init__(self, key: bytes | None = KEY) -> None:
        bind, remote = free_udp_ports(2)
        self.refusals = Refusals()
        self.link = UdpLink(LinkSpec(bind, remote, "onboard", False, "api", signing_key=key), self.refusals)
        self.out = Outbox([self.link], lambda: 0.0)
        self.peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer.bind(("127.0.0.1", remote))
        self.peer.settimeout(2.0)

    def to_sitl(self, frame: bytes) -> list:
        self.peer.sendto(frame, ("127.0.0.1", self.link.spec.bind_port))
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            got = self.link.receive()
            if got or self.refusals.total():
                return got
            time.sleep(0.005)
        return []

    def from_sitl(self, msg) -> bytes:
        self.out.send(0, msg)
        self.out.flush()
        return self.peer.recv(4096)

    def close(self) -> None:
        self.link.close()
        self.peer.close()


def _disarm(mav: M.MAVLink) -> bytes:
    return mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav)


def test_sitl_link_signs_what_it_sends():
    pair = _Pair()
    try:
        ack = M.MAVLink_command_ack_message(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, 0, 0, 66, 1)
        frame = pair.from_sitl(ack)
        assert frame[2] & M.MAVLINK_IFLAG_SIGNED and len(frame) == 10 + frame[1] + 2 + 13  # header, payload, CRC, sig
        good = _client(KEY)
        assert good.parse_char(frame).get_type() == "COMMAND_ACK" and good.signing.goodsig_count == 1
        wrong = _client(OTHER)
        assert wrong.parse_char(frame).get_type() == "BAD_DATA" and wrong.signing.badsig_count == 1
        frame2 = pair.from_sitl(M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
        ts1, ts2 = (int.from_bytes(f[-12:-6], "little") for f in (frame, frame2))  # link id, 6-byte time, digest
        assert ts2 > ts1 >= signing.wall_timestamp() - 10 * signing.TICKS_PER_S  # increasing, near the wall clock
    finally:
        pair.close()


def test_sitl_link_refuses_unsigned_wrongly_signed_and_replayed_commands():
    pair = _Pair()
    try:
        got = pair.to_sitl(_disarm(_client(None)))
        assert [m.get_type() for m in got] == [signing.REFUSED] and got[0].kind == "unsigned"
        assert got[0].msg_name == "COMMAND_LONG" and got[0].src == (66, 1)
        assert pair.link.last_sender is None  # a refused sender is not answered
        got = pair.to_sitl(_disarm(_client(OTHER)))
        assert got[0].get_type() == signing.REFUSED and got[0].kind == "bad_signature"
        hb = _client(None)
        got = pair.to_sitl(hb.heartbeat_encode(6, 8, 0, 0, 4).pack(hb))  # HEARTBEAT may pass unsigned
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
        signed = _disarm(_client(KEY))
        assert [m.get_type() for m in pair.to_sitl(signed)] == ["COMMAND_LONG"]
        again = pair.to_sitl(signed)  # the same frame replayed: its timestamp is not newer
        assert again[0].get_type() == signing.REFUSED and again[0].kind == "bad_signature"
        assert pair.refusals.totals["malformed"] == 0  # refusals are not junk: the parser keeps its state
    finally:
        pair.close()


def test_a_forged_far_future_frame_does_not_lock_a_stream_out():
    """pymavlink notes a stream's timestamp before checking the signature; our parsers undo that on failure."""
    pair = _Pair()
    try:
        good = _client(KEY, link_id=3)
        assert pair.to_sitl(_disarm(good))[0].get_type() == "COMMAND_LONG"
        forger = _client(OTHER, link_id=3)  # same stream (link 3, system 66, component 1), wrong key
        forger.signing.timestamp = (1 << 48) - 10
        assert pair.to_sitl(_disarm(forger))[0].kind == "bad_signature"
        assert pair.to_sitl(_disarm(good))[0].get_type() == "COMMAND_LONG"
    finally:
        pair.close()


def test_setup_signing_changes_the_key_on_every_link_and_zeros_turn_it_off():
    pair = _Pair(key=None)
    try:
        assert pair.to_sitl(_disarm(_client(None)))[0].get_type() == "COMMAND_LONG"  # signing off: all accepted
        pair.out.set_signing_key(KEY, 0)
        assert pair.link.signing and pair.refusals.signing
        assert pair.to_sitl(_disarm(_client(None)))[0].get_type() == signing.REFUSED
        pair.out.set_signing_key(None)
        assert not pair.link.signing
        assert pair.to_sitl(_disarm(_client(None)))[0].get_type() == "COMMAND_LONG"
    finally:
        pair.close()


def test_refusals_summary_is_unchanged_without_signing():
    r = Refusals()
    assert "unsigned" not in r.summary()
    r.signing = True
    assert r.summary().endswith("0 error, 0 unsigned, 0 bad_signature")


def test_daemon_signs_and_with_require_signed_drops_unsigned_telemetry():
    (port,) = free_udp_ports(1)
    url = parse_url(f"udpin:127.0.0.1:{port}")
    conn = MavlinkConnection(dataclasses.replace(url, signing=LinkSigning(KEY, require_signed=True)))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ap_signed, ap_plain = _client(KEY, sysid=1, link_id=0), _client(None, sysid=1)
        for mav in (ap_plain, ap_signed, _client(OTHER, sysid=1, link_id=0)):
            s.sendto(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav), ("127.0.0.1", port))
        time.sleep(0.2)
        got = list(conn.messages())
        assert [m.get_type() for m in got] == ["BAD_DATA", "HEARTBEAT", "BAD_DATA"]
        assert conn.signing_rejected == 2 and conn.bad_packets == 2
        conn.add_peer(got[1])
        conn.send(conn.mav.heartbeat_encode(18, 8, 0, 0, 4))
        s.settimeout(2.0)  # the reply goes to the peer's address (s)
        frame = s.recv(4096)
        check = _client(KEY)
        assert frame[2] & M.MAVLINK_IFLAG_SIGNED and check.parse_char(frame).get_type() == "HEARTBEAT"
    finally:
        s.close()
        conn.close()
    shown = repr(dataclasses.replace(url, signing=LinkSigning(KEY)))
    assert "require_signed" in shown and repr(KEY) not in shown and KEY.hex() not in shown  # the secret never shows
