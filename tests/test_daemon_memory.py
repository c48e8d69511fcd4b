"""The daemon's memory stays bounded over a 1-hour flight (issue 13): 108,000 ticks at 30 Hz, no socket."""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import free_udp_ports
from test_daemon_sitl import PX4_AP, QUAD, STATE_ACTIVE

from armor_mav.controllers import load_controller
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import parse_url
from armor_mav.daemon.phases import ACTIVE
from armor_mav.daemon.service import Daemon
from armor_mav.daemon.tick import RECENT_TICKS, TickStats

HOUR_TICKS = 3600 * 30


def test_tick_stats_are_exact_then_bounded_and_close():
    s = TickStats(keep=1000)
    rng = np.random.default_rng(1)
    values = rng.lognormal(np.log(800.0), 0.5, 50_000)
    for v in values[:1000]:
        s.add(float(v))
    assert s.percentile(50) == float(np.percentile(values[:1000], 50))  # exact while everything is kept
    assert s.percentile(99) == float(np.percentile(values[:1000], 99))
    for v in values[1000:]:
        s.add(float(v))
    assert len(s.recent()) == 1000 and s.recent()[-1] == float(values[-1]) and s.count == 50_000
    for q in (50, 99):  # from the histogram: within its bin width (about 1.2 %)
        assert abs(s.percentile(q) / float(np.percentile(values, q)) - 1) < 0.025
    assert s.max == float(values.max()) and abs(s.total - values.sum()) < 1e-6 * values.sum()
    s.add(float("nan"))
    s.add(0.0)
    assert s.count == 50_002 and np.isfinite(s.percentile(99))


def test_an_hour_of_ticks_leaves_memory_flat():
    """Through the shell's dispatch, as in flight: LOCAL_POSITION_NED + ATTITUDE at 30 Hz for an hour of autopilot
    time, with a heartbeat every second; memory allocated over the second half must stay small."""
    (port,) = free_udp_ports(1)
    cfg = DaemonConfig(url=parse_url(f"udpout:127.0.0.1:{port}"), waypoints=[(1.0, 0.0, -5.0)], log_dir=None,
                       verbose=False)
    d = Daemon(cfg, load_controller("pid"))
    sent = [0]

    def count(msg) -> None:
        sent[0] += 1

    d.link.send = count
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def dispatch(m) -> None:
        m.pack(ap)
        m._armor_rx = time.perf_counter()
        d._dispatch(m)

    dispatch(ap.heartbeat_encode(QUAD, PX4_AP, 1, 6 << 16, STATE_ACTIVE))
    d.phase = ACTIVE
    d.tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    half = HOUR_TICKS // 2
    try:
        for k in range(HOUR_TICKS):
            if k == half:  # what is allocated from here on and still held at the end
                tracemalloc.start()
                base, _ = tracemalloc.get_traced_memory()
            t_ms = 1000 + round(k * 1000 / 30)
            if k % 30 == 0:
                dispatch(ap.heartbeat_encode(QUAD, PX4_AP, 1, 6 << 16, STATE_ACTIVE))
            dispatch(ap.local_position_ned_encode(t_ms, 0.5 + 1e-3 * (k % 7), 0.0, -5.0, 0.0, 0.0, 0.0))
            dispatch(ap.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        end, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert d.ticks == HOUR_TICKS and sent[0] >= HOUR_TICKS
    assert len(d.latencies_us) == len(d.compute_us) == RECENT_TICKS
    growth = end - base
    print(f"\nmemory: {HOUR_TICKS} ticks; allocated over the second half {growth / 1e3:.1f} kB")
    assert growth < 200_000  # unbounded per-tick lists grew by megabytes over this half
    d._close(0, "done")
    assert d.summary["ticks"] == HOUR_TICKS and 0 < d.summary["latency_p50_us"] <= d.summary["latency_p99_us"]
