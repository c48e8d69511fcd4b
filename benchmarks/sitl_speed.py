"""How fast ``armor-mav sitl`` runs with every default stream on, against the bare simulation.

    .venv/bin/python benchmarks/sitl_speed.py [--sim-seconds 60] [--signing-key FILE]

Measured in one run, on this machine:
  1. bare in-process ``Simulation.step`` (no MAVLink): its real-time factor is the ceiling;
  2. ``armor-mav sitl --speed 1000`` (flat out, armed and taken off to hover at the start) with both
     default links and ground truth on both,
     counting every datagram on two UDP listeners: real-time factor and telemetry rates, plus
     the COMMAND_ACK round trip of a REQUEST_MESSAGE sent every 50 ms during the run (I/O must not
     wait on physics);
  3. ``--speed 20``: does it hold the 20x target.
Prints ratios against real time (1.0) and against the bare simulation.
"""

from __future__ import annotations

import argparse
import select
import socket
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink
from tqdm import tqdm

from armor_mav.ports import free_udp_ports

REPO = Path(__file__).resolve().parents[1]
NAMES = {mid: cls.msgname for mid, cls in mavlink.mavlink_map.items()}


def bare_rtf(sim_seconds: float) -> float:
    from simulator.world import Simulation

    sim = Simulation("x500", seed=1)
    sim.reset(airborne_alt=2.5)  # hovering, as the SITL runs after its takeoff
    n = round(sim_seconds / sim.dt)
    t0 = time.perf_counter()
    sim.step(n)
    wall = time.perf_counter() - t0
    sim.close()
    return sim_seconds / wall


def sitl_run(speed: float, sim_seconds: float, signing_key: str | None = None) -> dict:
    api_bind, api_remote, gcs_bind, gcs_remote = free_udp_ports(4)
    listeners = []
    for port in (api_remote, gcs_remote):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        listeners.append(s)
    cmd = [sys.executable, "-m", "armor_mav.cli", "sitl", "--speed", str(speed), "--duration", str(sim_seconds),
           "--quiet", "--truth-on-companion", "--api-link", f"{api_bind}:{api_remote}",
           "--gcs-link", f"{gcs_bind}:{gcs_remote}"]
    probe = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    if signing_key:
        from simulator.sitl.signing import read_key_file, set_key

        cmd += ["--signing-key", signing_key]
        set_key(probe.signing, read_key_file(signing_key), link_id=5)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)

    def request() -> bytes:  # packed anew each time: a signed frame sent twice is a replay
        return probe.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                         mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0).pack(probe)
    nan = float("nan")
    fly = [probe.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(probe),
           probe.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, *[nan] * 7).pack(probe)]
    counts = [Counter(), Counter()]
    first = last = None
    max_ms = 0
    rtts, sent_at = [], None
    next_probe = 0.0
    while proc.poll() is None:
        ready, _, _ = select.select(listeners, [], [], 0.05)
        now = time.perf_counter()
        for i, s in enumerate(listeners):
            if s not in ready:
                continue
            while True:
                try:
                    data = s.recv(2048)
                except BlockingIOError:
                    break
                off = 0
                while off + 12 <= len(data) and data[off] == 0xFD:  # several frames per datagram
                    plen = data[off + 1]
                    mid = data[off + 7] | data[off + 8] << 8 | data[off + 9] << 16
                    counts[i][mid] += 1
                    if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
                        payload = data[off + 10:off + 10 + plen] + bytes(4)  # MAVLink 2 drops trailing zeros
                        max_ms = max(max_ms, int.from_bytes(payload[:4], "little"))
                    if i == 0 and mid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK and sent_at is not None:
                        rtts.append(now - sent_at)
                        sent_at = None
                    off += 12 + plen + (13 if data[off + 2] & 1 else 0)
                first = first or now
                last = now
        if first is not None and fly:  # arm and take off: the run is a hover, like the bare reference
            for f in fly:
                listeners[0].sendto(f, ("127.0.0.1", api_bind))
            fly = []
        if first is not None and now >= next_probe and sent_at is None:
            listeners[0].sendto(request(), ("127.0.0.1", api_bind))
            sent_at, next_probe = now, now + 0.05
    out = proc.stdout.read()
    for s in listeners:
        s.close()
    wall = (last - first) if first and last else float("nan")
    summary = next((ln for ln in out.splitlines() if "sitl stopped" in ln), out[-300:])
    return {"speed": speed, "wall": wall, "sim": max_ms / 1000.0, "rtf": (max_ms / 1000.0) / wall,
            "counts": counts, "rtts": rtts, "summary": summary}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=60.0)
    ap.add_argument("--signing-key", metavar="FILE", help="run the SITL with MAVLink 2 signing (and sign the probes)")
    args = ap.parse_args()
    with tqdm(total=3, desc="sitl benchmark", unit="phase") as bar:
        bare = bare_rtf(min(args.sim_seconds, 30.0))
        bar.update()
        flat = sitl_run(1000.0, args.sim_seconds, args.signing_key)
        bar.update()
        x20 = sitl_run(20.0, min(args.sim_seconds, 30.0), args.signing_key)
        bar.update()
    print(f"\nbare Simulation.step, hovering (no MAVLink): x{bare:6.1f} real time")
    for r in (flat, x20):
        print(f"sitl --speed {r['speed']:<6g} all streams: x{r['rtf']:6.1f} real time "
              f"({r['sim']:.1f} s simulated in {r['wall']:.2f} s wall); ratio vs bare {r['rtf'] / bare:.2f}")
        print(f"    sitl's own summary: {r['summary']}")
    for i, name in enumerate(("api (onboard profile)", "gcs (normal profile)")):
        c, sim = flat["counts"][i], flat["sim"]
        total = sum(c.values())
        print(f"\n{name} link, flat out: {total} messages = {total / sim:.0f} per simulated s, "
              f"{total / flat['wall']:.0f} per wall s")
        for mid, n in sorted(c.items(), key=lambda kv: -kv[1]):
            print(f"    {NAMES.get(mid, mid):24s} {n / sim:7.1f} Hz simulated")
    if flat["rtts"]:
        ms = sorted(1000 * t for t in flat["rtts"])
        print(f"\nCOMMAND_ACK round trip while flat out ({len(ms)} probes): median {statistics.median(ms):.2f} ms, "
              f"p99 {ms[int(0.99 * (len(ms) - 1))]:.2f} ms, max {ms[-1]:.2f} ms")
    print(f"\ntarget 20x real time: {'met' if flat['rtf'] >= 20 else 'NOT met'} (x{flat['rtf']:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
