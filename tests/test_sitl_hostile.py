"""Hostile input to ``armor-mav sitl`` (issue 13): every measured failure is refused and counted, the vehicle flies on.

Measured on the old code: a SET_POSITION_TARGET_LOCAL_NED with x = +inf made the state NaN and
killed the SITL in truth.py; afz = -inf raised ZeroDivisionError in the autopilot; non-finite
setpoint fields broke the simulator; datagrams had no size cap; a flood slowed it to x0.68.
In-process tests cover every field combination; the process tests fly a real SITL.
"""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil
from sitl_support import REPO, Sitl, command, drain, free_udp_ports, wait_for

from simulator.autopilot import InvalidSetpoint, Mode, PositionTarget
from simulator.autopilot_interface import AttitudeTarget
from simulator.sitl import DEFAULT_HOME
from simulator.sitl.config import SitlConfig
from simulator.sitl.handlers import Handlers
from simulator.sitl.input_limits import MAX_DATAGRAM_IN
from simulator.sitl.messages import MessageBuilders
from simulator.sitl.refusals import KINDS, Refusals
from simulator.sitl.state import build_state
from simulator.world import NonFiniteStateError, Simulation

M = mavutil.mavlink
INF, NAN = math.inf, math.nan
HOVER = (1.0, 0.0, -3.0)
MASK_POS = 0x09F8  # MAVSDK set_position_ned: x, y, z and yaw
ATT_Q = 0b0000_0111  # SET_ATTITUDE_TARGET: ignore body rates, fly quaternion + thrust
ATT_RATES = 0b1000_0000  # ignore attitude, fly body rates + thrust
OFFBOARD_MODE = (6, 0)

LOCAL_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")
GLOBAL_FIELDS = ("alt", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")
ATTITUDE_FIELDS = ("q0", "q1", "q2", "q3", "thrust", "body_roll_rate", "body_pitch_rate", "body_yaw_rate")
# PX4 gives NaN a meaning here: keep the heading. Every other (field, non-finite value) is refused.
NAN_MEANS_KEEP = {("local", "yaw"), ("local", "yaw_rate"), ("global", "yaw"), ("global", "yaw_rate")}
CASES = [(kind, f, v) for kind, fields in (("local", LOCAL_FIELDS), ("global", GLOBAL_FIELDS),
                                           ("attitude", ATTITUDE_FIELDS))
         for f in fields for v in (INF, -INF, NAN)]
REFUSED_CASES = [c for c in CASES if not (math.isnan(c[2]) and c[:2] in NAN_MEANS_KEEP)]

_ENC = M.MAVLink(None, srcSystem=66, srcComponent=1)  # the attacker: any other system on the link
_ENC.robust_parsing = True


def bad_setpoint(kind: str, field: str, value: float):
    """A setpoint addressed to the SITL, every used field sane except ``field`` = ``value``."""
    if kind == "local":
        v = dict(x=HOVER[0], y=HOVER[1], z=HOVER[2], vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0,
                 yaw_rate=0.0)
        v[field] = value
        return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0, **v)
    if kind == "global":
        lat, lon, _ = DEFAULT_HOME.to_global(*HOVER)
        v = dict(alt=-HOVER[2], vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
        v[field] = value
        return M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, int(lat * 1e7), int(lon * 1e7), **v)
    q = [1.0, 0.0, 0.0, 0.0]
    rates = dict(body_roll_rate=0.0, body_pitch_rate=0.0, body_yaw_rate=0.0)
    thrust = 0.5
    if field.startswith("q"):
        q[int(field[1])] = value
    elif field == "thrust":
        thrust = value
    else:
        rates[field] = value
    mask = ATT_Q if field.startswith("q") or field == "thrust" else ATT_RATES
    return M.MAVLink_set_attitude_target_message(0, 1, 1, mask, q, rates["body_roll_rate"], rates["body_pitch_rate"],
                                                 rates["body_yaw_rate"], thrust)


def wire(msg) -> bytes:
    return msg.pack(_ENC)


def parse_counters(text: str) -> dict[str, int]:
    """``refused input: 0 oversized, 3 malformed, ...`` -> {"oversized": 0, "malformed": 3, ...}."""
    body = text.split("refused input:", 1)[1].split(";", 1)[0]
    out = {k: int(n) for n, k in re.findall(r"(\d+) (\w+)", body)}
    assert set(out) == set(KINDS), text
    return out


