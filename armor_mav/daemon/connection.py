"""The MAVLink connection: connection-string checking and a non-blocking pymavlink connection.

Received bytes are parsed by pymavlink with robust parsing, so garbage becomes BAD_DATA
instead of an exception; on a UDP server link only peers that sent a valid MAVLink
packet are answered, so a stray sender cannot pull our setpoints towards itself.

Under a flood the receive path stays bounded (:meth:`MavlinkConnection.messages`): at most
``MAX_DATAGRAMS_PER_READ`` datagrams per call, the autopilot's own datagrams parsed first, and what
strangers send parsed only within a token bucket (``STRANGER_PARSE_RATE``); the rest is dropped
unparsed and counted in ``strangers_dropped``. A UDP datagram holds whole frames, so a frame cut
short at its end is dropped with it (``bad_packets``) instead of swallowing the next datagram's bytes.

MAVLink 2 signing (``LinkUrl.signing``) is pymavlink's: everything we send is signed, and with
``require_signed`` a frame without a valid signature (none, wrong, or a replay) comes back as a
BAD_DATA, counted in ``bad_packets`` and ``signing_rejected``, never as telemetry.
"""

from __future__ import annotations

import os
import re
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink

# Who we are: an onboard computer of the autopilot's system.
COMP_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMP_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
MAX_DATAGRAM = 4096  # bytes; PX4 packs frames into datagrams of about 1.4 kB, MAVSDK reads 2 kB
MAX_DATAGRAMS_PER_READ = 64  # per readable callback; the event loop runs its timers between batches
STRANGER_PARSE_RATE = 200.0  # datagrams/s from addresses other than the autopilot's that are parsed at all
STRANGER_PARSE_BURST = 50.0
RECEIVE_BUFFER = 1 << 20  # bytes asked of the kernel for a UDP socket (it caps this at rmem_max)

_HOSTPORT = re.compile(r"^(?P<host>[A-Za-z0-9.\-]+):(?P<port>\d{1,5})$")
SIGNING_LINK_ID = 0  # the signing link id of what we send
_SIGNATURE_ERROR = "Invalid signature"  # pymavlink's BAD_DATA reason for a frame refused for its signature
SIGNING_EPOCH = 1420070400  # 2015-01-01 UTC: signing timestamps count 10 us ticks from here


@dataclass(frozen=True)
class LinkSigning:
    """MAVLink 2 signing on a link: the 32-byte secret, and whether unsigned telemetry is dropped."""

    key: bytes = field(repr=False)
    require_signed: bool = False


@dataclass(frozen=True)
class LinkUrl:
    """A checked connection string, in pymavlink's spelling (and the link's signing, if any)."""

    device: str  # what mavutil.mavlink_connection() gets
    kind: str  # udpin, udpout, tcp, tcpin, serial
    baud: int = 115200
    signing: LinkSigning | None = field(default=None, compare=False)

    def __str__(self) -> str:
        return self.device


def parse_url(url: str) -> LinkUrl:
    """Check a pymavlink (``udpin:H:P``) or MAVSDK-style (``udpin://H:P``) URL; ValueError if bad.

    Accepted: ``udp:`` (= udpin), ``udpin:``, ``udpout:``, ``tcp:`` (client), ``tcpin:``,
    ``serial:///dev/ttyX:BAUD`` or ``/dev/ttyX[,BAUD]`` / ``COMn``.
    """
    u = (url or "").strip()
    if not u:
        raise ValueError("empty connection URL")
    m = re.match(r"^(?P<scheme>[a-z]+):(?://)?(?P<rest>.*)$", u)
    if u.startswith("/") or re.match(r"^COM\d+", u):
        scheme, rest = "serial", u
    elif m:
        scheme, rest = m["scheme"], m["rest"]
    else:
        raise ValueError(f"bad connection URL {url!r}: expected e.g. udpin:127.0.0.1:14540, udpout:HOST:PORT, "
                         "tcp:HOST:PORT or /dev/ttyACM0,921600")
    scheme = {"udp": "udpin", "tcpout": "tcp"}.get(scheme, scheme)
    if scheme in ("udpin", "udpout", "tcp", "tcpin"):
        hp = _HOSTPORT.match(rest)
        if not hp:
            raise ValueError(f"bad connection URL {url!r}: {scheme} needs HOST:PORT")
        port = int(hp["port"])
        if not 1 <= port <= 65535:
            raise ValueError(f"bad connection URL {url!r}: port {port} out of range")
        return LinkUrl(f"{scheme}:{hp['host']}:{port}", scheme)
    if scheme == "serial":
        dev, baud = rest, 57600
        sep = re.match(r"^(?P<dev>.+?)[,:](?P<baud>\d+)$", rest)
        if sep:
            dev, baud = sep["dev"], int(sep["baud"])
        if not (dev.startswith("/") or dev.startswith("COM")):
            raise ValueError(f"bad connection URL {url!r}: serial needs a device path")
        if dev.startswith("/") and not os.path.exists(dev):
            raise ValueError(f"bad connection URL {url!r}: no serial device {dev}")
        return LinkUrl(dev, "serial", baud)
    raise ValueError(f"bad connection URL {url!r}: unknown scheme {scheme!r} (use udpin, udpout, tcp, tcpin, serial)")


