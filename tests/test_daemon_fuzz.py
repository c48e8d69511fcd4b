"""Fuzz ``armor-mav connect`` (issue 13): 10,000+ mutated frames on its port while it flies the SITL.

From a stranger's socket: random bytes, truncated and bad-CRC frames, unknown ids, oversized datagrams,
valid frames with extreme or non-finite fields (also in the autopilot's name, system 1). The flight
ends safely (exit 0, handed back), the daemon never sends a non-finite setpoint, and every datagram is
counted (``stranger_datagrams`` in the MCAP "result", or dropped by the kernel: ``/proc/net/udp``).

Frames from the autopilot's own address can only come from the SITL's socket, so the non-finite
telemetry a broken autopilot might send is fed to the daemon's dispatch directly (no socket).
"""

from __future__ import annotations

import math
import random
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Sitl, free_udp_ports, wait_until_found
from test_daemon_sitl import PX4_AP, QUAD, STATE_ACTIVE, Daemon
from test_sitl_fuzz import fuzz_datagrams, kernel_drops

from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import parse_url
from armor_mav.daemon.phases import ACTIVE
from armor_mav.daemon.service import Daemon as DaemonService
from armor_mav.flightlog import read_flight

EXTREMES = (math.inf, -math.inf, math.nan, 1e30, -1e30, 3.4e38)
FUZZ_S = 7.0


def extreme_telemetry(rng: random.Random, mav) -> bytes:
    """LOCAL_POSITION_NED or ATTITUDE with one or more extreme / non-finite fields."""
    vals = [rng.choice(EXTREMES) if rng.random() < 0.5 else rng.uniform(-5, 5) for _ in range(6)]
    t_ms = rng.choice((1, 10_000, 2**32 - 1))
    if rng.random() < 0.5:
        return mav.local_position_ned_encode(t_ms, *vals).pack(mav)
    return mav.attitude_encode(t_ms, *vals).pack(mav)


def daemon_datagrams(seed: int = 17) -> list[bytes]:
    """The SITL fuzz corpus (system 66) plus extreme telemetry in system 1's and system 66's name."""
    rng = random.Random(seed)
    out = [d for _, _, d in fuzz_datagrams(seed)]
    forger, stranger = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 66, 1)
    out += [extreme_telemetry(rng, forger if k % 2 else stranger) for k in range(1500)]
    rng.shuffle(out)
    return out


def _send_all(datagrams: list[bytes], port: int, seconds: float) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    burst = 25
    pause = seconds / (len(datagrams) / burst)
    t0 = time.monotonic()
    try:
        for k, d in enumerate(datagrams):
            s.sendto(d, ("127.0.0.1", port))
            if k % burst == burst - 1:
                time.sleep(max(0.0, t0 + (k + 1) / burst * pause - time.monotonic()))
    finally:
        s.close()


def _finite_setpoints(fd) -> int:
    sps = fd.on("/mavlink/tx/SET_POSITION_TARGET_LOCAL_NED")
    for m in sps:
        values = [v for v in m.data.values() if isinstance(v, float)]
        assert values and all(math.isfinite(v) for v in values), m.data
    return len(sps)


def test_fuzz_the_daemon_port_during_a_flight(tmp_path, record_property):
    datagrams = daemon_datagrams()
    assert len(datagrams) >= 10_000
    sitl = Sitl(tmp_path / "sitl.log", "--truth-on-companion", "--seed", "8", "--sensors", "white")
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal=4,0,-3",
                   "--fly-for", str(FUZZ_S + 5))
        wait_until_found(d)
        deadline = time.monotonic() + 40
        while "confirmed by heartbeat" not in d.text() and time.monotonic() < deadline:
            time.sleep(0.05)
        port = sitl.api_remote
        drops0 = kernel_drops(port)
        t0 = time.monotonic()
        _send_all(datagrams, port, FUZZ_S)
        fuzz_wall = time.monotonic() - t0
        drops = kernel_drops(port) - drops0
        assert d.proc.poll() is None, d.text()  # alive through the fuzz
        rc = d.wait(60)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 0, out
    assert "ARMOR: released, vehicle in HOLD" in out  # handed back
    fd = read_flight(d.mcap())
    n_sp = _finite_setpoints(fd)
    r = fd.metadata["result"]
    ticks = fd.on("/armor/tick")
    span = ticks[-1].data["t_boot"] - ticks[0].data["t_boot"]
    print(f"\nfuzz daemon: {len(datagrams)} datagrams in {fuzz_wall:.1f} s; counted {r['stranger_datagrams']} "
          f"(+ kernel drops {drops}); parsed {r['stranger_datagrams'] - r['strangers_dropped']}: bad_packets "
          f"{r['bad_packets']}, wrong_sender {r['wrong_sender']}, clock_refused {r['clock_refused']}; "
          f"{n_sp} setpoints all finite; {len(ticks)} ticks at {(len(ticks) - 1) / span:.1f}/s; "
          f"p99 {r['latency_p99_us'] / 1e3:.2f} ms")
    record_property("daemon_fuzz_counted", r["stranger_datagrams"])
    assert r["stranger_datagrams"] + drops == len(datagrams)  # every one of them seen and counted
    assert drops < 0.01 * len(datagrams)
    assert r["bad_packets"] > 100 and r["wrong_sender"] > 10
    assert (len(ticks) - 1) / span >= 27.0  # the control rate held
    truth = fd.on("/sim/ground_truth")[-1].data["pos"]
    assert math.dist(truth, (4.0, 0.0, -3.0)) < 1.0  # and the flight was not steered