def read_counters(c, timeout: float = 3.0) -> dict[str, int]:
    """The SITL's refused-input counters, asked for with REQUEST_MESSAGE(STATUSTEXT)."""
    drain(c, 0.3)
    c.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_STATUSTEXT, 0, 0, 0, 0, 0, 0)
    first = wait_for(c, "STATUSTEXT", lambda m: m.text.startswith("refused input:"), timeout)
    assert first is not None, "no counters STATUSTEXT"
    text, seq = first.text, 0
    while len(text) % 50 == 0:  # chunked (MAVLink 2 id / chunk_seq)
        seq += 1
        nxt = wait_for(c, "STATUSTEXT", lambda m, s=seq: m.id == first.id and m.chunk_seq == s, timeout)
        if nxt is None:
            break
        text += nxt.text
    return parse_counters(text)


def sitl_summary_counters(log: str) -> dict[str, int]:
    line = next(ln for ln in log.splitlines() if "armor-mav sitl stopped" in ln)
    return parse_counters(line)


# ---------------------------------------------------------------------------------------------- in-process
class RecordingOut:
    """An ``Outgoing`` that keeps what the handlers send."""

    def __init__(self) -> None:
        self.texts: list[tuple[int, str]] = []
        self.sent: list = []

    def send(self, link, msg) -> None:
        self.sent.append(msg)

    def send_all(self, msg) -> None:
        self.sent.append(msg)

    def statustext(self, text, severity=M.MAV_SEVERITY_INFO, link=None) -> None:
        self.texts.append((severity, text))

    def log(self, text) -> None:
        pass


class InProcess:
    """The SITL's state and handlers without sockets, hovering in OFFBOARD at HOVER."""

    def __init__(self) -> None:
        self.state = build_state(SitlConfig(links=()))
        self.state.refusals = Refusals(clock=lambda: 0.0)  # wall time stands still: one STATUSTEXT per reason
        self.sim = self.state.sim
        self.builders = MessageBuilders(self.state)
        self.out = RecordingOut()
        self.handlers = Handlers(self.state, self.builders, self.out, on_setpoint=lambda: None, link_names=["api"])
        self.sim.reset(start_ned=HOVER, airborne_alt=-HOVER[2])
        self.legit = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, MASK_POS,
                                                                     *HOVER, 0, 0, 0, 0, 0, 0, 0, 0)
        self.handle(self.legit)
        ok, why = self.sim.autopilot.set_mode(Mode.OFFBOARD, self.sim.control_estimate)
        assert ok, why

    def handle(self, msg) -> None:
        self.handlers.handle(0, _ENC.decode(bytearray(wire(msg))))

    def fly(self, seconds: float, bad=None, every: int = 3) -> int:
        """Stream the legit setpoint at 30 Hz, ``bad`` every ``every`` periods; build every message each
        period (as the server does). Returns how many bad ones were sent."""
        sent = 0
        for k in range(round(seconds * 30)):
            self.handle(self.legit)
            if bad is not None and k % every == 1:
                self.handle(bad)
                sent += 1
            self.sim.step(8)
            for build in self.builders.builders.values():
                build()
        return sent

    def close(self) -> None:
        self.sim.close()


@pytest.fixture
def hovering():
    p = InProcess()
    p.fly(1.0)
    yield p
    p.close()


def _assert_flying_at_hover(p: InProcess) -> None:
    t = p.sim.truth
    assert np.all(np.isfinite(t.pos)) and np.all(np.isfinite(t.vel))
    assert p.sim.autopilot.mode == Mode.OFFBOARD and p.sim.autopilot.armed
    assert np.linalg.norm(t.pos - np.array(HOVER)) < 0.5, t.pos


def test_x_plus_inf_setpoint_is_refused_and_counted(hovering):
    n = hovering.fly(1.0, bad_setpoint("local", "x", INF))
    _assert_flying_at_hover(hovering)
    assert hovering.state.refusals.totals["setpoint"] == n > 0
    warnings = [t for sev, t in hovering.out.texts if sev == M.MAV_SEVERITY_WARNING and "x = inf" in t]
    assert len(warnings) == 1  # rate-limited: one per reason per wall second, however many came


