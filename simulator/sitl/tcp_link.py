"""ArduPilot SITL's serial ports as TCP servers on 127.0.0.1 (5760, 5762, 5763 by default).

Each port takes one client at a time, as ArduPilot's do; while it has none, what would go to it is
dropped. A client that stops reading does not stall the simulation: once more than
``MAX_PENDING`` bytes wait for it, the backlog is dropped, as a serial port overflows. Framing,
sequence numbers, signing and the refused-input counters are :class:`~simulator.sitl.transport.UdpLink`'s.
"""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from simulator.sitl.input_limits import MAX_DATAGRAM_IN, MAX_DATAGRAMS_PER_PASS
from simulator.sitl.refusals import Refusals
from simulator.sitl.signing import SigningRefusal
from simulator.sitl.transport import LOCALHOST, LinkSpec, UdpLink, frame_parser

SERIAL_PROFILE = "serial"  # LinkSpec.profile of a TCP serial port
TRUTH_PROFILE = "serial+truth"  # the same, streaming our ground-truth channel too (HIL_STATE_QUATERNION, ATK_STATE)
SERIAL_OFFSETS = (0, 2, 3)  # ArduPilot SITL: SERIAL0 on the base port, SERIAL1 on base + 2, SERIAL2 on base + 3
MAX_PENDING = 1 << 20  # bytes queued for a client that does not read, before they are dropped


def serial_links(base_port: int = 5760, truth_channel: bool = False) -> tuple[LinkSpec, ...]:
    """The three serial ports, ground truth (SIMSTATE) on all of them, as ArduPilot SITL sends it; with
    ``truth_channel`` the first one also streams our full ground truth (``truth.py``), which SIMSTATE lacks."""
    return tuple(LinkSpec(base_port + off, 0, TRUTH_PROFILE if truth_channel and i == 0 else SERIAL_PROFILE,
                          True, f"serial{i}") for i, off in enumerate(SERIAL_OFFSETS))


class TcpLink(UdpLink):
    """One serial port: a listening socket and at most one connected client."""

    def __init__(self, spec: LinkSpec, refusals: Refusals | None = None) -> None:
        self._init_link(spec, refusals)
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((LOCALHOST, spec.bind_port))
            self.listener.listen(1)
        except OSError as e:
            self.listener.close()
            raise OSError(f"cannot bind TCP {LOCALHOST}:{spec.bind_port} for {spec.name}: {e.strerror}") from None
        self.listener.setblocking(False)
        self.client: socket.socket | None = None
        self._pending = bytearray()
        self.dropped_bytes = 0
        self.remote = (LOCALHOST, spec.bind_port)
        self.last_sender = None

    def fileno(self) -> int:
        return (self.client or self.listener).fileno()

    @property
    def connected(self) -> bool:
        return self.client is not None

    def accept(self) -> bool:
        """Take a waiting client (only from 127.0.0.1); whether one is connected now."""
        if self.client is not None:
            return True
        try:
            conn, addr = self.listener.accept()
        except (BlockingIOError, InterruptedError, OSError):
            return False
        if not addr[0].startswith("127."):
            conn.close()
            return False
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = conn
        self.parser = frame_parser(self.parser.signing)  # a new client starts a new byte stream
        self._pending.clear()
        return True

    def _disconnect(self) -> None:
        if self.client is not None:
            self.client.close()
        self.client = None
        self._pending.clear()

    def receive(self, max_packets: int = MAX_DATAGRAMS_PER_PASS,
                deadline: float | None = None) -> list[mavlink.MAVLink_message]:
        """What the client sent (at most ``max_packets`` reads); accepts a client when there is none."""
        if self.client is None:
            self.accept()
            return []
        out: list[mavlink.MAVLink_message] = []
        for _ in range(max_packets):
            try:
                data = self.client.recv(MAX_DATAGRAM_IN)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._disconnect()
                break
            if not data:  # the client closed the connection
                self._disconnect()
                break
            good = self._parse(data, stream=True)
            self.received += sum(not isinstance(m, SigningRefusal) for m in good)
            out.extend(good)
            if deadline is not None and time.monotonic() >= deadline:
                break
        return out

    def flush(self) -> None:
        """Write what is queued; without a client it is dropped."""
        if not self._out:
            return
        if self.client is None:
            self._out.clear()
            return
        for frame in self._out:
            self._pending += frame
        self._out.clear()
        try:
            n = self.client.send(self._pending)
            del self._pending[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._disconnect()
            return
        if len(self._pending) > MAX_PENDING:
            self.dropped_bytes += len(self._pending)
            self._pending.clear()

    def close(self) -> None:
        self.flush()
        self._disconnect()
        self.listener.close()
