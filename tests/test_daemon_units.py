"""The daemon's parts on their own: URLs, modes, safety layer, attack alerts, and its MAVLink identity."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import free_udp_ports

from armor_mav.daemon.alerts import AlertConfig, AttackDetector
from armor_mav.daemon.link import PX4, mode_name, parse_url
from armor_mav.daemon.safety import SafetyConfig, SafetyLayer
from armor_mav.daemon.service import EXIT_REFUSED, Daemon, DaemonConfig
from armor_mav.flightlog import read_flight


@pytest.mark.parametrize("url, device", [
    ("udp:127.0.0.1:14540", "udpin:127.0.0.1:14540"),
    ("udpin://127.0.0.1:14540", "udpin:127.0.0.1:14540"),
    ("udpout:localhost:14580", "udpout:localhost:14580"),
    ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760"),
    ("tcpout://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
])
def test_good_urls(url, device):
    assert parse_url(url).device == device


@pytest.mark.parametrize("url", ["", "udp:127.0.0.1", "udp:127.0.0.1:0", "udp:127.0.0.1:70000", "udp::14540",
                                 "http://example.com", "/dev/no-such-serial-port,57600", "udp:1.2.3.4:5:6"])
def test_bad_urls(url):
    with pytest.raises(ValueError, match="connection URL"):
        parse_url(url)


def test_px4_modes():
    assert mode_name(PX4, 6 << 16) == "OFFBOARD"
    assert mode_name(PX4, (4 << 16) | (3 << 24)) == "HOLD"
    assert mode_name(PX4, (4 << 16) | (6 << 24)) == "LAND"
    assert mode_name(PX4, 3 << 16) == "POSCTL"


def _check(s, sp, obs=None, pos=(0.0, 0.0, -5.0), age=0.0, compute=0.001, now=0.0):
    obs = np.zeros(12, np.float32) if obs is None else obs
    return s.check(np.asarray(sp, float), obs, np.asarray(pos, float), age, compute, now)


def test_safety_layer_holds():
    s = SafetyLayer(SafetyConfig(fence_radius=50, fence_max_alt=30, max_jump=6.0, jump_hold_s=1.0))
    s.reset(np.array([0.0, 0.0, -5.0]))
    assert _check(s, (1, 0, -5)).ok
    bad = np.zeros(12, np.float32)
    bad[3] = np.nan
    for v, reason in [(_check(s, (np.nan, 0, -5)), "non-finite"), (_check(s, (1, 0, -5), obs=bad), "non-finite"),
                      (_check(s, (1, 0, -5), age=0.8), "stale"), (_check(s, (1, 0, -5), compute=0.2), "late"),
                      (_check(s, (60, 0, -5)), "geofence"), (_check(s, (1, 0, -40)), "geofence"),
                      (_check(s, (1, 0, 0.5)), "geofence")]:
        assert not v.ok and reason in v.reason
        assert np.array_equal(v.setpoint, [1, 0, -5])  # the last accepted setpoint
    # a jump is held for jump_hold_s, then accepted as the new reference
    assert "jump" in _check(s, (9, 0, -5), now=10.0).reason
    assert not _check(s, (9.1, 0, -5), now=10.5).ok
    assert _check(s, (9.1, 0, -5), now=11.1).ok


def test_attack_alerts_confirm_repeat_and_clear():
    d = AttackDetector(AlertConfig(threshold=0.8, clear=0.5, confirm_s=0.5, repeat_s=10.0, sigma_baseline_s=1.0))
    probs = {"quiet": [1, 0.1, 0, 0, 0, 0], "gps": [0, 0.93, 0, 0, 0, 0]}
    out = []
    for k in range(30 * 40):
        t = k / 30
        p = probs["gps"] if 5 <= t < 25 or 26 <= t < 26.2 else probs["quiet"]
        sigma = np.full(20, 0.1 if t < 5 else 0.3)
        out += [(round(t, 2), a) for a in d.update(t, p, sigma)]
    gps = [(t, a) for t, a in out if a.kind == "gps"]
    assert (gps[0][0], gps[0][1].text) == (5.5, "ARMOR: GPS spoofing suspected (p=0.93)")
    assert [t for t, a in gps if a.event == "suspected"] == [5.5, 15.5]  # repeated every 10 s, not every tick
    cleared = [t for t, a in gps if a.event == "cleared"]
    assert len(cleared) == 1 and 25.4 < cleared[0] < 25.6  # the 0.2 s blip at 26 s is not confirmed
    assert gps[0][1].sigma_ratio == pytest.approx(3.0)
    # sigma alone: three times its start-of-flight level from 5 s on
    unc = [(t, a.text) for t, a in out if a.kind == "uncertainty"]
    assert unc[0] == (5.5, "ARMOR: state uncertainty high (sigma x3.0)") and len(unc) == 4  # 5.5, 15.5, 25.5, 35.5
    assert d.update(50.0, None) == [] and d.update(50.0, [np.nan] * 6) == []


def test_identity_timesync_and_discovery(tmp_path):
    """A raw pymavlink autopilot on loopback: the daemon adopts it, beats as an onboard computer, answers TIMESYNC."""
    ours, theirs = free_udp_ports(2)
    ap = mavutil.mavlink_connection(f"udpin:127.0.0.1:{theirs}", source_system=42, source_component=1)
    ap.mav = mavlink.MAVLink(ap, srcSystem=42, srcComponent=1)
    ap.clients.add(("127.0.0.1", ours))
    got: dict = {"hb": [], "ts": []}
    stop = threading.Event()

    def autopilot() -> None:
        gcs = mavlink.MAVLink(ap, srcSystem=255, srcComponent=190)
        while not stop.is_set():
            gcs.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)  # not an autopilot
            ap.mav.heartbeat_send(2, mavlink.MAV_AUTOPILOT_PX4, 1, (4 << 16) | (3 << 24), 3)
            ap.mav.timesync_send(0, 123456789)
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                m = ap.recv_match(blocking=True, timeout=0.05)
                if m is not None and m.get_type() == "HEARTBEAT":
                    got["hb"].append(m)
                elif m is not None and m.get_type() == "TIMESYNC" and m.ts1 == 123456789:
                    got["ts"].append(m)
                elif m is not None and m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    ap.mav.timesync_send(int(time.monotonic_ns()), m.ts1)  # answer the daemon's request

    from armor_mav.controllers import load_controller

    cfg = DaemonConfig(url=parse_url(f"udpin:127.0.0.1:{ours}"), log_dir=tmp_path, verbose=False,
                       discover_timeout_s=10.0, telemetry_timeout_s=3.0)
    d = Daemon(cfg, load_controller("pid"))  # binds its port
    th = threading.Thread(target=autopilot, daemon=True)
    th.start()
    code = asyncio.run(asyncio.wait_for(d.run(), 30))  # no telemetry ever comes: it gives up, exit 2
    stop.set()
    th.join(5)
    ap.close()
    assert d.timesync["rtt_ms"] > 0
    assert code == EXIT_REFUSED and "LOCAL_POSITION_NED" in d.summary["reason"]
    assert d.tm.sysid == 42 and d.tm.kind == "px4" and d.tm.mode == "HOLD"
    hb = got["hb"][-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (42, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert got["ts"] and got["ts"][0].tc1 > 0
    topics = read_flight(d.summary["log"]).topics()
    assert {"/mavlink/tx/TIMESYNC", "/mavlink/rx/TIMESYNC", "/armor/timesync"} <= topics


def test_port_in_use_is_one_line_error(capsys):
    import socket

    from armor_mav.cli import main

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        assert main(["connect", f"udpin:127.0.0.1:{s.getsockname()[1]}"]) == 2
    finally:
        s.close()
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "Address already in use" in err[0], err
