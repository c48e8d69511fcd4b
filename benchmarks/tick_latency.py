"""Tick latency of ``armor-mav connect``: telemetry received -> setpoint sent, and CPU use.

Flies the real ``armor-mav sitl`` (a subprocess, real time) with the daemon running in this
process, pinned to one core, torch on one thread, the controller keeping its full history.
Latency is measured inside the daemon from the moment the datagram that completes a tick
(LOCAL_POSITION_NED + ATTITUDE of one instant) is read off the socket to the return of the
``sendto`` that carries the setpoint. References measured in the same run:

* ``send``: bare pymavlink encode + sendto of SET_POSITION_TARGET_LOCAL_NED to a receiver
  process blocked in recv, at the control rate (what any daemon pays to get a setpoint out);
* ``act``: the controller alone at the control rate.

    .venv/bin/python benchmarks/tick_latency.py [--controller armor] [--seconds 20] [--weights-dir DIR]
        [--signing-key FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from armor_mav.daemon.config import DaemonConfig  # noqa: E402
from armor_mav.daemon.connection import LinkSigning, MavlinkConnection, parse_url  # noqa: E402
from armor_mav.daemon.controller_adapter import fast_act, load  # noqa: E402
from armor_mav.daemon.phases import ACTIVE  # noqa: E402
from armor_mav.daemon.sender import position_target  # noqa: E402
from armor_mav.daemon.service import Daemon, realtime_priority  # noqa: E402
from armor_mav.launcher import SitlProcess  # noqa: E402
from armor_mav.observation import CONTROL_HZ, HISTORY_LEN  # noqa: E402
from armor_mav.signing_key import read_key_file  # noqa: E402

RECEIVER = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    s.recv(512)
"""


def pct(x) -> tuple[float, float]:
    a = np.asarray(x, dtype=float)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


# SET_POSITION_TARGET_LOCAL_NED carrying a position only (velocity, acceleration and yaw rate ignored)


def pin(core: int) -> str:
    try:
        os.sched_setaffinity(0, {core})
        return f"pinned to core {core}"
    except (AttributeError, OSError):
        return "not pinned"


def ref_send(n: int, signing: LinkSigning | None = None) -> list[float]:
    """Bare pymavlink encode + send to a receiver process, at the control rate."""
    rx = subprocess.Popen([sys.executable, "-c", RECEIVER], stdout=subprocess.PIPE, text=True)
    port = int(rx.stdout.readline())
    url = parse_url(f"udpout:127.0.0.1:{port}")
    link = MavlinkConnection(dataclasses.replace(url, signing=signing))
    out = []
    for i in tqdm(range(n), desc="reference: encode+send", leave=False):
        t = time.perf_counter()
        link.send(position_target(link.mav, i, 1, np.array([1.0, 2.0, -3.0])))
        out.append((time.perf_counter() - t) * 1e6)
        time.sleep(1.0 / CONTROL_HZ)
    link.close()
    rx.kill()
    rx.wait()
    return out


def ref_act(ctrl, n: int) -> list[float]:
    """The controller alone at the control rate, after filling its history."""
    rng = np.random.default_rng(0)
    ctrl.reset()
    act = fast_act(ctrl)  # as the daemon calls it
    for _ in range(HISTORY_LEN):
        act(rng.normal(size=12).astype(np.float32))
    out = []
    for _ in tqdm(range(n), desc="reference: controller.act", leave=False):
        o = rng.normal(size=12).astype(np.float32)
        t = time.perf_counter()
        act(o)
        out.append((time.perf_counter() - t) * 1e6)
        time.sleep(1.0 / CONTROL_HZ)
    return out


