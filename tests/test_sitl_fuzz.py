"""Fuzz ``armor-mav sitl`` (issue 13): 10,000 mutated frames on both ports while a client flies it in OFFBOARD.

The frames are random bytes, truncated and bad-CRC copies of dangerous frames (a forced disarm, a
land, a far setpoint, SYS_FAILURE_EN=1), unknown message ids, oversized datagrams, and valid
setpoints, commands and parameter sets with extreme or non-finite fields. The SITL must stay up,
keep its heartbeats and the vehicle at its hover point, and count every one of them (or the kernel
must have dropped it before the SITL could: ``/proc/net/udp``).
"""

from __future__ import annotations

import math
import random
import socket
import struct
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from sitl_support import Sitl, command, drain, wait_for
from test_sitl_hostile import (
    HOVER,
    INF,
    MASK_POS,
    NAN,
    OFFBOARD_MODE,
    Streamer,
    bad_setpoint,
    read_counters,
    sitl_summary_counters,
    wire,
)

from simulator.sitl import DEFAULT_HOME
from simulator.sitl.input_limits import MAX_DATAGRAM_IN
from simulator.sitl.params import PARAMS

M = mavutil.mavlink
ENC = M.MAVLink(None, srcSystem=66, srcComponent=1)
COUNTS = {"random": 2000, "truncated": 1500, "bad_crc": 1500, "unknown": 1000, "oversized": 300,
          "setpoint": 2000, "command": 1000, "param": 700}
KIND_OF = {"random": "malformed", "truncated": "malformed", "bad_crc": "malformed", "unknown": "unknown",
           "oversized": "oversized", "setpoint": "setpoint", "command": "command", "param": "param"}
FUZZ_SECONDS = 8.0  # the frames are spread over this long, so that the kernel's socket buffer never overflows


def dangerous_frames() -> list[bytes]:
    """Valid frames that would steer the vehicle if they were read: the bases for truncation and bad CRCs."""
    far_lat, far_lon, _ = DEFAULT_HOME.to_global(200.0, 0.0, 0.0)
    msgs = [
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 129, 4, 6, 0, 0, 0, 0),
        M.MAVLink_set_mode_message(1, 129, (4 << 16) | (6 << 24)),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, MASK_POS, 80.0, 0.0, -3.0,
                                                        0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_global_int_message(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MASK_POS,
                                                         int(far_lat * 1e7), int(far_lon * 1e7), 3.0,
                                                         0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_param_set_message(1, 1, b"SYS_FAILURE_EN", struct.unpack("<f", struct.pack("<i", 1))[0],
                                    M.MAV_PARAM_TYPE_INT32),
    ]
    return [m.pack(ENC) for m in msgs]