def test_afz_minus_inf_setpoint_is_refused_and_counted(hovering):
    n = hovering.fly(1.0, bad_setpoint("local", "afz", -INF))
    _assert_flying_at_hover(hovering)
    assert hovering.state.refusals.totals["setpoint"] == n > 0


@pytest.mark.parametrize("kind,field,value", CASES, ids=[f"{k}-{f}-{v}" for k, f, v in CASES])
def test_every_non_finite_setpoint_field(hovering, kind, field, value):
    n = hovering.fly(0.5, bad_setpoint(kind, field, value))
    _assert_flying_at_hover(hovering)
    refused = hovering.state.refusals.totals["setpoint"]
    if (kind, field) in NAN_MEANS_KEEP and math.isnan(value):
        assert refused == 0  # NaN yaw / yaw rate: keep the heading, as PX4 does
    else:
        assert refused == n > 0
        assert any(sev == M.MAV_SEVERITY_WARNING and "not finite" in t for sev, t in hovering.out.texts)
    assert hovering.state.refusals.totals["error"] == 0


@pytest.mark.parametrize("field,value", [("x", 20_000.0), ("z", -1e7), ("vx", 80.0), ("afz", -1e30),
                                         ("yaw_rate", 100.0)])
def test_absurd_finite_setpoints_are_refused(hovering, field, value):
    n = hovering.fly(0.5, bad_setpoint("local", field, value))
    _assert_flying_at_hover(hovering)
    assert hovering.state.refusals.totals["setpoint"] == n > 0
    assert any("beyond" in t for _, t in hovering.out.texts)


def test_bad_commands_are_denied_and_nan_keeps_px4_meaning(hovering):
    p = hovering

    def ack(cmd, *params):
        p.out.sent.clear()
        p.handle(M.MAVLink_command_long_message(1, 1, cmd, 0, *params))
        return next(m.result for m in p.out.sent if m.get_type() == "COMMAND_ACK")

    nan7 = (NAN,) * 7
    assert ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, INF) == M.MAV_RESULT_DENIED
    assert ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, INF, 0, 0, 0, 0, 0) == M.MAV_RESULT_DENIED  # no forced disarm
    assert ack(M.MAV_CMD_COMPONENT_ARM_DISARM, NAN, 0, 0, 0, 0, 0, 0) == M.MAV_RESULT_DENIED
    assert ack(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, INF, NAN, NAN) == M.MAV_RESULT_DENIED
    assert ack(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 89.0, NAN, NAN) == M.MAV_RESULT_DENIED  # 4700 km away
    assert ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, NAN, 0, 0, 0, 0, 0) == M.MAV_RESULT_DENIED
    assert ack(M.MAV_CMD_DO_CHANGE_SPEED, 1, NAN, -1, 0, 0, 0, 0) == M.MAV_RESULT_DENIED
    assert ack(M.MAV_CMD_DO_SET_MODE, NAN, 4, 3, 0, 0, 0, 0) == M.MAV_RESULT_DENIED
    assert p.state.refusals.totals["command"] == 8
    _assert_flying_at_hover(p)
    assert p.sim.autopilot.armed and p.sim.autopilot.mode == Mode.OFFBOARD
    # NaN where PX4 gives it a meaning: DO_REPOSITION keeps every coordinate, NAV_TAKEOFF uses MIS_TAKEOFF_ALT
    assert ack(M.MAV_CMD_DO_REPOSITION, *nan7) == M.MAV_RESULT_ACCEPTED
    assert p.state.refusals.totals["command"] == 8


def test_bad_parameter_values_are_refused_and_counted(hovering):
    p = hovering
    for value in (NAN, INF, -INF, 1e30):
        p.handle(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", value, M.MAV_PARAM_TYPE_REAL32))
    p.handle(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32))
    assert p.state.params["MIS_TAKEOFF_ALT"] == 2.5
    assert p.state.refusals.totals["param"] == 5


