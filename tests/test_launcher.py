"""The flight launcher: command lines built in one place, a SITL that is ready when started, failures in one line."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from armor_mav.cli import build_parser
from armor_mav.commands.connect import parse_ned
from armor_mav.flightlog import read_flight
from armor_mav.launcher import (
    READY_LINE,
    LaunchError,
    SitlProcess,
    connect_command,
    run_connect,
    sitl_command,
)


def _parse(cmd: list[str]):
    """What ``armor-mav`` makes of a launcher command line (without the interpreter and ``-m armor_mav.cli``)."""
    assert cmd[1:3] == ["-m", "armor_mav.cli"]
    return build_parser().parse_args(cmd[3:])


def test_connect_command_writes_a_negative_north_goal_that_parses(tmp_path):
    cmd = connect_command("udpin:127.0.0.1:14540", "pid", goal=(-5.0, 3.0, -4.0), takeoff=3.25, fly_for=12.0,
                          log_dir=tmp_path, weights_dir="w")
    assert "--goal=-5.0000,3.0000,-4.0000" in cmd
    a = _parse(cmd)
    assert parse_ned(a.goal) == (-5.0, 3.0, -4.0)
    assert (a.url, a.controller, a.takeoff, a.fly_for, a.log_dir, a.weights_dir, a.quiet) == (
        "udpin:127.0.0.1:14540", "pid", 3.25, 12.0, str(tmp_path), "w", True)


def test_connect_command_rounds_to_fixed_decimals():
    """The campaign results depend on these decimals: the daemon flies to the numbers it parses."""
    a = _parse(connect_command("udpin:127.0.0.1:1", "pid", goal=(1.234567, -0.00004, -7.5), takeoff=2.00049,
                               fly_for=14.99951, quiet=False))
    assert parse_ned(a.goal) == (1.2346, -0.0, -7.5) and a.takeoff == 2.0 and a.fly_for == 15.0 and not a.quiet


def test_sitl_command_passes_only_what_is_set():
    a = _parse(sitl_command((1001, 1002), None))
    assert (a.api_link, a.gcs_link, a.lockstep, a.lockstep_timeout, a.scenario, a.quiet) == (
        "1001:1002", "off", False, 0.5, None, False)
    a = _parse(sitl_command((1001, 1002), (1003, 1004), lockstep=True, lockstep_timeout=0, scenario="s.toml", seed=7,
                            injection="observation", truth_on_companion=True, quiet=True,
                            extra_args=["--duration", "9"]))
    assert (a.gcs_link, a.lockstep, a.lockstep_timeout, a.scenario, a.seed, a.injection, a.duration) == (
        "1003:1004", True, 0.0, "s.toml", 7, "observation", 9.0)
    assert a.truth_on_companion and a.quiet


def test_sitl_command_for_the_ardupilot_dialect_names_its_tcp_port():
    a = _parse(sitl_command(None, None, tcp_port=15760, lockstep=True, lockstep_timeout=0, truth_on_companion=True,
                            extra_args=["--boot-delay", "0"]))
    assert (a.dialect, a.tcp_port, a.lockstep, a.lockstep_timeout, a.boot_delay) == ("ardupilot", 15760, True, 0.0, 0.0)
    assert a.truth_on_companion


@pytest.mark.parametrize("kwargs,needle", [
    ({"scenario": "/no/such/scenario.toml"}, "armor-mav: error: scenario file '/no/such/scenario.toml' does not exist"),
    ({"lockstep": True, "lockstep_timeout": -1}, "armor-mav: error: --lockstep-timeout must be >= 0"),
])
def test_a_sitl_that_fails_to_start_says_why_in_one_line(kwargs, needle):
    with pytest.raises(LaunchError) as e:
        SitlProcess(**kwargs).start()
    assert str(e.value).startswith("armor-mav sitl exited with 2: ") and needle in str(e.value)
    assert "\n" not in str(e.value)


def test_sitl_is_ready_on_loopback_and_stops_cleanly():
    with SitlProcess(quiet=True) as sitl:
        assert READY_LINE in sitl.output() and f"api {sitl.api_bind}->{sitl.api_remote}" in sitl.output()
        assert sitl.gcs_bind is None and sitl.connect_url == f"udpin:127.0.0.1:{sitl.api_remote}"
        c = mavutil.mavlink_connection(sitl.connect_url)
        try:
            assert c.wait_heartbeat(timeout=10) is not None  # ready means its links are up
        finally:
            c.close()
        output_file = sitl.output_path
    assert sitl.proc.returncode == 0 and "armor-mav sitl stopped" in sitl.output()
    assert not output_file.exists()  # the temporary output file is removed, its text kept
    assert sitl.stop() == 0  # stopping twice is harmless


def test_connect_flies_a_negative_north_goal_and_keeps_its_log(tmp_path):
    with SitlProcess(lockstep=True, lockstep_timeout=0, truth_on_companion=True, quiet=True) as sitl:
        run = run_connect(sitl, "pid", goal=(-3.0, 2.0, -3.0), takeoff=3.0, fly_for=2.0, log_dir=tmp_path / "logs",
                          timeout_s=120)
    assert run.returncode == 0, run.stderr
    assert run.sitl_exit is None  # the SITL was still running when connect ended
    log = run.flight_log()
    assert log.parent == tmp_path / "logs" and len(run.new_logs) == 1
    fd = read_flight(log)
    assert fd.complete and [list(w) for w in fd.metadata["flight"]["config"]["waypoints"]] == [[-3.0, 2.0, -3.0]]


def test_a_connect_that_leaves_no_log_says_why(tmp_path):
    with SitlProcess(lockstep=True, lockstep_timeout=0, quiet=True) as sitl:
        run = run_connect(sitl, "no-such-controller", goal=(0.0, 0.0, -5.0), log_dir=tmp_path, timeout_s=60)
    assert run.returncode == 2 and not run.new_logs
    with pytest.raises(LaunchError) as e:
        run.flight_log()
    assert ("connect left no flight log (exit 2: armor-mav: error: unknown controller 'no-such-controller'"
            in str(e.value))
    assert "sitl" not in str(e.value)  # the SITL was fine: only connect's words
