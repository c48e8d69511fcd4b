"""The SITL's MAVLink-over-UDP transport on 127.0.0.1: the links, the framing and the outbox.

Each link binds ``bind_port``, sends to ``127.0.0.1:remote_port`` and also to whoever last sent to
it (PX4 answers the address it last heard from). Each link has its own sequence numbers and its own
parser. :class:`Outbox` is what the rest of the SITL sends through.

Incoming datagrams over ``MAX_DATAGRAM_IN`` bytes are dropped unread; one holding anything but whole,
valid frames is counted malformed (its whole frames are still handled), and frames of unknown message
ids are counted and dropped (:mod:`simulator.sitl.refusals`).

With a signing key (``LinkSpec.signing_key``, :mod:`simulator.sitl.signing`) every frame a link sends is
signed, and a frame pymavlink refuses for its signature is handed on as a ``SigningRefusal``.
"""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from simulator.sitl.input_limits import MAX_DATAGRAM_IN, MAX_DATAGRAMS_PER_PASS
from simulator.sitl.refusals import LINK_KINDS, Refusals
from simulator.sitl.signing import SigningParser, SigningRefusal, refusal_of, set_key, sign_frame

SYSTEM_ID, COMPONENT_ID = 1, 1  # who the SITL is (PX4's defaults: MAV_SYS_ID 1, autopilot component 1)
LOCALHOST = "127.0.0.1"
PROFILES = ("onboard", "normal")  # UDP link profiles (TCP serial links use "serial", tcp_link.py)
STATUSTEXT_CHARS = 50  # the text field of one STATUSTEXT; longer texts go in chunks
MAX_DATAGRAM_OUT = 1400  # bytes: under one Ethernet MTU, so any client's receive buffer holds a datagram
_HEADER = struct.Struct("<BBBBBBBHB")
try:  # the C CRC that pymavlink itself uses when it is installed
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover
    _mcrf4xx = None


def _payload_only(mav, crc_extra, payload, force_mavlink1=False) -> bytes:
    return payload


def pack_template(msg: mavlink.MAVLink_message) -> bytes:
    """MAVLink 2 frame from SYSTEM_ID/COMPONENT_ID with seq 0 and no CRC yet; :meth:`UdpLink.queue_frame` fills both.

    pymavlink's generated ``pack`` serialises the fields and hands the payload to ``_pack``; we take
    the payload there and frame it ourselves (trailing zeros dropped, as MAVLink 2 requires).
    """
    msg._pack = _payload_only  # instance attribute: only this message object is affected
    payload = msg.pack(None).rstrip(b"\0") or b"\0"
    mid = msg.get_msgId()  # (not msg.id: STATUSTEXT has a field called id)
    return (_HEADER.pack(mavlink.PROTOCOL_MARKER_V2, len(payload), 0, 0, 0, SYSTEM_ID, COMPONENT_ID, mid & 0xFFFF,
                         mid >> 16) + payload + b"\0\0")