def fly_daemon_against_sitl(ctrl, name: str, seconds: float, log_dir: Path, signing_key: str | None = None) -> dict:
    """The in-process daemon flying a real-time ``armor-mav sitl`` (on core 1); latencies of the measured ticks."""
    usage: dict = {}

    async def measure(d: Daemon) -> None:
        while d.phase != ACTIVE and d.stop_request is None:
            await asyncio.sleep(0.02)
        r0, w0, n0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic(), d.ticks
        with tqdm(total=int(seconds), desc=f"flying {name}", unit="s", leave=False) as bar:
            for _ in range(int(seconds)):
                await asyncio.sleep(1.0)
                bar.update(1)
        r1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        usage.update(cpu_s=(r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime), wall_s=w1 - w0,
                     ticks=d.ticks - n0, first_tick=n0)
        d.request_stop(0, "benchmark done")

    async def run_daemon_measuring(d: Daemon) -> int:
        task = asyncio.create_task(measure(d))
        code = await d.run()
        task.cancel()
        return code

    extra = ["--signing-key", signing_key] if signing_key else []
    signing = LinkSigning(read_key_file(signing_key), require_signed=True) if signing_key else None
    with SitlProcess(quiet=True, cwd=REPO, extra_args=extra) as sitl:
        _pin_child(sitl.pid, 1)
        url = dataclasses.replace(parse_url(sitl.connect_url), signing=signing)
        cfg = DaemonConfig(url=url, controller=name, waypoints=[(15.0, 5.0, -5.0)],
                           takeoff_alt=3.0, log_dir=log_dir, verbose=False)
        d = Daemon(cfg, ctrl)
        code = asyncio.run(run_daemon_measuring(d))
    if code != 0:
        raise SystemExit(f"flight failed: {d.summary}")
    sl = slice(usage["first_tick"], usage["first_tick"] + usage["ticks"])
    return {"latency": d.latencies_us[sl], "compute": d.compute_us[sl], **usage}


def _pin_child(pid: int, core: int) -> None:
    try:
        if os.cpu_count() and os.cpu_count() > 1:
            os.sched_setaffinity(pid, {core})
    except (AttributeError, OSError):
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="armor")
    ap.add_argument("--weights-dir")
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds of offboard flight measured")
    ap.add_argument("--realtime", action="store_true", help="run the daemon at SCHED_FIFO priority")
    ap.add_argument("--log-dir", default="/tmp/armor-bench-logs")
    ap.add_argument("--signing-key", metavar="FILE",
                    help="MAVLink 2 signing on both sides (sitl --signing-key, connect --require-signed)")
    args = ap.parse_args()
    where = pin(0)
    if args.realtime:
        where += ", " + realtime_priority()
    ctrl = load(args.controller, args.weights_dir)
    n_ref = int(min(args.seconds, 10) * CONTROL_HZ)
    send = ref_send(n_ref, LinkSigning(read_key_file(args.signing_key)) if args.signing_key else None)
    act = ref_act(ctrl, n_ref)
    f = fly_daemon_against_sitl(ctrl, args.controller, args.seconds, Path(args.log_dir), args.signing_key)
    s50, s99 = pct(send)
    a50, a99 = pct(act)
    t50, t99 = pct(f["latency"])
    rate = f["ticks"] / f["wall_s"]
    print(f"daemon {where}, torch 1 thread, controller {args.controller} (history {HISTORY_LEN}), "
          f"{f['ticks']} ticks at {rate:.1f} Hz against armor-mav sitl (real time)")
    print(f"{'':28s}{'p50 us':>10s}{'p99 us':>10s}")
    print(f"{'reference: encode+send':28s}{s50:10.0f}{s99:10.0f}")
    print(f"{'reference: controller.act':28s}{a50:10.0f}{a99:10.0f}")
    print(f"{'tick: telemetry -> setpoint':28s}{t50:10.0f}{t99:10.0f}")
    o50, o99 = pct(np.asarray(f["latency"]) - np.asarray(f["compute"]))
    c50, c99 = pct(f["compute"])
    print(f"{'  of which controller.act':28s}{c50:10.0f}{c99:10.0f}")
    print(f"{'  of which the rest':28s}{o50:10.0f}{o99:10.0f}")
    print(f"tick / (send + act): p50 {t50 / (s50 + a50):.2f}x, p99 {t99 / (s99 + a99):.2f}x; "
          f"target p99 <= 2000 us: {'met' if t99 <= 2000 else 'NOT met'}")
    print(f"daemon CPU at {rate:.0f} Hz: {100 * f['cpu_s'] / f['wall_s']:.1f}% of one core "
          "(control, MAVLink parsing of all streams, MCAP logging)")


if __name__ == "__main__":
    main()