def test_non_finite_telemetry_from_the_autopilot_is_never_flown():
    """LOCAL_POSITION_NED / ATTITUDE from the autopilot with inf, nan or 1e30 fields: the setpoints sent stay
    finite and inside the fence, and each tick whose position, velocity or attitude is not finite is a hold."""
    (port,) = free_udp_ports(1)
    cfg = DaemonConfig(url=parse_url(f"udpout:127.0.0.1:{port}"), waypoints=[(10.0, 0.0, -5.0)], log_dir=None,
                       verbose=False)
    from armor_mav.controllers import load_controller

    d = DaemonService(cfg, load_controller("pid"))
    sent: list = []
    d.link.send = sent.append
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def dispatch(m) -> None:
        m.pack(ap)
        m._armor_rx = time.perf_counter()
        d._dispatch(m)

    hb = ap.heartbeat_encode(QUAD, PX4_AP, 1, 6 << 16, STATE_ACTIVE)
    dispatch(hb)
    d.phase = ACTIVE
    d.tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    rng = random.Random(3)
    bad_ticks, holds0 = 0, d.tick.safety.holds
    for k in range(3000):
        t_ms = 1000 + round(k * 1000 / 30)
        lp = [0.1, 0.0, -5.0, 0.0, 0.0, 0.0]
        at = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
        bad = k % 3 == 0
        if bad:
            target = lp if rng.random() < 0.5 else at
            for i in rng.sample(range(6), rng.randint(1, 3)):
                target[i] = rng.choice(EXTREMES)
        n_before, holds_before = d.ticks, d.tick.safety.holds
        dispatch(ap.local_position_ned_encode(t_ms, *lp))
        dispatch(ap.attitude_encode(t_ms, *at))
        assert d.ticks == n_before + 1
        if not all(math.isfinite(v) for v in lp + at[:3]):  # position, velocity or attitude not finite
            bad_ticks += 1
            assert d.tick.safety.holds == holds_before + 1, (lp, at)
    sps = [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sps) >= 3000
    for m in sps:
        assert all(math.isfinite(v) for v in (m.x, m.y, m.z)), m
        assert math.hypot(m.x, m.y) <= 100.0 and 0.3 <= -m.z <= 60.0
    assert bad_ticks > 500 and d.tick.safety.holds - holds0 >= bad_ticks
    assert d.internal_error is None


def test_one_odd_heartbeat_changes_no_mode():
    """A mode change is believed only when two heartbeats in a row show it; alternating modes are never believed."""
    from test_daemon_trust import _found, _msg

    st = _found()  # the default VehicleState: one forged heartbeat must not change the believed mode anywhere

    def hb(custom_mode: int) -> None:
        assert st.update(_msg(mavlink.MAVLink_heartbeat_message(QUAD, PX4_AP, 0, custom_mode, STATE_ACTIVE, 3)))

    hb(6 << 16)
    assert st.mode == "OFFBOARD"  # the first heartbeat's mode is taken as it is
    hb(3 << 16)
    assert st.mode == "OFFBOARD" and st.shown_mode == "POSCTL" and st.modes_unconfirmed == 1
    for _ in range(5):  # OFFBOARD, POSCTL, OFFBOARD, ...: never two POSCTL in a row
        hb(6 << 16)
        hb(3 << 16)
    assert st.mode == "OFFBOARD" and st.modes_unconfirmed == 6
    hb(3 << 16)
    assert st.mode == "POSCTL" and st.mode_before == "OFFBOARD"


def test_a_takeover_during_the_offboard_confirmation_is_yielded_to_not_fought():
    """OFFBOARD shown by one heartbeat, then the pilot switches away at once: the daemon does not ask again, and
    the mode believed after that is a takeover (exit 4)."""
    import asyncio

    from test_daemon_mission import HOLD, OFFBOARD, _ack, _heartbeat, _mission

    from armor_mav.daemon.phases import EXIT_YIELDED, YIELDED, Stop

    async def main():
        m, state, waits, tx, host = _mission()
        waits.start()
        _heartbeat(state, m, HOLD)
        m.offboard_engaged = True
        loop = asyncio.get_running_loop()
        loop.call_later(0.02, m.on_ack, _ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED))
        loop.call_later(0.10, _heartbeat, state, m, OFFBOARD)  # shown once ...
        loop.call_later(0.15, _heartbeat, state, m, HOLD)  # ... and at once back to the mode believed before:
        loop.call_later(0.20, _heartbeat, state, m, HOLD)  # no change of the believed mode, a takeover all the same
        with pytest.raises(Stop, match="yielded to the pilot"):  # the yield ends the wait at once
            await m.set_mode("offboard", 2.5)
        cmds = [c for c in tx.sent if c.command == mavlink.MAV_CMD_DO_SET_MODE]
        assert len(cmds) == 1  # never asked again after the heartbeat showed it
        assert host.phase == YIELDED and waits.stop_request == (EXIT_YIELDED, "yielded to the pilot (mode HOLD)")
        assert tx.texts == [("ARMOR: yielding, mode is HOLD", "warning")]

    asyncio.run(main())