def extreme_setpoint(rng: random.Random) -> bytes:
    kind = rng.choice(("local", "global", "attitude"))
    if kind == "local":
        field = rng.choice(("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"))
    elif kind == "global":
        field = rng.choice(("alt", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"))
    else:
        field = rng.choice(("q0", "q1", "q2", "q3", "thrust", "body_roll_rate", "body_pitch_rate", "body_yaw_rate"))
    if field in ("yaw",) or field.startswith("q"):
        value = rng.choice((INF, -INF) if field == "yaw" else (INF, -INF, NAN))  # a finite yaw or q is flyable
    elif field == "yaw_rate":
        value = rng.choice((INF, -INF, 1e7))  # NaN yaw rate: keep the heading
    else:
        value = rng.choice((INF, -INF, NAN, 1e7, -1e7, 1e30))
    return wire(bad_setpoint(kind, field, value))


def extreme_command(rng: random.Random) -> bytes:
    lat, lon, _ = DEFAULT_HOME.to_global(*HOVER)
    bases = [(M.MAV_CMD_COMPONENT_ARM_DISARM, [0, 21196, 0, 0, 0, 0, 0]), (M.MAV_CMD_NAV_LAND, [0] * 7),
             (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, [0] * 7), (M.MAV_CMD_DO_SET_MODE, [129, 4, 6, 0, 0, 0, 0]),
             (M.MAV_CMD_NAV_TAKEOFF, [NAN] * 7), (M.MAV_CMD_DO_REPOSITION, [-1, 0, 0, NAN, lat + 1e-3, lon, 500]),
             (M.MAV_CMD_DO_CHANGE_SPEED, [1, 2, -1, 0, 0, 0, 0]),
             (M.MAV_CMD_SET_MESSAGE_INTERVAL, [M.MAVLINK_MSG_ID_ATTITUDE, 1000, 0, 0, 0, 0, 0])]
    absurd = [(M.MAV_CMD_COMPONENT_ARM_DISARM, [1e30, 0, 0, 0, 0, 0, 0]),
              (M.MAV_CMD_COMPONENT_ARM_DISARM, [NAN, 21196, 0, 0, 0, 0, 0]),
              (M.MAV_CMD_NAV_TAKEOFF, [NAN] * 6 + [1e7]),
              (M.MAV_CMD_DO_REPOSITION, [-1, 0, 0, NAN, 1e3, lon, NAN]),
              (M.MAV_CMD_DO_REPOSITION, [-1, 0, 0, NAN, -lat, lon, NAN]),  # on the other hemisphere
              (M.MAV_CMD_DO_CHANGE_SPEED, [1, 1e6, -1, 0, 0, 0, 0]),
              (M.MAV_CMD_DO_CHANGE_SPEED, [1, NAN, -1, 0, 0, 0, 0]),
              (M.MAV_CMD_SET_MESSAGE_INTERVAL, [M.MAVLINK_MSG_ID_ATTITUDE, 1e12, 0, 0, 0, 0, 0]),
              (M.MAV_CMD_DO_SET_MODE, [NAN, 4, 6, 0, 0, 0, 0])]
    if rng.random() < 0.3:
        cmd, p = rng.choice(absurd)
        return M.MAVLink_command_long_message(1, 1, cmd, 0, *p).pack(ENC)
    cmd, p = rng.choice(bases)
    p = list(p)
    p[rng.randrange(7)] = rng.choice((INF, -INF))
    if rng.random() < 0.5 or not all(math.isfinite(v) for v in p[4:6]):
        return M.MAVLink_command_long_message(1, 1, cmd, 0, *p).pack(ENC)
    x, y = (int(v * 1e7) if cmd == M.MAV_CMD_DO_REPOSITION else int(v) for v in p[4:6])
    return M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL, cmd, 0, 0, *p[:4], x, y, p[6]).pack(ENC)


def extreme_param(rng: random.Random) -> bytes:
    spec = rng.choice(PARAMS)
    value = rng.choice((NAN, INF, -INF, 1e30))
    return M.MAVLink_param_set_message(1, 1, spec.name.encode(), value, spec.kind).pack(ENC)


def unknown_frame(rng: random.Random) -> bytes:
    while (mid := rng.randrange(20000, 1 << 24)) in M.mavlink_map:
        pass
    payload = rng.randbytes(rng.randrange(1, 60))
    hdr = struct.pack("<BBBBBBBHB", M.PROTOCOL_MARKER_V2, len(payload), 0, 0, rng.randrange(256), 66, 1,
                      mid & 0xFFFF, mid >> 16)
    return hdr + payload + rng.randbytes(2)


def fuzz_datagrams(seed: int = 13) -> list[tuple[str, int, bytes]]:
    """(category, port index 0 api / 1 gcs, datagram), shuffled; COUNTS of each category."""
    rng = random.Random(seed)
    bases = dangerous_frames()
    out = []
    for _ in range(COUNTS["random"]):
        out.append(("random", rng.randbytes(rng.randrange(1, 300))))
    for _ in range(COUNTS["truncated"]):
        f = rng.choice(bases)
        out.append(("truncated", f[:rng.randrange(1, len(f))]))
    for _ in range(COUNTS["bad_crc"]):
        f = bytearray(rng.choice(bases))
        f[rng.choice((-1, -2))] ^= rng.randrange(1, 256)
        out.append(("bad_crc", bytes(f)))
    for _ in range(COUNTS["unknown"]):
        out.append(("unknown", unknown_frame(rng)))
    for _ in range(COUNTS["oversized"]):
        f = rng.choice(bases)
        size = rng.randrange(MAX_DATAGRAM_IN + 1, 20000)
        out.append(("oversized", (f * (size // len(f) + 1))[:size]))
    out += [("setpoint", extreme_setpoint(rng)) for _ in range(COUNTS["setpoint"])]
    out += [("command", extreme_command(rng)) for _ in range(COUNTS["command"])]
    out += [("param", extreme_param(rng)) for _ in range(COUNTS["param"])]
    rng.shuffle(out)
    return [(cat, rng.randrange(2), d) for cat, d in out]


def kernel_drops(port: int) -> int:
    """Datagrams the kernel dropped for the UDP socket bound to 127.0.0.1:``port`` (0 where unknown)."""
    path = Path("/proc/net/udp")
    if not path.exists():
        return 0
    local = f"0100007F:{port:04X}"
    for line in path.read_text().splitlines()[1:]:
        cols = line.split()
        if cols[1] == local:
            return int(cols[-1])
    return 0


class Watch:
    """What the ground station and the companion see during the fuzz: heartbeat gaps, mode, position, truth."""

    def __init__(self) -> None:
        self.last_hb: dict[str, float] = {}
        self.gap = {"api": 0.0, "gcs": 0.0}
        self.modes: set[tuple[int, int, bool]] = set()
        self.worst_offset = 0.0  # m from the hover point, estimate
        self.worst_truth = 0.0  # m from the hover point, ground truth
        self.lp: list[tuple[float, int]] = []  # (wall, time_boot_ms)

    def see(self, link: str, m, now: float) -> None:
        t = m.get_type()
        if t == "HEARTBEAT" and m.get_srcComponent() == 1:
            if link in self.last_hb:
                self.gap[link] = max(self.gap[link], now - self.last_hb[link])
            self.last_hb[link] = now
            self.modes.add(((m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF,
                            bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)))
        elif t == "LOCAL_POSITION_NED" and link == "api":
            self.worst_offset = max(self.worst_offset, math.dist((m.x, m.y, m.z), HOVER))
            self.lp.append((now, m.time_boot_ms))
        elif t == "HIL_STATE_QUATERNION":
            n, e, d = DEFAULT_HOME.to_local(m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0)
            self.worst_truth = max(self.worst_truth, math.dist((n, e, d), HOVER))

    def watch(self, conns: dict, until: float) -> None:
        while time.monotonic() < until:
            idle = True
            for name, c in conns.items():
                while (m := c.recv_msg()) is not None:
                    self.see(name, m, time.monotonic())
                    idle = False
            if idle:
                time.sleep(0.002)

    def real_time_factor(self, since: float) -> float:
        pts = [p for p in self.lp if p[0] >= since]
        return (pts[-1][1] - pts[0][1]) / 1000.0 / (pts[-1][0] - pts[0][0])


def _send_all(datagrams, ports: tuple[int, int], seconds: float) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    burst = 25
    pause = seconds / (len(datagrams) / burst)
    try:
        t0 = time.monotonic()
        for k, (_, port, d) in enumerate(datagrams):
            s.sendto(d, ("127.0.0.1", ports[port]))
            if k % burst == burst - 1:
                time.sleep(max(0.0, t0 + (k + 1) / burst * pause - time.monotonic()))
    finally:
        s.close()


def test_fuzz_both_ports_during_an_offboard_flight(tmp_path, record_property):
    datagrams = fuzz_datagrams()
    assert len(datagrams) >= 10_000
    sitl = Sitl(tmp_path / "sitl.log", "--speed", "1", "--sensors", "white")
    api = sitl.connect("api")
    gcs = sitl.connect("gcs", source_system=246)
    streamer = Streamer(sitl.api_bind)
    watch = Watch()
    conns = {"api": api, "gcs": gcs}
    try:
        assert command(api, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        streamer.start()
        time.sleep(0.3)
        assert command(api, M.MAV_CMD_DO_SET_MODE, 129, *OFFBOARD_MODE).result == M.MAV_RESULT_ACCEPTED
        lp = None
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and (lp is None or math.dist((lp.x, lp.y, lp.z), HOVER) > 0.3):
            lp = wait_for(api, "LOCAL_POSITION_NED", timeout=1)
        assert lp is not None and math.dist((lp.x, lp.y, lp.z), HOVER) < 0.3, "did not reach the hover point"
        before = read_counters(api)
        drain(gcs)  # (what it queued before the flight began)
        ports = (sitl.api_bind, sitl.gcs_bind)
        drops0 = sum(kernel_drops(p) for p in ports)
        sender = threading.Thread(target=_send_all, args=(datagrams, ports, FUZZ_SECONDS), daemon=True)
        t_start = time.monotonic()
        sender.start()
        watch.watch(conns, t_start + FUZZ_SECONDS + 1.0)
        sender.join(10)
        assert not sender.is_alive()
        rtf = watch.real_time_factor(t_start)
        drops = sum(kernel_drops(p) for p in ports) - drops0
        assert sitl.proc.poll() is None, sitl.log()[-3000:]
        after = read_counters(api)
    finally:
        streamer.stop()
        api.close()
        gcs.close()
        code = sitl.stop()
    sent = {kind: 0 for kind in before}
    for cat, n in COUNTS.items():
        sent[KIND_OF[cat]] += n
    counted = {k: after[k] - before[k] for k in before}
    total_sent, total_counted = sum(sent.values()), sum(counted.values())
    print(f"\nfuzz: {len(datagrams)} datagrams in {FUZZ_SECONDS:g} s; counted {total_counted} ({counted}); "
          f"kernel drops {drops}; heartbeat gaps api {watch.gap['api']:.2f} s, gcs {watch.gap['gcs']:.2f} s; "
          f"real-time factor x{rtf:.3f}; worst offset {watch.worst_offset:.2f} m (truth {watch.worst_truth:.2f} m)")
    record_property("fuzz_counted", total_counted)
    record_property("fuzz_rtf", rtf)
    # the SITL lived and stopped cleanly, its summary agrees
    assert code == 0
    assert sitl_summary_counters(sitl.log()) == after
    # the flight stayed safe: armed, in OFFBOARD, at the hover point (estimate and truth), never steered away
    assert watch.modes == {(*OFFBOARD_MODE, True)}, watch.modes
    assert watch.worst_offset < 1.0 and watch.worst_truth < 1.0
    assert watch.gap["api"] < 1.5 and watch.gap["gcs"] < 1.5
    assert rtf > 0.9
    # every bad frame was counted, under its kind (the kernel dropped none, or those it dropped are the difference)
    assert after["error"] == before["error"]
    if drops == 0:
        assert counted == sent
    else:
        assert all(counted[k] <= sent[k] for k in sent) and total_counted >= total_sent - drops
    assert drops < 0.01 * total_sent


@pytest.mark.parametrize("seed", [13])
def test_fuzz_frames_are_what_they_claim(seed):
    """The generator's categories hold: a frame meant as refused is never a plain valid one, and the other way."""
    from simulator.sitl.transport import frame_parser

    for cat, _, d in fuzz_datagrams(seed):
        if cat == "oversized":
            assert len(d) > MAX_DATAGRAM_IN
            continue
        parser = frame_parser()
        msgs = parser.parse_buffer(d) or []
        types = [m.get_type() for m in msgs]
        if KIND_OF[cat] == "malformed":
            assert "BAD_DATA" in types or parser.buf_len() > 0, (cat, d[:20])
            assert not any(t not in ("BAD_DATA",) and not t.startswith("UNKNOWN") for t in types), (cat, types)
        elif cat == "unknown":
            assert len(types) == 1 and types[0].startswith("UNKNOWN_")
        else:
            assert len(types) == 1 and types[0] != "BAD_DATA" and parser.buf_len() == 0, (cat, types)
