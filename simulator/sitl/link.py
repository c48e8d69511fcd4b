"""One MAVLink-over-UDP link on 127.0.0.1, as a PX4 SITL instance runs it.

It binds ``bind_port``, sends to ``127.0.0.1:remote_port`` and also to whoever last sent to it
(PX4 answers the address it last heard from). Each link has its own sequence numbers, its own
stream intervals (SET_MESSAGE_INTERVAL applies per link) and its own parser.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

LOCALHOST = "127.0.0.1"
PROFILES = ("onboard", "normal")


@dataclass(frozen=True)
class LinkSpec:
    bind_port: int
    remote_port: int
    profile: str  # "onboard" (API/companion) or "normal" (ground station)
    truth: bool  # publish ground truth on this link
    name: str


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
    def __init__(self, spec: LinkSpec) -> None:
        self.spec = spec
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
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser.robust_parsing = True
        self.sent = 0
        self.received = 0
        self.bad = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        for addr in self.destinations():
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                pass  # nobody listening (ICMP unreachable) or a full buffer: UDP drops, as on a radio
        self.sent += 1

    def destinations(self) -> tuple[tuple[str, int], ...]:
        if self.last_sender is None or self.last_sender == self.remote:
            return (self.remote,)
        return (self.remote, self.last_sender)

    def receive(self, max_packets: int = 256) -> list[mavlink.MAVLink_message]:
        """Parse every datagram waiting (non-blocking); malformed bytes are counted and dropped."""
        out = []
        for _ in range(max_packets):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            if addr[0] != LOCALHOST and not addr[0].startswith("127."):
                continue
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a fuzzed frame may trip any pymavlink decoder
                msgs = [None]
            if msgs == [None] or self.parser.buf_len() > 0:
                # a datagram holds whole frames: never let a truncated one swallow the next datagram
                self.parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
                self.parser.robust_parsing = True
                if msgs == [None]:
                    self.bad += 1
                    continue
                self.bad += 1
            good = [m for m in msgs if m.get_type() != "BAD_DATA"]
            self.bad += len(msgs) - len(good)
            if good:
                self.last_sender = addr
            self.received += len(good)
            out.extend(good)
        return out

    def close(self) -> None:
        self.sock.close()
