"""Helpers for the SITL tests: ``armor-mav sitl`` as a real subprocess on free ports (:mod:`armor_mav.launcher`)."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

from pymavlink import mavutil

from armor_mav.launcher import SitlProcess
from armor_mav.ports import free_udp_ports  # noqa: F401  (re-exported for the tests)

REPO = Path(__file__).resolve().parents[1]


class Sitl(SitlProcess):
    """A running ``armor-mav sitl ARGS``: api link ``api_bind -> api_remote``, gcs link ``gcs_bind -> gcs_remote``.

    Started (and ready) on construction; everything it prints goes to ``log_path``, which stays after :meth:`stop`.
    """

    def __init__(self, log_path: Path, *args: str) -> None:
        super().__init__(gcs_link=True, extra_args=args, output=log_path, cwd=REPO)
        self.log_path = log_path
        self.start()

    def log(self) -> str:
        return self.output()

    def connect(self, which: str = "api", source_system: int = 245, source_component: int = 190):
        """A pymavlink client listening where the SITL sends (like MAVSDK's udpin)."""
        port = self.api_remote if which == "api" else self.gcs_remote
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                       source_component=source_component)
        c.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # the kernel caps it at rmem_max
        if c.wait_heartbeat(timeout=10) is None:
            raise RuntimeError("no heartbeat from the sitl")
        return c


def drain(c, max_s: float = 1.0) -> None:
    """Read away what is queued, so the socket buffer has room (UDP drops datagrams when it is full)."""
    deadline = time.monotonic() + max_s
    while time.monotonic() < deadline and c.recv_msg() is not None:
        pass


def command(c, cmd: int, *params: float, timeout: float = 3.0, target_component: int = 1):
    """Send COMMAND_LONG and return its COMMAND_ACK (None on timeout).

    Queued messages are read away first (see :func:`drain`), so do not rely on telemetry that
    arrived before the call still being there afterwards.
    """
    drain(c)
    p = list(params) + [0.0] * (7 - len(params))
    c.mav.command_long_send(1, target_component, cmd, 0, *p)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if m is not None and m.command == cmd:
            return m
    return None


def wait_for(c, type_, predicate=lambda m: True, timeout: float = 10.0):
    """The first message of ``type_`` satisfying ``predicate`` within ``timeout`` wall seconds (or None)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(type=type_, blocking=True, timeout=0.2)
        if m is not None and predicate(m):
            return m
    return None


class Intruder:
    """Another process on the link, as a thread with its own UDP socket: sends ``frames()`` to ``port``
    every ``period`` s while the ``with`` block runs, and counts what it sent in ``sent``."""

    def __init__(self, port: int, frames, period: float) -> None:
        self.port, self.frames, self.period, self.sent = port, frames, period, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while not self._stop.is_set():
            for f in self.frames():
                s.sendto(f, ("127.0.0.1", self.port))
                self.sent += 1
            time.sleep(self.period)
        s.close()

    def __enter__(self) -> Intruder:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)


def wait_until_found(daemon, timeout: float = 20.0) -> None:
    """Until a ``connect`` subprocess (anything with ``text()``) says it found the autopilot."""
    deadline = time.monotonic() + timeout
    while "autopilot found" not in daemon.text() and time.monotonic() < deadline:
        time.sleep(0.05)
