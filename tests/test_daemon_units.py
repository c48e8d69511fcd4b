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
from armor_mav.daemon.autopilot_modes import PX4, mode_name
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import parse_url
from armor_mav.daemon.phases import EXIT_REFUSED
from armor_mav.daemon.safety import SafetyConfig, SafetyLayer
from armor_mav.daemon.service import Daemon
from armor_mav.flightlog import read_flight

QUAD, PX4_AP, STATE_ACTIVE = mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_STATE_ACTIVE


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


def test_a_setpoint_that_moves_with_the_estimate_is_no_jump():
    """An estimator reset moves the position 10 m; the setpoint computed from it moves as much: accepted, as the
    autopilot flies that estimate. The same setpoint move with a still estimate is held."""
    s = SafetyLayer(SafetyConfig(max_jump=6.0, jump_hold_s=1.0))
    s.reset(np.array([20.0, 0.0, -5.0]))
    assert _check(s, (21, 0, -5), pos=(20.0, 0.0, -5.0), now=0.0).ok
    v = _check(s, (11, 0.5, -5), pos=(10.0, 0.0, -5.0), now=0.1)
    assert v.ok and np.array_equal(v.setpoint, [11, 0.5, -5])
    held = _check(s, (1, 0.5, -5), pos=(10.0, 0.0, -5.0), now=0.2)
    assert not held.ok and "jump 10.0 m" in held.reason and np.array_equal(held.setpoint, [11, 0.5, -5])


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
            # a ground station (not an autopilot), then the autopilot
            gcs.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, STATE_ACTIVE)
            ap.mav.heartbeat_send(QUAD, PX4_AP, 1, (4 << 16) | (3 << 24), mavlink.MAV_STATE_STANDBY)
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
    assert d.clock.last is not None and d.clock.last.rtt_ms > 0
    assert code == EXIT_REFUSED and "LOCAL_POSITION_NED" in d.summary["reason"]
    assert d.state.sysid == 42 and d.state.kind == "px4" and d.state.mode == "HOLD"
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


class _RecordingLog:
    """Stands in for FlightLog: every call becomes an event."""

    def __init__(self, events: list) -> None:
        self.events = events

    def __getattr__(self, name):
        return lambda *a, **k: self.events.append(("log", name, a[0].TOPIC if name == "record" else None))


def test_the_setpoint_leaves_before_anything_is_logged():
    """Through the shell's dispatch: LOCAL_POSITION_NED + ATTITUDE -> the setpoint is the first thing out."""
    from armor_mav.controllers import load_controller
    from armor_mav.daemon.phases import ACTIVE

    (port,) = free_udp_ports(1)
    cfg = DaemonConfig(url=parse_url(f"udpout:127.0.0.1:{port}"), waypoints=[(300.0, 0.0, -5.0)], log_dir=None,
                       verbose=False)
    d = Daemon(cfg, load_controller("pid"))
    events: list = []
    d.link.send = lambda msg: events.append(("send", msg.get_type()))
    d.recorder.log = _RecordingLog(events)
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = ap.heartbeat_encode(QUAD, PX4_AP, 1, 6 << 16, STATE_ACTIVE)
    hb.pack(ap)
    d.state.discover(hb)
    d._dispatch(hb)
    d.phase = ACTIVE
    d.tick.safety.reset(np.array([99.0, 0.0, -5.0]))
    events.clear()
    for m in (ap.local_position_ned_encode(1000, 99.0, 0, -5.0, 0, 0, 0), ap.attitude_encode(1000, 0, 0, 0, 0, 0, 0)):
        m.pack(ap)
        m._armor_rx = time.perf_counter()
        d._dispatch(m)
    assert events[0] == ("send", "SET_POSITION_TARGET_LOCAL_NED"), events
    sends = [e for e in events if e[0] == "send"]
    assert sends == [("send", "SET_POSITION_TARGET_LOCAL_NED"), ("send", "STATUSTEXT")]  # the geofence hold
    logged = [e[2] for e in events if e[:2] == ("log", "record")]
    assert logged == ["/armor/safety", "/armor/tick"]
    assert d.ticks == 1 and 0 < d.latencies_us[0] < 1e6


def test_goal_with_a_negative_first_component_as_users_type_it():
    from armor_mav.cli import parse_args

    assert parse_args(["connect", "--goal", "-5,3,-4"]).goal == "-5,3,-4"
    assert parse_args(["connect", "--goal", "-5.5,-3e1,-4", "--takeoff", "3"]).goal == "-5.5,-3e1,-4"
    assert parse_args(["connect", "udpin:127.0.0.1:14550", "--goal", "-1,0,-5"]).url == "udpin:127.0.0.1:14550"


def test_goal_with_a_negative_first_component_from_the_shell():
    import subprocess
    import sys

    from sitl_support import REPO

    p = subprocess.run([sys.executable, "-m", "armor_mav.cli", "connect", "--goal", "-500,3,-4"], capture_output=True,
                       text=True, cwd=REPO, timeout=120)
    # parsed as the goal (-500, 3, -4), which lies outside the geofence: one line, exit 2
    assert p.returncode == 2 and "goal 1 (-500,3,-4) is outside the geofence" in p.stderr, p.stderr


@pytest.mark.parametrize("args, message", [
    (["--controller", "armor", "--rate", "20"], "--rate 20: armor was trained with a fixed 30 Hz step"),
    (["--controller", "baseline-rl", "--rate", "60"], "--rate 60: baseline-rl was trained"),
    (["--controller", "armor", "--rate", "30"], "outside the geofence"),  # the contract's rate passes
    (["--controller", "pid", "--rate", "20"], "outside the geofence"),  # pid flies at any rate
])
def test_rate_is_refused_where_the_controller_cannot_step_at_it(args, message, capsys):
    from armor_mav.cli import main

    assert main(["connect", *args, "--goal", "10,0,5"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and message in err[0], err


def test_hold_never_falls_back_to_the_origin_once_a_position_was_seen():
    """Telemetry that turns non-finite before any setpoint was accepted: hold where the vehicle last was."""
    s = SafetyLayer()
    assert np.allclose(s.hold(np.array([5.0, -3.0, -8.0])), [5.0, -3.0, -8.0])
    assert np.allclose(s.hold(np.array([np.nan, 0.0, -8.0])), [5.0, -3.0, -8.0])
    assert np.allclose(s.hold(None), [5.0, -3.0, -8.0])