def frame_parser(signing: mavlink.MAVLinkSigning | None = None) -> mavlink.MAVLink:
    """A pymavlink parser for incoming frames (robust: junk comes back as BAD_DATA messages),
    keeping ``signing`` (key, timestamps, replay window) when given."""
    parser = SigningParser(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
    parser.robust_parsing = True
    if signing is not None:
        parser.signing = signing
    return parser


def frame_crc(frame: bytes | bytearray, crc_extra: int) -> int:
    """X.25 CRC of a MAVLink frame (header after the magic byte, payload, then crc_extra)."""
    data = bytes(frame[1:-2]) + bytes((crc_extra,))
    if _mcrf4xx is not None:
        return _mcrf4xx(data, 0xFFFF)
    return mavlink.x25crc(data).crc


@dataclass(frozen=True)
class LinkSpec:
    bind_port: int
    remote_port: int
    profile: str  # "onboard" (API/companion) or "normal" (ground station)
    truth: bool  # publish ground truth on this link
    name: str
    signing_key: bytes | None = field(default=None, repr=False, compare=False)  # MAVLink 2 signing secret


def parse_link(text: str, name: str, default_profile: str = "onboard") -> LinkSpec:
    """``BIND:REMOTE[:PROFILE]`` e.g. ``14580:14540`` or ``14280:14030:onboard``."""
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise ValueError(f"link {text!r} must be BIND_PORT:REMOTE_PORT[:onboard|normal]")
    try:
        bind, remote = int(parts[0]), int(parts[1])
    except ValueError:
        raise ValueError(f"link {text!r}: ports must be integers") from None
    for p in (bind, remote):
        if not 1 <= p <= 65535:
            raise ValueError(f"link {text!r}: port {p} outside 1..65535")
    profile = parts[2] if len(parts) == 3 else default_profile
    if profile not in PROFILES:
        raise ValueError(f"link {text!r}: profile must be one of {', '.join(PROFILES)}")
    return LinkSpec(bind, remote, profile, truth=profile == "normal", name=name)


class UdpLink:
    """One link: its socket, sequence numbers, queued frames, parser and counters.

    What it drops (oversized, malformed, unknown) is counted in ``refusals`` under the link's name.
    """

    def __init__(self, spec: LinkSpec, refusals: Refusals | None = None) -> None:
        self._init_link(spec, refusals)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((LOCALHOST, spec.bind_port))
        except OSError as e:
            self.sock.close()
            where = f"{LOCALHOST}:{spec.bind_port}"
            raise OSError(f"cannot bind UDP {where} for the {spec.name} link: {e.strerror}") from None
        self.sock.setblocking(False)
        self.remote = (LOCALHOST, spec.remote_port)
        self.last_sender: tuple[str, int] | None = None

    def _init_link(self, spec: LinkSpec, refusals: Refusals | None) -> None:
        """What every link has, whatever carries its bytes: sequence numbers, outbox, parser, counters."""
        self.spec = spec
        self.refusals = refusals if refusals is not None else Refusals()
        self.seq = 0
        self._out: list[bytearray] = []
        self.parser = frame_parser()
        self.link_id = 0  # the signing link id of what this link sends
        if spec.signing_key is not None:
            self.set_signing_key(spec.signing_key)
        self.sent = 0
        self.received = 0

    @property
    def bad(self) -> int:
        """Datagrams and frames dropped on this link before any handler saw them."""
        return self.refusals.link_total(self.spec.name, LINK_KINDS)

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def signing(self) -> bool:
        """Whether this link signs what it sends and refuses what is not signed with its key."""
        return self.parser.signing.secret_key is not None

    def set_signing_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Sign with ``key`` from now on (None: signing off); timestamps never go back."""
        set_key(self.parser.signing, key, self.link_id, initial_timestamp)
        if key is not None:
            self.refusals.signing = True

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Queue one message (sent at the next :meth:`flush`)."""
        self.queue_frame(pack_template(msg), msg.crc_extra)

    def queue_frame(self, template: bytes, crc_extra: int) -> None:
        """Queue a frame packed by :func:`pack_template`, with this link's sequence number and CRC."""
        frame = bytearray(template)
        frame[4] = self.seq
        self.seq = (self.seq + 1) & 0xFF
        signing = self.parser.signing.secret_key is not None
        if signing:
            frame[2] = mavlink.MAVLINK_IFLAG_SIGNED  # part of the CRC
        crc = frame_crc(frame, crc_extra)
        frame[-2] = crc & 0xFF
        frame[-1] = crc >> 8
        if signing:
            sign_frame(frame, self.parser)
        self._out.append(frame)
        self.sent += 1

    def queue_raw(self, frame: bytes) -> None:
        """Queue a frame exactly as another system packed it (forwarding keeps its sender, seq and CRC)."""
        self._out.append(bytearray(frame))
        self.sent += 1

    def flush(self) -> None:
        """Send the queued frames, several per datagram (as PX4 does), each datagram at most ``MAX_DATAGRAM_OUT``."""
        if not self._out:
            return
        datagrams, cur = [], bytearray()
        for f in self._out:
            if cur and len(cur) + len(f) > MAX_DATAGRAM_OUT:
                datagrams.append(cur)
                cur = bytearray()
            cur += f
        datagrams.append(cur)
        self._out.clear()
        for addr in self.destinations():
            for d in datagrams:
                try:
                    self.sock.sendto(d, addr)
                except OSError:
                    pass  # nobody listening (ICMP unreachable) or a full buffer: UDP drops, as on a radio

    def destinations(self) -> tuple[tuple[str, int], ...]:
        if self.last_sender is None or self.last_sender == self.remote:
            return (self.remote,)
        return (self.remote, self.last_sender)

    def receive(self, max_packets: int = MAX_DATAGRAMS_PER_PASS,
                deadline: float | None = None) -> list[mavlink.MAVLink_message]:
        """Parse the datagrams waiting (non-blocking): at most ``max_packets``, and none once
        ``time.monotonic()`` has passed ``deadline``. What cannot be used is counted and dropped."""
        out = []
        for _ in range(max_packets):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_IN + 1)  # a longer one arrives cut to this length
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            if addr[0] != LOCALHOST and not addr[0].startswith("127."):
                continue
            if len(data) > MAX_DATAGRAM_IN:
                self.refusals.add("oversized", self.spec.name)
            else:
                good = self._parse(data)
                if good:
                    accepted = sum(not isinstance(m, SigningRefusal) for m in good)
                    if accepted:  # a sender whose every frame was refused is not answered
                        self.last_sender = addr
                    self.received += accepted
                    out.extend(good)
            if deadline is not None and time.monotonic() >= deadline:
                break
        return out

    def _parse(self, data: bytes, stream: bool = False) -> list[mavlink.MAVLink_message]:
        """The known, valid messages in one datagram (and a ``SigningRefusal`` for each frame refused for its
        signature). A datagram with malformed bytes counts once as malformed; in a well-formed one, each
        frame of an unknown message id counts as unknown. On a ``stream`` (TCP) a frame may continue in the
        next read, so only junk counts as malformed, and the parser resynchronises by itself."""
        failed = False
        try:
            msgs = self.parser.parse_buffer(data) or []
            broken = not stream and self.parser.buf_len() > 0  # a truncated frame is waiting for more bytes
        except Exception:  # noqa: BLE001 - a fuzzed frame may trip any pymavlink decoder
            msgs, broken, failed = [], True, True
        good, unknown = [], 0
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                refused = refusal_of(m)
                if refused is None:
                    broken = True
                else:
                    good.append(refused)
            elif kind.startswith("UNKNOWN_"):
                unknown += 1
            else:
                good.append(m)
        if broken:  # a datagram holds whole frames: never let a broken one swallow the next datagram
            self.refusals.add("malformed", self.spec.name)  # (once, whatever it held)
            if failed or not stream:
                self.parser = frame_parser(self.parser.signing)
        elif unknown:
            self.refusals.add("unknown", self.spec.name, unknown)
        return good

    def close(self) -> None:
        self.flush()
        self.sock.close()


