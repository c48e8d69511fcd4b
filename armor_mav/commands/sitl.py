"""``armor-mav sitl``: the PyBullet simulator behind a MAVLink front that clients fly like PX4 SITL."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("sitl", help="run the simulator as a PX4-like (UDP) or ArduCopter-like (TCP) SITL on 127.0.0.1",
                       description="PX4 links: API/companion binds 14580 and sends to 127.0.0.1:14540; ground "
                                   "station binds 18570 and sends to 127.0.0.1:14550. --dialect ardupilot: TCP "
                                   "serial ports 5760, 5762, 5763. See simulator/sitl/README.md and docs/design.md.")
    s.add_argument("--dialect", choices=("px4", "ardupilot"), default="px4",
                   help="the MAVLink front: px4 (default, UDP) or ardupilot (ArduCopter on TCP serial ports)")
    s.add_argument("--tcp-port", type=int, default=5760, metavar="PORT",
                   help="ardupilot: the first serial port (default 5760; the others are PORT+2 and PORT+3)")
    s.add_argument("--no-wait", action="store_true",
                   help="ardupilot: start the simulation at once, not when the first client connects")
    s.add_argument("--airframe", default="x500", help="airframe name or TOML path (default x500)")
    timing = s.add_mutually_exclusive_group()
    timing.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    timing.add_argument("--lockstep", action="store_true",
                        help="advance simulated time only as setpoints arrive (one --lockstep-period each)")
    s.add_argument("--lockstep-period", type=float, default=1.0 / 30.0,
                   help="simulated seconds granted per setpoint in --lockstep (default 1/30)")
    s.add_argument("--lockstep-timeout", type=float, default=0.5,
                   help="wall seconds without setpoints before --lockstep free-runs at real time; 0 = wait forever")
    s.add_argument("--scenario", help="attack scenario TOML (the simulator's format)")
    s.add_argument("--home", default=None, help="LAT,LON,ALT of the local origin (default 47.397742,8.545594,488.0)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--injection", choices=("estimator", "observation"), default="estimator",
                   help='where attacks act (docs/design.md, "Where attacks act"); default estimator')
    s.add_argument("--sensors", choices=("realistic", "white"), default="realistic",
                   help="sensor error model (simulator/README.md): realistic (default: wandering GPS, IMU biases, flow "
                        "errors and dropouts) or white (white noise only, the earlier model)")
    s.add_argument("--api-link", default="14580:14540", metavar="BIND:REMOTE",
                   help="companion/offboard link ports (default 14580:14540)")
    s.add_argument("--gcs-link", default="18570:14550", metavar="BIND:REMOTE",
                   help="ground-station link ports (default 18570:14550); 'off' disables it")
    s.add_argument("--link", action="append", default=[], metavar="BIND:REMOTE[:onboard|normal]",
                   help="an extra link (repeatable); onboard streams by default, normal adds ground truth")
    s.add_argument("--truth-on-companion", action="store_true",
                   help="also publish ground truth (HIL_STATE_QUATERNION, ATK_STATE) on the API link "
                        "(ardupilot: on the first serial port, beside SIMSTATE)")
    s.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    s.add_argument("--boot-delay", type=float, default=None, metavar="S",
                   help="boot like a real autopilot: no position estimate for the first S simulated seconds, "
                        "arming refused until 2 S (PX4) or 43/21 S (ArduPilot); default 0 for px4, ready at once, "
                        "and 21 for ardupilot, as measured")
    s.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: sign everything sent and refuse unsigned commands, setpoints, "
                        "parameter sets and mode changes (key file from 'armor-mav key new FILE')")
    s.add_argument("--quiet", action="store_true", help="do not print events")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import signal

    import simulator.quiet_pybullet  # noqa: F401  (pybullet without its stderr banner)
    from armor_mav.cli import UserError
    from armor_mav.signing_key import read_key_file
    from simulator.sitl import DEFAULT_HOME, LinkSpec, SitlConfig, SitlServer, parse_link
    from simulator.sitl.ardupilot_boot import MEASURED_ORIGIN_S
    from simulator.sitl.geo import parse_home
    from simulator.sitl.server import stdout_log
    from simulator.sitl.tcp_link import serial_links

    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration must be positive, got {args.duration}")
    key = read_key_file(args.signing_key) if args.signing_key else None  # ValueError: a one-line error
    ardupilot = args.dialect == "ardupilot"
    if ardupilot:
        if not 1 <= args.tcp_port <= 65532:
            raise UserError(f"--tcp-port must be in 1..65532, got {args.tcp_port}")
        links = list(serial_links(args.tcp_port, args.truth_on_companion))
    else:
        api = parse_link(args.api_link, "api")
        links = [LinkSpec(api.bind_port, api.remote_port, "onboard", args.truth_on_companion, "api")]
        if args.gcs_link != "off":
            g = parse_link(args.gcs_link, "gcs", "normal")
            links.append(LinkSpec(g.bind_port, g.remote_port, "normal", True, "gcs"))
        for i, text in enumerate(args.link):
            links.append(parse_link(text, f"extra{i + 1}"))
    boot_delay = args.boot_delay if args.boot_delay is not None else (MEASURED_ORIGIN_S if ardupilot else 0.0)
    cfg = SitlConfig(airframe=args.airframe, speed=args.speed, lockstep=args.lockstep,
                     lockstep_period=args.lockstep_period, lockstep_timeout=args.lockstep_timeout,
                     scenario=args.scenario, home=parse_home(args.home) if args.home else DEFAULT_HOME,
                     seed=args.seed, injection=args.injection, sensors=args.sensors, links=tuple(links),
                     duration=args.duration,
                     log=None if args.quiet else stdout_log, signing_key=key, boot_delay=boot_delay,
                     dialect=args.dialect, wait_for_client=ardupilot and not args.no_wait)
    server = SitlServer(cfg)

    def stop(signum, frame) -> None:
        server.request_stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    timing = "lockstep" if args.lockstep else f"speed x{args.speed:g}"
    if ardupilot:
        ports = "ardupilot, TCP " + ", ".join(f"{lk.name} {lk.bind_port}" for lk in links)
        if cfg.wait_for_client:
            ports += f"; waiting for a client on tcp:127.0.0.1:{links[0].bind_port}"
    else:
        ports = ", ".join(f"{lk.name} {lk.bind_port}->{lk.remote_port}{' +truth' if lk.truth else ''}" for lk in links)
    signed = "; MAVLink 2 signing on" if key else ""
    print(f"armor-mav sitl ready: {args.airframe}, {timing}, seed {args.seed}, home {cfg.home.lat:.6f},"
          f"{cfg.home.lon:.6f},{cfg.home.alt:.1f}; links {ports}{signed}", flush=True)
    try:
        server.run()
    finally:
        print(f"armor-mav sitl stopped: {server.summary()}", flush=True)
        server.close()
    return 0