def test_autopilot_refuses_non_finite_targets_and_keeps_the_last():
    sim = Simulation("x500", seed=1)
    try:
        ap = sim.autopilot
        good = PositionTarget(pos=np.array([1.0, 0.0, -3.0]))
        ap.set_target(good)
        for bad in (PositionTarget(pos=np.array([INF, 0.0, -3.0])), PositionTarget(acc=np.array([0.0, 0.0, -INF])),
                    PositionTarget(vel=np.array([1e9, 0.0, 0.0])), PositionTarget(pos=np.zeros(3), yaw=INF),
                    AttitudeTarget(thrust=NAN, euler=(0.0, 0.0, 0.0)), AttitudeTarget(thrust=0.5, rates=(NAN, 0, 0))):
            with pytest.raises(InvalidSetpoint):
                ap.set_target(bad)
            assert ap.target is good
        ap.set_target(PositionTarget(pos=np.array([1.0, NAN, -3.0]), yaw=NAN))  # NaN: not controlled / keep
    finally:
        sim.close()


def test_simulation_refuses_a_non_finite_state_transition():
    sim = Simulation("x500", seed=1)
    try:
        sim.reset(airborne_alt=3.0)
        sim.autopilot.set_target(PositionTarget(pos=np.array([0.0, 0.0, -3.0])))
        assert sim.autopilot.set_mode(Mode.OFFBOARD, sim.control_estimate)[0]
        sim.step(8)
        sim.autopilot.target = PositionTarget(acc=np.array([0.0, 0.0, -INF]))  # past set_target's check
        with pytest.raises(NonFiniteStateError, match="ZeroDivisionError"):
            sim.step(8)
        sim.reset(airborne_alt=3.0)
        sim.physics._rotor = [NAN] * 4  # a NaN that reaches the physics
        with pytest.raises(NonFiniteStateError, match="not finite"):
            sim.step(8)
    finally:
        sim.close()


def test_non_finite_state_ends_the_sitl_in_one_line(tmp_path):
    """If the state ever became non-finite, the SITL prints its summary and one error line, exit 2."""
    ports = free_udp_ports(2)
    script = textwrap.dedent(f"""
        import math, sys
        import simulator.world as world
        step = world.Simulation.step
        calls = [0]
        def poisoned(self, n=1):
            calls[0] += 1
            if calls[0] == 50:
                self.physics._rotor = [math.nan] * 4
            return step(self, n)
        world.Simulation.step = poisoned
        from armor_mav.cli import main
        sys.exit(main(["sitl", "--api-link", "{ports[0]}:{ports[1]}", "--gcs-link", "off", "--speed", "10",
                       "--quiet"]))
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("armor-mav: error: simulated state is not finite"), p.stderr
    assert "armor-mav sitl stopped: simulated" in p.stdout


# ---------------------------------------------------------------------------------------------- a real SITL
class Streamer(threading.Thread):
    """A companion streaming the hover setpoint at 20 Hz from its own socket."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=245, source_component=191)
        self.stop_event = threading.Event()

    def run(self) -> None:
        while not self.stop_event.is_set():
            self.conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, MASK_POS, *HOVER,
                                                             0, 0, 0, 0, 0, 0, 0, 0)
            self.stop_event.wait(0.05)

    def stop(self) -> None:
        self.stop_event.set()
        self.join(2)
        self.conn.close()


