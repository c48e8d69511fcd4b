"""Free UDP and TCP ports on the loopback interface, for processes this package starts side by side."""

from __future__ import annotations

import socket


def free_udp_ports(n: int) -> list[int]:
    """n distinct UDP ports that are free on 127.0.0.1 right now (held together while chosen)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_tcp_base(offsets: tuple[int, ...] = (0, 2, 3), tries: int = 50) -> int:
    """A TCP port P on 127.0.0.1 with P + each offset free right now (ArduPilot SITL's 5760, 5762, 5763 shape)."""
    for _ in range(tries):
        probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        probe.bind(("127.0.0.1", 0))
        base = probe.getsockname()[1]
        probe.close()
        if base + max(offsets) > 65535:
            continue
        socks = []
        try:
            for off in offsets:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + off))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError("no free TCP port range on 127.0.0.1")
