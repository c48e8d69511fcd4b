"""Under a flood on its port the daemon keeps its control rate (issue 13): the receive path is bounded.

The daemon (a subprocess) flies the real-time SITL; half-way, an Intruder floods the daemon's port
with junk and with valid frames from strangers. The tick rate (ticks per second of autopilot time,
from the MCAP's /armor/tick ``t_boot``) and the tick latency are compared before and during the flood.
"""

from __future__ import annotations

import random
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Intruder, Sitl
from test_daemon_sitl import POSCTL, PX4_AP, QUAD, STATE_ACTIVE, Daemon

from armor_mav.flightlog import read_flight

FLOOD_S = 8.0
CALM_S = 6.0
FRAMES_PER_BURST, BURST_PERIOD_S = 25, 0.01  # about 2,500 datagrams/s (the measured attack: 10,000 in 4 s)


def flood_frames(rng: random.Random) -> list[bytes]:
    """Junk (random, truncated, bad CRC, oversized) and valid frames from strangers, some in system 1's name."""
    forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stranger = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    lp = forger.local_position_ned_encode(1_000, -80.0, 0.0, -5.0, 0.0, 0.0, 0.0).pack(forger)
    att = forger.attitude_encode(1_000, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0).pack(forger)
    hb = stranger.heartbeat_encode(QUAD, PX4_AP, 0, POSCTL, STATE_ACTIVE).pack(stranger)
    out = []
    for k in range(FRAMES_PER_BURST):
        kind = k % 6
        if kind == 0:
            out.append(rng.randbytes(rng.randrange(1, 300)))
        elif kind == 1:
            out.append(lp[:rng.randrange(1, len(lp))])
        elif kind == 2:
            f = bytearray(att)
            f[-1] ^= 0x55
            out.append(bytes(f))
        elif kind == 3:
            out.append(lp if k % 2 else att)
        elif kind == 4:
            out.append(hb)
        else:
            out.append(rng.randbytes(8000) if k % 12 == 5 else hb + lp + att)
    return out


def _window(ticks, t0_ns: int, t1_ns: int) -> tuple[float, float, int]:
    """(ticks per autopilot second, latency p99 in ms, ticks) of the ticks logged between two wall times."""
    sel = [m.data for m in ticks if t0_ns <= m.log_time < t1_ns]
    span = sel[-1]["t_boot"] - sel[0]["t_boot"]
    rate = (len(sel) - 1) / span
    p99 = float(np.percentile([d["latency_us"] for d in sel], 99)) / 1e3
    return rate, p99, len(sel)


def test_flood_on_the_daemon_port_keeps_the_control_rate(tmp_path, record_property):
    sitl = Sitl(tmp_path / "sitl.log", "--truth-on-companion", "--seed", "6")
    rng = random.Random(11)
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal=5,0,-3",
                   "--fly-for", str(CALM_S + FLOOD_S + 2))
        deadline = time.monotonic() + 60
        while "confirmed by heartbeat" not in d.text() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "confirmed by heartbeat" in d.text(), d.text()
        calm0 = time.time_ns()
        time.sleep(CALM_S)
        flood0 = time.time_ns()
        with Intruder(sitl.api_remote, lambda: flood_frames(rng), BURST_PERIOD_S) as flood:
            time.sleep(FLOOD_S)
        flood1 = time.time_ns()
        rc = d.wait(60)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 0, out
    fd = read_flight(d.mcap())
    ticks = fd.on("/armor/tick")
    calm_rate, calm_p99, n_calm = _window(ticks, calm0 + int(0.5e9), flood0)
    flood_rate, flood_p99, n_flood = _window(ticks, flood0 + int(0.5e9), flood1)
    result = fd.metadata["result"]
    print(f"\nflood: {flood.sent} datagrams in {FLOOD_S:g} s ({flood.sent / FLOOD_S:.0f}/s); "
          f"tick rate {calm_rate:.1f}/s calm ({n_calm} ticks), {flood_rate:.1f}/s flooded ({n_flood}); "
          f"tick p99 {calm_p99:.2f} ms calm, {flood_p99:.2f} ms flooded; strangers {result['stranger_datagrams']} "
          f"(dropped unparsed {result['strangers_dropped']}), bad_packets {result['bad_packets']}, "
          f"wrong_sender {result['wrong_sender']}; guard holds {result['guard_holds']}+{result['telemetry_holds']}")
    record_property("flood_tick_rate", flood_rate)
    record_property("calm_tick_rate", calm_rate)
    assert flood.sent > 0.5 * FLOOD_S * FRAMES_PER_BURST / BURST_PERIOD_S
    assert calm_rate >= 27.0 and flood_rate >= 27.0
    assert flood_p99 < 25.0
    assert result["stranger_datagrams"] > 0.5 * flood.sent  # what reached the socket, every one counted
    assert result["wrong_sender"] > 0 and result["bad_packets"] > 0
    truth = fd.on("/sim/ground_truth")[-1].data["pos"]
    assert abs(truth[0] - 5.0) < 1.0 and abs(truth[1]) < 1.0 and abs(truth[2] + 3.0) < 1.0  # arrived