def _mode(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A SITL at real time, hovering at HOVER in OFFBOARD, fed by a :class:`Streamer`."""
    sitl = Sitl(tmp_path_factory.mktemp("hostile") / "sitl.log", "--speed", "1")
    api = sitl.connect("api")
    gcs = sitl.connect("gcs", source_system=246)
    streamer = Streamer(sitl.api_bind)
    try:
        assert command(api, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        streamer.start()
        time.sleep(0.3)  # its first setpoints arrive before the switch
        assert command(api, M.MAV_CMD_DO_SET_MODE, 129, *OFFBOARD_MODE).result == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            lp = wait_for(api, "LOCAL_POSITION_NED", timeout=1)
            if lp is not None and abs(lp.z - HOVER[2]) < 0.3 and abs(lp.x - HOVER[0]) < 0.3:
                break
        else:
            pytest.fail("did not reach the hover point")
        yield sitl, api, gcs
    finally:
        streamer.stop()
        api.close()
        gcs.close()
        sitl.stop()


def _send(port: int, datagrams) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    try:
        for k, d in enumerate(datagrams):
            s.sendto(d, ("127.0.0.1", port))
            if k % 20 == 19:
                time.sleep(0.01)
    finally:
        s.close()


def _assert_still_hovering(sitl, api, gcs) -> None:
    assert sitl.proc.poll() is None, sitl.log()[-2000:]
    drain(api, 0.2)
    hb = wait_for(api, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, 3)
    assert hb is not None and _mode(hb) == OFFBOARD_MODE and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    lp = wait_for(api, "LOCAL_POSITION_NED", timeout=2)
    assert math.dist((lp.x, lp.y, lp.z), HOVER) < 1.0, lp
    drain(gcs, 0.2)
    truth = wait_for(gcs, "HIL_STATE_QUATERNION", timeout=2)
    assert truth.alt / 1000.0 - DEFAULT_HOME.alt == pytest.approx(-HOVER[2], abs=1.0)


def test_x_plus_inf_over_udp_keeps_the_sitl_flying(flight):
    sitl, api, gcs = flight
    before = read_counters(api)
    _send(sitl.api_bind, [wire(bad_setpoint("local", "x", INF))] * 10)
    time.sleep(0.3)
    _assert_still_hovering(sitl, api, gcs)
    after = read_counters(api)
    assert after["setpoint"] - before["setpoint"] == 10 and after["error"] == 0


def test_afz_minus_inf_over_udp_keeps_the_sitl_flying(flight):
    sitl, api, gcs = flight
    before = read_counters(api)
    _send(sitl.gcs_bind, [wire(bad_setpoint("local", "afz", -INF))] * 10)  # the ground-station port too
    time.sleep(0.3)
    _assert_still_hovering(sitl, api, gcs)
    after = read_counters(api)
    assert after["setpoint"] - before["setpoint"] == 10 and after["error"] == 0


def test_every_non_finite_setpoint_over_udp(flight):
    sitl, api, gcs = flight
    before = read_counters(api)
    _send(sitl.api_bind, [wire(bad_setpoint(*case)) for case in REFUSED_CASES])
    time.sleep(0.3)
    _assert_still_hovering(sitl, api, gcs)
    after = read_counters(api)
    assert after["setpoint"] - before["setpoint"] == len(REFUSED_CASES) and after["error"] == 0


def test_oversized_datagrams_are_dropped_and_counted(flight):
    sitl, api, gcs = flight
    before = read_counters(api)
    forged = wire(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0))
    big = [forged * (MAX_DATAGRAM_IN // len(forged) + 1), bytes(9000), forged * 1000]  # a forced disarm, repeated
    assert all(MAX_DATAGRAM_IN < len(d) < 65000 for d in big)
    _send(sitl.api_bind, big)
    _send(sitl.gcs_bind, big)
    # a datagram just under the cap, packed with valid setpoints, is still read
    hover = wire(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, MASK_POS, *HOVER,
                                                                 0, 0, 0, 0, 0, 0, 0, 0))
    _send(sitl.api_bind, [hover * (MAX_DATAGRAM_IN // len(hover))])
    time.sleep(0.3)
    _assert_still_hovering(sitl, api, gcs)  # still armed: the forced disarm inside was never read
    after = read_counters(api)
    assert after["oversized"] - before["oversized"] == 2 * len(big)
    assert after["malformed"] == before["malformed"] and after["setpoint"] == before["setpoint"]


FLOODER = """
import os, random, socket, sys, time
ports, seconds = [int(p) for p in sys.argv[1].split(",")], float(sys.argv[2])
rng = random.Random(1)
junk = [os.urandom(rng.choice((8, 64, 280, 1400, 4096))) for _ in range(64)] + [bytes(20000)] * 4
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
sent, end, k = 0, time.monotonic() + seconds, 0
while time.monotonic() < end:
    for _ in range(200):
        try:
            s.sendto(junk[k % len(junk)], ("127.0.0.1", ports[k % len(ports)]))
            sent += 1
        except OSError:
            pass
        k += 1
    time.sleep(0.01)  # bursts of 200 every 10 ms: about 20,000 datagrams a second
print(sent)
"""


def _real_time_factor(api, seconds: float) -> tuple[float, float]:
    """Simulated / wall time over ``seconds`` from LOCAL_POSITION_NED stamps, and the longest heartbeat gap."""
    drain(api, 0.2)
    first = wait_for(api, "LOCAL_POSITION_NED", timeout=2)
    w0, t0 = time.monotonic(), first.time_boot_ms
    last_hb, gap, last, w1 = w0, 0.0, first, w0
    while time.monotonic() - w0 < seconds:
        m = api.recv_match(blocking=True, timeout=0.1)
        now = time.monotonic()
        if m is None:
            continue
        if m.get_type() == "LOCAL_POSITION_NED":
            last = m
            w1 = now
        elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
            gap, last_hb = max(gap, now - last_hb), now
    gap = max(gap, time.monotonic() - last_hb)
    return (last.time_boot_ms - t0) / 1000.0 / (w1 - w0), gap


def test_flood_keeps_real_time_rate(flight, record_property):
    """Junk at about 20,000 datagrams a second on both ports: the SITL keeps real time and its heartbeats."""
    sitl, api, gcs = flight
    calm, calm_gap = _real_time_factor(api, 3.0)
    flooder = subprocess.Popen([sys.executable, "-c", FLOODER, f"{sitl.api_bind},{sitl.gcs_bind}", "4"],
                               stdout=subprocess.PIPE, text=True)
    try:
        time.sleep(0.5)
        flooded, flood_gap = _real_time_factor(api, 3.0)
    finally:
        out, _ = flooder.communicate(timeout=20)
    sent = int(out.strip() or 0)
    record_property("rtf_calm", calm)
    record_property("rtf_flooded", flooded)
    print(f"\nflood: {sent} datagrams in 4 s; real-time factor x{calm:.3f} calm, x{flooded:.3f} flooded; "
          f"longest heartbeat gap {calm_gap:.2f} s calm, {flood_gap:.2f} s flooded")
    assert sitl.proc.poll() is None
    assert sent > 20_000
    assert flooded > 0.9 * calm and calm > 0.95
    assert flood_gap < 1.5
    time.sleep(0.5)
    counts = read_counters(api)
    assert counts["malformed"] + counts["oversized"] > 1000  # read and counted, not just dropped by the kernel


# ---------------------------------------------------------------------------------------------- the pieces
def test_refusals_count_per_link_and_rate_limit_per_reason():
    now = [0.0]
    r = Refusals(clock=lambda: now[0])
    r.add("setpoint", "api")
    r.add("malformed", "gcs", 3)
    assert r.totals["setpoint"] == 1 and r.link_total("gcs") == 3 and r.total() == 4
    assert r.summary() == ("refused input: 0 oversized, 3 malformed, 0 unknown, 1 setpoint, 0 command, 0 param, "
                           "0 error")
    assert parse_counters(r.summary())["malformed"] == 3
    assert r.report_due("a") and not r.report_due("a") and r.report_due("b")
    now[0] = 0.99
    assert not r.report_due("a")
    now[0] = 1.0
    assert r.report_due("a")
    with pytest.raises(ValueError):
        r.add("nonsense", "api")


def test_receive_budget_caps_the_share_of_wall_time():
    from simulator.sitl.receive_budget import ReceiveBudget

    now = [0.0]
    b = ReceiveBudget(share=0.5, burst=0.01, clock=lambda: now[0])
    assert b.deadline() == pytest.approx(0.01)  # full: one burst
    b.spend(0.03)  # a pass overran by 20 ms
    assert b.deadline() is None and b.wait() == pytest.approx(0.04, abs=1e-3)  # 20 ms owed at half rate
    now[0] = 0.05
    assert b.deadline() == pytest.approx(0.05 + 0.005)
    now[0] = 10.0
    assert b.deadline() == pytest.approx(10.01)  # refills to the burst, no more
    # over a long flood, input gets about `share` of the time
    t, spent = 10.0, 0.0
    while t < 20.0:
        now[0] = t
        d = b.deadline()
        if d is not None:
            b.spend(d - t + 0.001)  # each pass overruns its deadline a little
            spent += d - t + 0.001
            t = d + 0.001
        t += 0.002  # the simulation's own work between passes
    assert spent / 10.0 == pytest.approx(0.5, abs=0.05)
