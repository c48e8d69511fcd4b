"""Start ``armor-mav sitl`` and ``armor-mav connect`` as subprocesses, side by side on loopback.

One place for what the demo, the ``--mavlink`` campaigns, the benchmarks and the tests all do:
pick free UDP ports on 127.0.0.1, start the SITL, wait until it says it is ready, fly it with
``connect``, stop the SITL. Both run through the command line (``python -m armor_mav.cli``), exactly
as a user would start them, so this module imports neither the simulator nor the daemon.

    with SitlProcess(lockstep=True, lockstep_timeout=0, truth_on_companion=True, quiet=True) as sitl:
        run = run_connect(sitl, "armor", goal=(20, 0, -5), takeoff=5, fly_for=35, log_dir=Path("logs"))
    log = run.flight_log()
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from armor_mav.ports import free_tcp_base, free_udp_ports

READY_LINE = "armor-mav sitl ready"  # what ``armor-mav sitl`` prints once its sockets are bound


class LaunchError(RuntimeError):
    """A launched process failed; the message carries its own last words."""


def cli_command(*args: str) -> list[str]:
    """``armor-mav ARGS`` run by this interpreter (the same environment as the caller)."""
    return [sys.executable, "-m", "armor_mav.cli", *args]


def child_env() -> dict[str, str]:
    """The caller's environment, unbuffered so that every line reaches the output file as it is printed."""
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def last_line(text: str) -> str:
    """The last non-empty line of ``text`` (a CLI's one-line error, or a traceback's verdict)."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[-1] if lines else "no output"


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM it when the thread that started it dies."""
    if _LIBC is not None:
        _LIBC.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


_LIBC = _libc()
PREEXEC = _die_with_parent if _LIBC is not None else None


