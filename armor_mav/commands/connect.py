"""``armor-mav connect``: fly a MAVLink vehicle with a controller (the companion daemon)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tomllib
from pathlib import Path

EPILOG = """\
exit status: 0 mission done / stopped by Ctrl-C or SIGTERM (vehicle handed back in HOLD, or LAND
with --land-at-end), 1 internal error, 2 bad input or refused to start, 3 link lost (the
autopilot's offboard-loss failsafe takes over), 4 yielded to a pilot who changed the mode,
5 as 0 but the flight log failed on the way (disk full, I/O error: logging stopped, the flight
went on, STATUSTEXT "ARMOR: logging stopped"), 6 the autopilot rebooted (its frame sequence or
clock started again: the daemon stopped commanding, nothing handed back).
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("connect", help="companion daemon: fly a MAVLink autopilot with a controller",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("url", nargs="?", default="udpin:127.0.0.1:14540",
                   help="pymavlink connection string: udpin:HOST:PORT (default udpin:127.0.0.1:14540, PX4's "
                        "offboard link), udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyACM0,921600")
    p.add_argument("--sysid", type=int, help="fly this autopilot system id (default: the first one heard)")
    p.add_argument("--controller", default="pid", help="controller name (armor, baseline-rl, rarl, hrp, pid, ...)")
    p.add_argument("--weights-dir", help="load learned controllers' weights from here instead of the package")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--goal", help="goal N,E,D in local NED metres (D negative is up), default 0,0,-5")
    g.add_argument("--mission", help="TOML or JSON file: waypoints = [[N,E,D], ...], optional acceptance_radius")
    p.add_argument("--takeoff", type=float, metavar="ALT", help="arm and take off to ALT metres first")
    p.add_argument("--carrot", type=float, metavar="M",
                   help="fly far goals behind a lookahead carrot M metres ahead (armor_mav/carrot.py): the learned "
                        "controllers were trained on goals 5-20 m away; default off")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="control rate (default 30, the contract's); learned controllers step only at 30 Hz, "
                        "pid flies at 2-200 Hz")
    p.add_argument("--log-dir", default="logs", help="where flight logs (MCAP) go; '' disables logging")
    p.add_argument("--log-max-mb", type=float, metavar="MB",
                   help="when a log reaches MB megabytes, close it and go on in NAME-part2.mcap, -part3 ...")
    p.add_argument("--tlog", metavar="FILE", help="also write every MAVLink frame received and sent to FILE, as the "
                                                  "telemetry log ground stations and MAVProxy read (needs --log-dir)")
    p.add_argument("--exit-at-goal", action="store_true", help="stop (and hand back) once the last goal is reached")
    p.add_argument("--fly-for", type=float, metavar="S", help="stop (and hand back) after S seconds in control")
    p.add_argument("--alert-threshold", type=float, default=0.6,
                   help="attack probability that raises an alert once held for a second (default 0.6)")
    p.add_argument("--land-at-end", action="store_true", help="hand back in LAND instead of HOLD")
    p.add_argument("--acceptance-radius", type=float, default=None, help="metres from a waypoint that count as there")
    p.add_argument("--fence-radius", type=float, default=100.0, help="geofence radius around the origin (m)")
    p.add_argument("--fence-alt", type=float, default=60.0, help="geofence ceiling (m)")
    p.add_argument("--discover-timeout", type=float, default=30.0, help="seconds to wait for the autopilot")
    p.add_argument("--ready-timeout", type=float, default=120.0, metavar="S",
                   help="seconds, from discovery, that a booting autopilot may take to give a position estimate "
                        "and accept arming (its pre-arm refusals are shown; default 120)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: sign everything sent with the key in FILE ('armor-mav key new FILE')")
    p.add_argument("--require-signed", action="store_true",
                   help="with --signing-key: drop (and count) telemetry that is not signed with the key")
    p.add_argument("--realtime", action="store_true", help="run at real-time priority (SCHED_FIFO) if allowed")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def parse_ned(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(abs(v) < 1e6 for v in vals):
        raise ValueError(f"bad goal {text!r}: expected N,E,D in metres, e.g. 10,0,-5")
    return vals  # type: ignore[return-value]


def load_mission(path: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such mission file: {path}")
    try:
        data = json.loads(p.read_text()) if p.suffix == ".json" else tomllib.loads(p.read_text())
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"mission file {path}: {e}") from e
    wps = data.get("waypoints")
    if not isinstance(wps, list) or not wps:
        raise ValueError(f"mission file {path}: needs waypoints = [[N,E,D], ...]")
    out = []
    for w in wps:
        if not (isinstance(w, list) and len(w) == 3 and all(isinstance(v, (int, float)) for v in w)):
            raise ValueError(f"mission file {path}: waypoint {w!r} is not [N, E, D]")
        out.append(tuple(float(v) for v in w))
    return {"waypoints": out, "acceptance_radius": data.get("acceptance_radius")}


def run(args: argparse.Namespace) -> int:
    from armor_mav.daemon.alerts import AlertConfig
    from armor_mav.daemon.config import DaemonConfig
    from armor_mav.daemon.connection import LinkSigning, parse_url
    from armor_mav.daemon.controller_adapter import describe, is_learned, load
    from armor_mav.daemon.safety import SafetyConfig
    from armor_mav.daemon.service import realtime_priority, run_daemon
    from armor_mav.observation import CONTROL_HZ

    url = parse_url(args.url)
    if args.require_signed and not args.signing_key:
        raise ValueError("--require-signed needs --signing-key FILE")
    if args.signing_key:
        from armor_mav.signing_key import read_key_file

        url = dataclasses.replace(url, signing=LinkSigning(read_key_file(args.signing_key), args.require_signed))
    radius = args.acceptance_radius
    if args.mission:
        m = load_mission(args.mission)
        waypoints = m["waypoints"]
        radius = radius if radius is not None else m["acceptance_radius"]
    else:
        waypoints = [parse_ned(args.goal or "0,0,-5")]
    rate = args.rate if args.rate is not None else CONTROL_HZ
    if not 2.0 <= rate <= 200.0:
        raise ValueError(f"--rate {rate} out of range (2..200 Hz; PX4 needs more than 2 Hz)")
    if rate != CONTROL_HZ and is_learned(args.controller):
        raise ValueError(f"--rate {rate:g}: {args.controller} was trained with a fixed {CONTROL_HZ:g} Hz step and "
                         f"flies only at {CONTROL_HZ:g} Hz (pid flies at any rate)")
    if args.takeoff is not None and not 0.5 <= args.takeoff <= 100.0:
        raise ValueError(f"--takeoff {args.takeoff} out of range (0.5..100 m)")
    if args.log_dir:
        log_dir = Path(args.log_dir)
        try:
            log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"cannot create --log-dir {log_dir}: {e.strerror or e}") from None
        if not os.access(log_dir, os.W_OK):
            raise ValueError(f"--log-dir {log_dir} is not writable")
    if args.tlog:
        if not args.log_dir:
            raise ValueError("--tlog is written beside the flight log: it needs --log-dir")
        if Path(args.tlog).exists():
            raise ValueError(f"--tlog {args.tlog} exists; a telemetry log is never overwritten")
    if args.log_max_mb is not None and not (math.isfinite(args.log_max_mb) and args.log_max_mb > 0):
        raise ValueError(f"--log-max-mb {args.log_max_mb} must be a positive number of megabytes")
    fence = SafetyConfig(fence_radius=args.fence_radius, fence_max_alt=args.fence_alt)
    for i, (n, e, d) in enumerate(waypoints):
        if math.hypot(n, e) > fence.fence_radius or not fence.fence_min_alt <= -d <= fence.fence_max_alt:
            raise ValueError(f"goal {i + 1} ({n:g},{e:g},{d:g}) is outside the geofence (radius "
                             f"{fence.fence_radius:g} m, altitude {fence.fence_min_alt:g}-{fence.fence_max_alt:g} m; "
                             "D is negative up)")
    ctrl = load(args.controller, args.weights_dir)
    if args.carrot is not None:
        if not (math.isfinite(args.carrot) and args.carrot > 0):
            raise ValueError(f"--carrot {args.carrot} must be a positive number of metres")
        from armor_mav.carrot import Carrot

        ctrl = Carrot(ctrl, args.carrot, min(5.0, args.carrot / 3.0))
    if not 0.0 < args.alert_threshold <= 1.0:
        raise ValueError(f"--alert-threshold {args.alert_threshold} out of range (0..1]")
    if args.fly_for is not None and args.fly_for <= 0:
        raise ValueError("--fly-for must be positive")
    if not (math.isfinite(args.ready_timeout) and args.ready_timeout > 0):
        raise ValueError(f"--ready-timeout {args.ready_timeout} must be a positive number of seconds")
    if args.sysid is not None and not 1 <= args.sysid <= 255:
        raise ValueError(f"--sysid {args.sysid} out of range (1..255)")
    cfg = DaemonConfig(url=url, controller=args.controller, sysid=args.sysid, waypoints=waypoints,
                       acceptance_radius=float(radius) if radius is not None else 1.0,
                       takeoff_alt=args.takeoff, rate_hz=rate, log_dir=Path(args.log_dir) if args.log_dir else None,
                       exit_at_goal=args.exit_at_goal, land_at_end=args.land_at_end, fly_for_s=args.fly_for,
                       alerts=AlertConfig(threshold=args.alert_threshold, clear=min(0.4, args.alert_threshold)),
                       discover_timeout_s=args.discover_timeout, ready_timeout_s=args.ready_timeout,
                       log_max_bytes=int(args.log_max_mb * 1e6) if args.log_max_mb else None,
                       tlog=Path(args.tlog) if args.tlog else None,
                       safety=fence,
                       verbose=not args.quiet)
    if args.realtime:
        msg = realtime_priority()
        if not args.quiet:
            print(f"[armor] {msg}", file=sys.stderr)
    code, summary = run_daemon(cfg, ctrl, describe(args.controller, args.weights_dir))
    print(json.dumps(summary))
    return code