class Outgoing(Protocol):
    """What message handlers may send: to one link, to every link, a STATUSTEXT, an event-log line."""

    def send(self, link: int, msg: mavlink.MAVLink_message) -> None: ...

    def send_all(self, msg: mavlink.MAVLink_message) -> None: ...

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO, link: int | None = None) -> None: ...

    def log(self, text: str) -> None: ...

    def set_signing_key(self, key: bytes | None, initial_timestamp: int = 0) -> None: ...


class Outbox:
    """:class:`Outgoing` over the SITL's links; frames go out at the next :meth:`flush`.

    ``sim_time`` stamps the event log (``log``) with simulated seconds.
    """

    def __init__(self, links: Sequence[UdpLink], sim_time: Callable[[], float],
                 log: Callable[[str], None] | None = None) -> None:
        self.links = list(links)
        for i, link in enumerate(self.links):  # each link signs as its own stream
            link.link_id = link.parser.signing.link_id = i
        self._sim_time = sim_time
        self._log = log
        self._text_id = 0

    def send(self, link: int, msg: mavlink.MAVLink_message) -> None:
        self.links[link].send(msg)

    def send_all(self, msg: mavlink.MAVLink_message) -> None:
        packed = pack_template(msg)
        for link in self.links:
            link.queue_frame(packed, msg.crc_extra)

    def set_signing_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Sign (and check signatures) with ``key`` on every link from now on; None turns signing off."""
        for link in self.links:
            link.set_signing_key(key, initial_timestamp)

    def log(self, text: str) -> None:
        if self._log is not None:
            self._log(f"[{self._sim_time():8.2f}s] {text}")

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO, link: int | None = None) -> None:
        """STATUSTEXT on every link (or only on ``link``, then not logged); longer texts are sent in chunks
        (MAVLink 2 id/chunk_seq, ended by a chunk shorter than the field)."""
        if link is None:
            self.log(text)
        raw = text.encode("ascii", "replace")
        n = STATUSTEXT_CHARS
        chunks = [raw[i:i + n] for i in range(0, len(raw), n)] or [b""]
        msg_id = 0
        if len(chunks) > 1:
            if len(chunks[-1]) == n:  # the last chunk is the one shorter than the field: an empty one ends it
                chunks.append(b"")
            self._text_id = self._text_id % 65535 + 1
            msg_id = self._text_id
        for k, c in enumerate(chunks):
            msg = mavlink.MAVLink_statustext_message(severity, c, msg_id, k)
            if link is None:
                self.send_all(msg)
            else:
                self.send(link, msg)

    def forward(self, from_link: int, frame: bytes) -> None:
        """Queue another system's frame, unchanged, on every link but the one it came in on."""
        for j, other in enumerate(self.links):
            if j != from_link:
                other.queue_raw(frame)

    def flush(self) -> None:
        for link in self.links:
            link.flush()

    def close(self) -> None:
        for link in self.links:
            link.close()