def stop_process(proc: subprocess.Popen, grace_s: float = 10.0, sig: int = signal.SIGTERM) -> int:
    """Ask ``proc`` to stop with ``sig``, kill it if it is still there after ``grace_s``; its exit status."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def sitl_command(api_link: tuple[int, int] | None, gcs_link: tuple[int, int] | None, *, lockstep: bool = False,
                 lockstep_timeout: float | None = None, scenario: str | Path | None = None, seed: int | None = None,
                 injection: str | None = None, truth_on_companion: bool = False, quiet: bool = False,
                 extra_args: Sequence[str] = (), tcp_port: int | None = None) -> list[str]:
    """The ``armor-mav sitl`` command line; an option left at None/False is not passed (the SITL's default).
    With ``tcp_port`` it is the ArduPilot dialect on that first serial port (the UDP links do not apply)."""
    if tcp_port is not None:
        args = ["sitl", "--dialect", "ardupilot", "--tcp-port", str(tcp_port)]
    else:
        assert api_link is not None
        args = ["sitl", "--api-link", f"{api_link[0]}:{api_link[1]}",
                "--gcs-link", f"{gcs_link[0]}:{gcs_link[1]}" if gcs_link else "off"]
    if lockstep:
        args.append("--lockstep")
    if lockstep_timeout is not None:
        args += ["--lockstep-timeout", f"{lockstep_timeout:g}"]
    if scenario is not None:
        args += ["--scenario", str(scenario)]
    if seed is not None:
        args += ["--seed", str(seed)]
    if injection is not None:
        args += ["--injection", injection]
    if truth_on_companion:
        args.append("--truth-on-companion")
    if quiet:
        args.append("--quiet")
    return cli_command(*args, *extra_args)


class SitlProcess:
    """A running ``armor-mav sitl`` on free 127.0.0.1 ports; a context manager that stops it on exit.

    The API (companion) link binds ``api_bind`` and sends to ``api_remote``, where ``connect`` listens
    (``connect_url``); with ``gcs_link`` a ground-station link ``gcs_bind -> gcs_remote`` as well.
    Everything the SITL prints (stdout and stderr) goes to ``output`` (by default a temporary file,
    removed on stop), a file rather than a pipe so that a SITL nobody reads never blocks on a full
    pipe. :meth:`start` returns once the SITL has printed :data:`READY_LINE` and raises
    :class:`LaunchError` with the SITL's own last line if it exits or stays silent instead.

    Arguments (None/False: the SITL's own default):

    - ``lockstep``: simulated time advances only as setpoints arrive, so the outcome does not depend
      on the machine's speed.
    - ``lockstep_timeout``: wall seconds without a setpoint before a lockstep SITL free-runs at real
      time. The SITL's default suits a person at a ground station, and it lets the SITL idle on the
      ground while ``connect`` starts. 0 waits for setpoints forever, so that the simulated flight
      does not depend on how long ``connect`` takes to start: the campaigns pass 0.
    - ``scenario``, ``seed``, ``injection``, ``truth_on_companion``, ``quiet``: the SITL's flags.
    - ``extra_args``: further ``armor-mav sitl`` arguments, verbatim.
    - ``cwd``: the SITL's working directory (relative paths in the arguments resolve against it).
    - ``dialect``: ``ardupilot`` runs the ArduCopter front on free TCP ports (``tcp_port`` and +2, +3), which
      waits for its first client; ``gcs_link`` does not apply (SIMSTATE is on every port), and ``truth_on_companion``
      adds the full ground-truth channel on the first port.
    - ``die_with_parent``: SIGTERM the SITL when the thread that started it dies (Linux), as a campaign
      worker wants: a killed worker then leaves no lockstep SITL behind.
    """

    def __init__(self, *, lockstep: bool = False, lockstep_timeout: float | None = None,
                 scenario: str | Path | None = None, seed: int | None = None, injection: str | None = None,
                 truth_on_companion: bool = False, quiet: bool = False, gcs_link: bool = False,
                 extra_args: Sequence[str] = (), output: Path | None = None, cwd: Path | None = None,
                 ready_timeout_s: float = 30.0, dialect: str = "px4", die_with_parent: bool = False) -> None:
        self.dialect = dialect
        self.die_with_parent = die_with_parent
        self.tcp_port: int | None = None
        self.api_bind = self.api_remote = self.gcs_bind = self.gcs_remote = None
        if dialect == "ardupilot":  # TCP serial ports, truth (SIMSTATE) on each
            self.tcp_port = free_tcp_base()
        else:
            ports = free_udp_ports(4 if gcs_link else 2)
            self.api_bind, self.api_remote = ports[0], ports[1]
            if gcs_link:
                self.gcs_bind, self.gcs_remote = ports[2], ports[3]
        self.command = sitl_command(None if self.api_bind is None else (self.api_bind, self.api_remote),
                                    None if self.gcs_bind is None else (self.gcs_bind, self.gcs_remote),
                                    lockstep=lockstep, lockstep_timeout=lockstep_timeout, scenario=scenario,
                                    seed=seed, injection=injection, truth_on_companion=truth_on_companion,
                                    quiet=quiet, extra_args=extra_args, tcp_port=self.tcp_port)
        self._temporary = output is None
        self.output_path: Path | None = None if output is None else Path(output)  # a temporary file: set by start()
        self.cwd = cwd
        self.ready_timeout_s = ready_timeout_s
        self.proc: subprocess.Popen | None = None
        self._out = None
        self._final_output: str | None = None

    @property
    def connect_url(self) -> str:
        """Where ``armor-mav connect`` reaches this SITL: its API link, or (ArduPilot) its first serial port."""
        if self.tcp_port is not None:
            return f"tcp:127.0.0.1:{self.tcp_port}"
        return f"udpin:127.0.0.1:{self.api_remote}"

    @property
    def pid(self) -> int:
        assert self.proc is not None, "not started"
        return self.proc.pid

    def output(self) -> str:
        """Everything the SITL printed so far (after :meth:`stop`: all it printed)."""
        if self._final_output is not None:
            return self._final_output
        return self.output_path.read_text() if self.output_path and self.output_path.exists() else ""

    def start(self) -> SitlProcess:
        """Start the SITL and wait for its readiness line."""
        if self._temporary:
            fd, name = tempfile.mkstemp(prefix="armor-sitl-", suffix=".log")
            os.close(fd)
            self.output_path = Path(name)
        self._out = open(self.output_path, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(self.command, stdout=self._out, stderr=subprocess.STDOUT, cwd=self.cwd,
                                     env=child_env(), preexec_fn=PREEXEC if self.die_with_parent else None)
        deadline = time.monotonic() + self.ready_timeout_s
        while READY_LINE not in self.output():
            if self.proc.poll() is not None:
                code = self.proc.returncode
                self.stop()
                raise LaunchError(f"armor-mav sitl exited with {code}: {last_line(self.output())}")
            if time.monotonic() > deadline:
                self.stop()
                raise LaunchError(f"armor-mav sitl not ready after {self.ready_timeout_s:g} s: "
                                  f"{last_line(self.output())}")
            time.sleep(0.05)
        return self

    def stop(self) -> int | None:
        """SIGTERM, then kill after 10 s; the exit status (None if never started). Safe to call twice."""
        if self.proc is None:
            return None
        code = stop_process(self.proc)
        if self._out is not None and not self._out.closed:
            self._out.close()
            if self._temporary:
                self._final_output = self.output()
                self.output_path.unlink(missing_ok=True)
        return code

    def __enter__(self) -> SitlProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def connect_command(url: str, controller: str, *, goal: Sequence[float], takeoff: float | None = None,
                    fly_for: float | None = None, log_dir: Path | None = None, weights_dir: str | Path | None = None,
                    quiet: bool = True, extra_args: Sequence[str] = ()) -> list[str]:
    """The ``armor-mav connect`` command line.

    The goal is written ``--goal=N,E,D``, which parses whatever the sign of N. Numbers are written
    with fixed decimals (goal 0.1 mm, take-off altitude and flight time 1 mm / 1 ms): the daemon
    flies to the numbers it parses, so these decimals are part of a MAVLink campaign's results.
    """
    args = ["connect", url, "--controller", controller, "--goal=" + ",".join(f"{float(v):.4f}" for v in goal)]
    if takeoff is not None:
        args += ["--takeoff", f"{takeoff:.3f}"]
    if fly_for is not None:
        args += ["--fly-for", f"{fly_for:.3f}"]
    if log_dir is not None:
        args += ["--log-dir", str(log_dir)]
    if weights_dir:
        args += ["--weights-dir", str(weights_dir)]
    if quiet:
        args.append("--quiet")
    return cli_command(*args, *extra_args)


@dataclass(frozen=True)
class ConnectRun:
    """What one ``armor-mav connect`` run left behind."""

    returncode: int
    stdout: str
    stderr: str
    new_logs: tuple[Path, ...]  # MCAP files this run added to its log dir, oldest first
    sitl_exit: int | None  # the SITL's exit status if it had already stopped when connect ended
    sitl_output: str  # everything the SITL had printed when connect ended

    def flight_log(self) -> Path:
        """The flight's MCAP log; :class:`LaunchError` with connect's (and a dead SITL's) last line if there is none."""
        if not self.new_logs:
            sitl = "" if self.sitl_exit is None else \
                f"; armor-mav sitl had exited with {self.sitl_exit}: {last_line(self.sitl_output)}"
            raise LaunchError(f"connect left no flight log (exit {self.returncode}: {last_line(self.stderr)}){sitl}")
        return self.new_logs[-1]


def run_connect(sitl: SitlProcess, controller: str, *, goal: Sequence[float], log_dir: Path,
                takeoff: float | None = None, fly_for: float | None = None, weights_dir: str | Path | None = None,
                quiet: bool = True, timeout_s: float = 300.0, extra_args: Sequence[str] = (),
                die_with_parent: bool = False) -> ConnectRun:
    """Fly ``sitl`` with ``armor-mav connect`` to the end; its output is captured, its log kept in ``log_dir``
    (``die_with_parent``: as :class:`SitlProcess`).

    Raises ``subprocess.TimeoutExpired`` (connect killed) after ``timeout_s`` wall seconds.
    """
    log_dir = Path(log_dir)
    before = set(log_dir.glob("*.mcap"))
    cmd = connect_command(sitl.connect_url, controller, goal=goal, takeoff=takeoff, fly_for=fly_for, log_dir=log_dir,
                          weights_dir=weights_dir, quiet=quiet, extra_args=extra_args)
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=child_env(),
                       preexec_fn=PREEXEC if die_with_parent else None)
    new = sorted(set(log_dir.glob("*.mcap")) - before, key=lambda f: (f.stat().st_mtime, f.name))
    return ConnectRun(p.returncode, p.stdout, p.stderr, tuple(new), sitl.proc.poll() if sitl.proc else None,
                      sitl.output())