class _SigningParser(apm.MAVLink):
    """pymavlink's parser, except that a frame whose signature fails does not move its stream's timestamp
    (pymavlink records it before checking, so one forged far-future frame would make every genuine
    frame of that stream look like a replay)."""

    # The same fix stands in simulator/sitl/signing.py:
    # the import rule keeps the SITL and the daemon apart, and both need this pymavlink repair.
    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        stream = (msgbuf[-13], srcSystem, srcComponent)
        before = self.signing.stream_timestamps.get(stream)
        ok = super().check_signature(msgbuf, srcSystem, srcComponent)
        if not ok:
            if before is None:
                self.signing.stream_timestamps.pop(stream, None)
            else:
                self.signing.stream_timestamps[stream] = before
        return ok


def _accept_unsigned(mav: Any, msg_id: int) -> bool:
    return True  # signing on, but unsigned telemetry not refused (no --require-signed)


class MavlinkConnection:
    """A pymavlink connection used without blocking: :meth:`messages` yields what is waiting."""

    def __init__(self, url: LinkUrl, sysid: int = 1) -> None:
        self.url = url
        try:
            self.conn = mavutil.mavlink_connection(url.device, baud=url.baud, source_system=sysid,
                                                   source_component=COMP_ID, robust_parsing=True,
                                                   autoreconnect=False)
        except (OSError, ValueError, socket.gaierror) as e:
            raise ValueError(f"cannot open {url.device}: {e}") from e
        # always MAVLink 2 with the ArduPilot dialect (a superset of common), without touching
        # pymavlink's process-wide dialect switch
        self.mav = _SigningParser(self.conn, srcSystem=sysid, srcComponent=COMP_ID)
        self.mav.robust_parsing = True
        self.conn.mav = self.mav
        if url.signing is not None:  # pymavlink's signing; the timestamp starts at the wall clock
            self.conn.setup_signing(url.signing.key, sign_outgoing=True, link_id=SIGNING_LINK_ID,
                                    allow_unsigned_callback=None if url.signing.require_signed else _accept_unsigned)
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.conn.first_byte = False
        self._udp_server = isinstance(self.conn, mavutil.mavudp) and self.conn.udp_server
        if self._udp_server:
            self.conn.clients.clear()
        self._set_nonblocking()
        port = getattr(self.conn, "port", None)
        self._datagrams = isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM
        self.bytes_in = 0
        self.bad_packets = 0
        self.signing_rejected = 0  # of bad_packets: refused for a missing, wrong or replayed signature
        self.eof = False  # a TCP peer closed the connection
        self.autopilot_addr: Any = None  # once known (UDP server links): its datagrams are parsed first
        self.stranger_datagrams = 0  # datagrams from any other address once the autopilot is known
        self.strangers_dropped = 0  # of those: dropped unparsed, over STRANGER_PARSE_RATE
        self._stranger_tokens = STRANGER_PARSE_BURST
        self._stranger_at = time.monotonic()

    def _set_nonblocking(self) -> None:
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket):
            port.setblocking(False)
            if port.type == socket.SOCK_DGRAM:
                try:
                    port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
                except OSError:
                    pass

    def fileno(self) -> int | None:
        try:
            return self.conn.fd if self.conn.fd is not None else self.conn.port.fileno()
        except (AttributeError, OSError):
            return None

    def set_sysid(self, sysid: int) -> None:
        """Adopt the autopilot's system id for everything we send from now on."""
        self.mav.srcSystem = sysid

    def trust(self, addr: Any) -> None:
        """The autopilot's address (UDP server links): its datagrams go first, strangers' are rationed."""
        self.autopilot_addr = addr

    def messages(self, max_packets: int = MAX_DATAGRAMS_PER_READ) -> Iterator[Any]:
        """Messages (and BAD_DATA objects) of at most ``max_packets`` datagrams / reads waiting now.

        The waiting datagrams are read first, then parsed the autopilot's first (in their order);
        strangers' within the parse budget. Each message carries the sender address as ``_armor_addr``
        (UDP server links) and the ``time.perf_counter()`` at which its bytes were read as ``_armor_rx``;
        each is yielded as soon as it is parsed, so a tick never waits for the rest.
        """
        batch: list[tuple[bytes, Any, float]] = []
        for _ in range(max_packets):
            data, addr = self._recv()
            if not data:
                break
            batch.append((data, addr, time.perf_counter()))
        home = self.autopilot_addr
        if home is not None and len(batch) > 1:
            batch.sort(key=lambda b: b[1] != home)  # stable: the autopilot's order is kept
        for data, addr, rx in batch:
            self.bytes_in += len(data)
            if home is not None and addr != home:
                self.stranger_datagrams += 1
                if not self._stranger_allowed():
                    self.strangers_dropped += 1
                    continue
            yield from self._parse(data, addr, rx)

    def _stranger_allowed(self) -> bool:
        now = time.monotonic()
        self._stranger_tokens = min(STRANGER_PARSE_BURST,
                                    self._stranger_tokens + (now - self._stranger_at) * STRANGER_PARSE_RATE)
        self._stranger_at = now
        if self._stranger_tokens < 1.0:
            return False
        self._stranger_tokens -= 1.0
        return True

    def _parse(self, data: bytes, addr: Any, rx: float) -> Iterator[Any]:
        if len(data) > MAX_DATAGRAM:  # no MAVLink sender packs this much; parsing it would stall the loop
            self.bad_packets += 1
            yield _BadData(bytes(data[:64]), f"oversized datagram ({len(data)} bytes) dropped")
            return
        chunk: bytes | list = data
        while True:
            try:
                m = self.mav.parse_char(chunk)
            except Exception as e:  # pymavlink can still raise on odd input; never let it escape
                self.bad_packets += 1
                self._reset_parser()
                yield _BadData(bytes(data), f"parser error: {e}")
                return
            if m is None:
                break
            chunk = b""
            if m.get_type() == "BAD_DATA":
                self.bad_packets += 1
                if getattr(m, "reason", None) == _SIGNATURE_ERROR:
                    self.signing_rejected += 1
            m._armor_addr, m._armor_rx = addr, rx
            yield m
        mav = self.mav
        if self._datagrams and mav.buf_len() > 0:  # a frame cut short: it must not eat the next datagram
            rest = bytes(mav.buf[mav.buf_index:])
            self._reset_parser()
            self.bad_packets += 1
            bad = _BadData(rest[:64], f"truncated frame ({len(rest)} bytes) dropped")
            bad._armor_addr, bad._armor_rx = addr, rx
            yield bad

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def add_peer(self, msg: Any) -> None:
        """Answer the sender of ``msg`` from now on (UDP server links only; call for the autopilot)."""
        addr = getattr(msg, "_armor_addr", None)
        if self._udp_server and addr is not None and addr not in self.conn.clients:
            self.conn.clients.add(addr)
            self.conn.clients_last_alive[addr] = 0.0

    def _recv(self) -> tuple[bytes, Any]:
        if self._udp_server:
            try:
                return self.conn.port.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return b"", None
            except OSError:
                return b"", None
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket):  # udpout, tcp, tcpin: read the socket ourselves
            if self.eof:
                return b"", None
            try:
                data = port.recv(65535)
            except (BlockingIOError, InterruptedError):
                return b"", None
            except OSError:
                self.eof = port.type == socket.SOCK_STREAM  # reset or broken connection
                return b"", None
            if not data and port.type == socket.SOCK_STREAM:
                self.eof = True  # the peer closed the TCP connection
            return data, None
        try:
            data = self.conn.recv(4096)
        except (BlockingIOError, InterruptedError):
            return b"", None
        except OSError:
            return b"", None
        if isinstance(data, str):
            data = data.encode("latin-1")
        return bytes(data or b""), None

    def send(self, msg: Any) -> None:
        """Encode and send one message (silently dropped when no peer is known yet)."""
        signing = self.mav.signing
        if signing.sign_outgoing:  # never behind the wall clock, or a new peer takes us for a replay
            signing.timestamp = max(signing.timestamp, int((time.time() - SIGNING_EPOCH) * 100_000))
        self.mav.send(msg)

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


class _BadData:
    """Stand-in for pymavlink's BAD_DATA when the parser itself raised."""

    def __init__(self, data: bytes, reason: str) -> None:
        self.data, self.reason = data, reason

    def get_type(self) -> str:
        return "BAD_DATA"
