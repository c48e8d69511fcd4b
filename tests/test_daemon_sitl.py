"""``armor-mav connect`` flying the real ``armor-mav sitl`` over UDP loopback (both real subprocesses)."""

from __future__ import annotations

import os
import random
import selectors
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import REPO, Intruder, Sitl, command, wait_for, wait_until_found

from armor_mav import replay
from armor_mav.flightlog import read_flight

OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)
POSCTL = 3 << 16
QUAD, PX4_AP, STATE_ACTIVE = mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_STATE_ACTIVE


class Daemon:
    """``armor-mav connect`` as a subprocess against a Sitl's API link."""

    def __init__(self, sitl: Sitl, tmp: Path, *args: str, name: str = "connect", url: str | None = None) -> None:
        self.out_path, self.log_dir = tmp / f"{name}.out", tmp / f"{name}-logs"
        cmd = [sys.executable, "-m", "armor_mav.cli", "connect", url or f"udpin:127.0.0.1:{sitl.api_remote}",
               "--log-dir", str(self.log_dir), *args]
        self._out = open(self.out_path, "w")  # noqa: SIM115 - closed in wait()
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=subprocess.STDOUT, cwd=REPO,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def text(self) -> str:
        return self.out_path.read_text()

    def wait(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise AssertionError(f"connect did not finish in {timeout} s:\n{self.text()}") from None
        finally:
            self._out.close()
        return rc

    def mcap(self) -> Path:
        files = sorted(self.log_dir.glob("*.mcap"))
        assert len(files) == 1, files
        return files[0]


def _wait_mode(gcs, custom_mode: int, timeout: float) -> bool:
    return wait_for(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == custom_mode,
                    timeout) is not None


def _garbage_frames(rng: random.Random, mav, stranger) -> list[bytes]:
    """Random bytes, truncated and corrupted MAVLink frames, and valid frames from a stranger."""
    hb = mav.heartbeat_encode(QUAD, PX4_AP, 0, HOLD, STATE_ACTIVE).pack(mav)
    lp = mav.local_position_ned_encode(1, 1e30, float("nan"), -5, 0, 0, 0).pack(mav)
    return [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))),
            rng.randbytes(20000),  # oversized
            hb[: rng.randint(1, len(hb) - 1)],  # truncated
            bytes([mavlink.PROTOCOL_MARKER_V2, 255, 0, 0, 0, 1, 1, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0, 0])
            + bytes(255),  # bad length / crc
            bytes(b ^ 0x5A if i > 9 else b for i, b in enumerate(lp)),  # corrupted payload
            stranger.heartbeat_encode(QUAD, PX4_AP, 0, POSCTL, STATE_ACTIVE).pack(stranger),  # another system
            ]


def test_pid_flies_to_goal_through_garbage_and_logs(tmp_path):
    """Lockstep SITL + pid: arrives at the goal while fed garbage; the MCAP reads back and replays."""
    # white-noise sensors: the test is about garbage on the link, not about one draw of the GPS wander
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--truth-on-companion", "--seed", "2", "--sensors", "white")
    mission = tmp_path / "mission.toml"
    mission.write_text("acceptance_radius = 0.8\nwaypoints = [[4.0, 0.0, -4.0], [8.0, 4.0, -4.0]]\n")
    rng, mav = random.Random(5), mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stranger = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--mission", str(mission),
                   "--exit-at-goal")
        wait_until_found(d)  # from discovery on: a second "autopilot" (system 77) must be ignored
        with Intruder(sitl.api_remote, lambda: _garbage_frames(rng, mav, stranger), 0.005) as junk:
            rc = d.wait(90)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 0, out
    assert "goal reached" in out and "OFFBOARD confirmed by heartbeat" in out
    assert junk.sent > 100
    assert "ARMOR: released, vehicle in HOLD" in out

    fd = read_flight(d.mcap())
    assert fd.complete and fd.error is None
    for topic in ("/armor/tick", "/armor/state", "/mavlink/rx/HEARTBEAT", "/mavlink/rx/LOCAL_POSITION_NED",
                  "/mavlink/rx/ATTITUDE", "/mavlink/rx/STATUSTEXT",
                  "/mavlink/rx/COMMAND_ACK", "/mavlink/tx/SET_POSITION_TARGET_LOCAL_NED", "/mavlink/tx/HEARTBEAT",
                  "/mavlink/tx/COMMAND_LONG", "/mavlink/rx/BAD_DATA", "/sim/ground_truth", "/foxglove/pose",
                  "/foxglove/pose_true", "/foxglove/tf", "/foxglove/gps", "/foxglove/log", "/foxglove/setpoint",
                  "/foxglove/goal"):
        assert fd.on(topic), f"no messages on {topic}"
    assert fd.schemas["/foxglove/pose"] == "foxglove.PoseInFrame"
    assert fd.schemas["/foxglove/gps"] == "foxglove.LocationFix"
    meta = fd.metadata["flight"]
    assert meta["controller"] == "pid" and meta["autopilot"] == "px4" and meta["config"]["takeoff_alt"] == 3.0
    assert fd.metadata["result"]["bad_packets"] > 0
    # the stranger (system 77) never became our autopilot
    assert all(m.data["_src"][0] == 1 for m in fd.on("/mavlink/rx/COMMAND_ACK"))
    assert [m.data["wp"] for m in fd.on("/armor/tick")][::-1].index(0) > 10  # flew waypoint 1, then 2
    assert "waypoint 1 reached" in out
    tick = fd.on("/armor/tick")[-1].data
    assert len(tick["obs"]) == 12 and len(tick["action"]) == 3 and len(tick["setpoint"]) == 3

    fl = replay.load(d.mcap())
    s = replay.summarize(fl)
    assert s["final_error_true_m"] < 1.5, s
    assert s["final_error_est_m"] < 1.0, s
    assert s["path_length_m"] > 8.0
    from armor_mav.daemon.controller_adapter import load

    r = replay.rerun(fl, load("pid"))
    assert r["exact"] and r["ticks"] == s["ticks"] > 30
    from armor_mav.replay_plot import plot

    png = plot(fl, tmp_path / "flight.png")
    assert png.stat().st_size > 10_000
    assert d.mcap().name.startswith("pid-")  # named after the controller that flew


def test_pilot_takeover_kill9_and_link_loss(tmp_path):
    """A GCS mode switch makes the daemon yield; kill -9 leaves the SITL in HOLD; a dead SITL is link loss."""
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--seed", "4")
    gcs = sitl.connect("gcs", source_system=255, source_component=190)
    try:
        # 1. the pilot takes over: the daemon stops commanding and exits 4, the vehicle stays in POSCTL
        d1 = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal", "40,0,-6", name="yield")
        assert _wait_mode(gcs, OFFBOARD, 40), d1.text()
        ack = command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 3, 0)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert d1.wait(15) == 4, d1.text()
        assert "yielding, mode is POSCTL" in d1.text()
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:  # never switched back
            hb = wait_for(gcs, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, 1.5)
            assert hb is not None and hb.custom_mode == POSCTL
        states = [m.data["phase"] for m in read_flight(d1.mcap()).on("/armor/state")]
        assert "yielded" in states and "handback" not in states

        # 2. kill -9 in flight: PX4's offboard-loss failsafe puts the vehicle in HOLD
        d2 = Daemon(sitl, tmp_path, "--controller", "pid", "--goal", "-30,0,-6", name="kill")
        assert _wait_mode(gcs, OFFBOARD, 30), d2.text()
        time.sleep(0.5)
        os.kill(d2.proc.pid, signal.SIGKILL)
        d2.wait(5)
        assert _wait_mode(gcs, HOLD, 6), "not in HOLD after the daemon died"
        assert "Failsafe" in sitl.log()
        # its log, never closed, still reads and replays
        fd = read_flight(d2.mcap())
        assert not fd.complete and len(fd.on("/armor/tick")) > 5
        assert replay.summarize(replay.load(d2.mcap()))["ticks"] > 5

        # 3. the SITL goes away: the daemon (this time on a udpout: link) reports link loss and exits 3
        d3 = Daemon(sitl, tmp_path, "--controller", "pid", "--goal", "0,0,-6", name="lost",
                    url=f"udpout:127.0.0.1:{sitl.api_bind}")
        assert _wait_mode(gcs, OFFBOARD, 30), d3.text()
        sitl.stop()
        assert d3.wait(15) == 3, d3.text()
        assert "link lost" in d3.text()
    finally:
        gcs.close()
        sitl.stop()


def _tcp_relay(sitl: Sitl, stop: threading.Event) -> int:
    """A TCP server bridged to the SITL's UDP API link (the SITL has no TCP link of its own)."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", sitl.api_remote))

    def run() -> None:
        srv.settimeout(20)
        conn, _ = srv.accept()
        sel = selectors.DefaultSelector()
        sel.register(conn, selectors.EVENT_READ)
        sel.register(udp, selectors.EVENT_READ)
        try:
            while not stop.is_set():
                for key, _ in sel.select(0.1):
                    if key.fileobj is udp:
                        conn.sendall(udp.recv(65535))
                    else:
                        data = conn.recv(65535)
                        if not data:
                            return
                        udp.sendto(data, ("127.0.0.1", sitl.api_bind))
        except OSError:  # the daemon went away
            pass
        finally:
            for sock in (conn, udp, srv):
                sock.close()

    threading.Thread(target=run, daemon=True).start()
    return srv.getsockname()[1]


def test_sigterm_over_tcp_hands_back_in_land(tmp_path):
    """Over a tcp: link, SIGTERM mid-flight with --land-at-end: the vehicle is handed back in LAND, exit 0."""
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--seed", "5")
    gcs = sitl.connect("gcs", source_system=255, source_component=190)
    stop = threading.Event()
    try:
        port = _tcp_relay(sitl, stop)
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal", "20,0,-5", "--land-at-end",
                   url=f"tcp:127.0.0.1:{port}")
        assert _wait_mode(gcs, OFFBOARD, 40), d.text()
        d.proc.send_signal(signal.SIGTERM)
        assert d.wait(10) == 0, d.text()
        assert _wait_mode(gcs, LAND, 3)
        assert "stopped by SIGTERM" in d.text()
    finally:
        stop.set()
        gcs.close()
        sitl.stop()


@pytest.mark.parametrize("args, message", [
    (["connect", "udpin:127.0.0.1:notaport"], "bad connection URL"),
    (["connect", "carrier-pigeon:home"], "bad connection URL"),
    (["connect", "--goal", "1,2"], "bad goal"),
    (["connect", "--mission", "/nonexistent/mission.toml"], "no such mission file"),
    (["connect", "--controller", "no-such-controller"], "controller"),
    (["connect", "--controller", "armor", "--weights-dir", "/nonexistent-weights"], "does not exist"),
    (["connect", "--rate", "1"], "--rate"),
    (["connect", "--log-dir", "/proc/armor-logs"], "--log-dir"),
    (["connect", "--goal", "10,0,5"], "outside the geofence"),
    (["connect", "--goal", "500,0,-5"], "outside the geofence"),
])
def test_bad_input_is_one_line_error(args, message, capsys):
    from armor_mav.cli import main

    assert main(args) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("armor-mav: error:"), lines


def test_bad_url_from_the_shell():
    p = subprocess.run([sys.executable, "-m", "armor_mav.cli", "connect", "udpout:127.0.0.1"], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0 and "HOST:PORT" in p.stderr, p.stderr


def _fly_armor_through_injected_gps_spoof(tmp_path, injection: str, controller: str = "armor",
                                          flight: tuple[str, ...] = ("--goal", "20,0,-5", "--fly-for", "30")):
    """SITL + daemon with ``controller`` flying ``flight``; MAV_CMD_INJECT_FAILURE (GPS, wrong) once in OFFBOARD.
    Returns the GCS's STATUSTEXTs, the flight log, its summary and the STATUSTEXTs the daemon sent."""
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--truth-on-companion", "--seed", "3", "--injection", injection)
    gcs = sitl.connect("gcs", source_system=255, source_component=190)
    texts: list[str] = []
    try:
        one = struct.unpack("<f", struct.pack("<i", 1))[0]  # PX4 sends integers byte-wise in the float
        gcs.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", one, mavlink.MAV_PARAM_TYPE_INT32)
        assert wait_for(gcs, "PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN" and m.param_value == one, 5)
        d = Daemon(sitl, tmp_path, "--controller", controller, "--takeoff", "5", *flight)
        assert _wait_mode(gcs, OFFBOARD, 40), d.text()
        ack = command(gcs, mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_WRONG)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 90
        while d.proc.poll() is None and time.monotonic() < deadline:
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None:
                texts.append(m.text)
        assert d.wait(10) == 0, d.text()
    finally:
        gcs.close()
        sitl.stop()
    fl = replay.load(d.mcap())
    # the alert as the daemon sent it to the autopilot (the SITL forwards it to the GCS link too,
    # tests/test_sitl_forwarding.py)
    sent = [str(m.data["text"]) for m in fl.data.on("/mavlink/tx/STATUSTEXT")]
    return texts, fl, replay.summarize(fl), sent


@pytest.mark.skipif(not (REPO / "armor_mav" / "weights" / "armor.pt").is_file(), reason="no shipped ARMOR weights")
def test_armor_flags_and_cancels_gps_spoof_injected_over_mavlink(tmp_path):
    """The spoof on what the companion reads (ARMOR's training setting), injected as the vehicle leaves for
    the goal: the student's attack head raises "ARMOR: GPS spoofing suspected" over MAVLink, replay counts
    the attack window as detected, and ARMOR cancels part of the 10 m drift (the PID follows the spoof, 10 m).
    The realistic sensors make the end error bimodal with the take-off timing: 5.0-5.1 m or 7.5-7.6 m over ten
    runs of the shipped student."""
    texts, fl, s, sent = _fly_armor_through_injected_gps_spoof(tmp_path, "observation")
    p_gps = max(r["attack_probs"][1] for r in fl.ticks)
    assert any(t.startswith("ATTACK START gps") for t in texts), texts
    assert any(t.startswith("ARMOR: GPS spoofing suspected (p=") for t in sent), (p_gps, sent)
    assert s["attacks_detected"] == 1, s
    assert s["final_error_true_m"] < 8.5, s


@pytest.mark.skipif(not (REPO / "armor_mav" / "weights" / "armor.pt").is_file(), reason="no shipped ARMOR weights")
@pytest.mark.xfail(strict=True, reason="known gap: when the autopilot's own estimator is spoofed (what a GPS spoofer "
                   "does to a real PX4) ARMOR, trained in observation injection, does not flag it and ends about 10 m "
                   "off. Strict: a model that arrives turns CI red until the mark goes")
def test_armor_under_gps_spoof_of_the_autopilot_estimator_alerts_and_arrives(tmp_path):
    """MAV_CMD_INJECT_FAILURE (GPS, wrong) mid-flight, estimator injection: ARMOR alerts and still arrives."""
    texts, fl, s, sent = _fly_armor_through_injected_gps_spoof(tmp_path, "estimator")
    assert any(t.startswith("ARMOR: GPS spoofing suspected (p=") for t in sent), sent
    assert s["attacks_detected"] == 1, s
    assert s["final_error_true_m"] < 5.0, s


@pytest.mark.skipif(not (REPO / "armor_mav" / "weights" / "armor.pt").is_file(), reason="no shipped ARMOR weights")
def test_armor_ekf_under_gps_spoof_of_the_autopilot_estimator_alerts_and_arrives(tmp_path):
    """The same flight as the strict xfail above, flown by armor-ekf (ARMOR's networks on the position its classical
    offset filter believes true): it raises the GPS alert and ends near the goal the spoof moved the estimate from."""
    texts, fl, s, sent = _fly_armor_through_injected_gps_spoof(tmp_path, "estimator", "armor-ekf")
    assert any(t.startswith("ARMOR: GPS spoofing suspected (p=") for t in sent), sent
    assert s["attacks_detected"] == 1, s
    assert s["final_error_true_m"] < 5.0, s


def test_pid_ekf_reaches_its_waypoints_through_a_spoof_it_holds(tmp_path):
    """Waypoints are judged at the position the controller believes true: pid-ekf holds the spoofed offset, so the
    estimate never comes within the acceptance radius of a goal, yet the mission goes on and ends at the goal."""
    mission = tmp_path / "mission.toml"
    mission.write_text("waypoints = [[12.0, 0.0, -5.0], [20.0, 8.0, -5.0]]\n")
    texts, fl, s, sent = _fly_armor_through_injected_gps_spoof(
        tmp_path, "estimator", "pid-ekf", ("--mission", str(mission), "--exit-at-goal", "--fly-for", "60"))
    assert any(t.startswith("ARMOR: GPS spoofing suspected") for t in sent), sent
    assert "ARMOR: goal reached" in sent, sent
    last = fl.ticks[-1]
    assert last["wp"] == 1, last["wp"]
    assert np.linalg.norm(np.subtract(last["pos"], last["goal"])) > 3.0, last  # the estimate: still spoofed
    assert s["final_error_true_m"] < 5.0, s


def test_corrupt_model_is_one_line_error(tmp_path, capsys):
    from armor_mav.cli import main

    (tmp_path / "armor.pt").write_bytes(b"PK\x03\x04 this is not a torch file" * 10)
    (tmp_path / "armor.json").write_text("{}")
    assert main(["connect", "--controller", "armor", "--weights-dir", str(tmp_path)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "corrupt" in err[0], err


@pytest.mark.skipif(not (REPO / "armor_mav" / "weights" / "armor.pt").is_file(), reason="no shipped ARMOR weights")
def test_armor_flies_to_goal_and_replays_exactly(tmp_path):
    """The shipped ARMOR (student LSTM + policy) flies the SITL to the goal; its re-run matches bit for bit."""
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--truth-on-companion", "--seed", "6")
    try:
        d = Daemon(sitl, tmp_path, "--controller", "armor", "--takeoff", "5", "--goal", "12,-6,-6", "--exit-at-goal")
        assert d.wait(90) == 0, d.text()
    finally:
        sitl.stop()
    fl = replay.load(d.mcap())
    s = replay.summarize(fl)
    assert s["final_error_true_m"] < 3.0, s  # at the goal, within the GPS receiver's wander
    assert {"mu", "sigma", "attack_probs"} <= set(fl.ticks[-1]) and len(fl.ticks[-1]["mu"]) == 20
    from armor_mav.daemon.controller_adapter import load

    r = replay.rerun(fl, load("armor"))
    assert r["exact"], r


class _StallingPid:
    """pid that stalls once for 1.5 s, as a controller stuck in a slow forward pass would."""

    def __init__(self, stall_at: int) -> None:
        from armor_mav.daemon.controller_adapter import load

        self.inner, self.n, self.stall_at = load("pid"), 0, stall_at

    def reset(self) -> None:
        self.inner.reset()

    def act(self, obs):
        self.n += 1
        if self.n == self.stall_at:
            time.sleep(1.5)
        return self.inner.act(obs)


def test_a_stalled_controller_is_covered_by_hold_setpoints(tmp_path):
    """The hold-guard thread keeps PX4 in OFFBOARD on hold setpoints while the controller is stuck."""
    import asyncio

    from armor_mav.daemon.config import DaemonConfig
    from armor_mav.daemon.connection import parse_url
    from armor_mav.daemon.service import Daemon as Service

    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--seed", "7")
    gcs = sitl.connect("gcs", source_system=255, source_component=190)
    modes: list[int] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if hb is not None and hb.get_srcComponent() == 1:
                modes.append(hb.custom_mode)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    try:
        cfg = DaemonConfig(url=parse_url(f"udpin:127.0.0.1:{sitl.api_remote}"), waypoints=[(15.0, 0.0, -5.0)],
                           takeoff_alt=3.0, fly_for_s=8.0, log_dir=tmp_path / "logs", verbose=False)
        d = Service(cfg, _StallingPid(stall_at=60))
        code = asyncio.run(asyncio.wait_for(d.run(), 90))
    finally:
        stop.set()
        th.join(2)
        gcs.close()
        sitl.stop()
    assert code == 0, d.summary
    assert d.summary["guard_holds"] >= 5, d.summary
    first = modes.index(OFFBOARD)
    last = len(modes) - 1 - modes[::-1].index(OFFBOARD)
    assert all(m == OFFBOARD for m in modes[first:last + 1]), modes  # never dropped out of OFFBOARD
    assert "Failsafe" not in sitl.log()
    fd = read_flight(d.summary["log"])
    assert any("hold guard" in m.data["reason"] for m in fd.on("/armor/safety"))
    assert any("controller late" in str(m.data.get("text")) for m in fd.on("/mavlink/tx/STATUSTEXT"))


def test_mavsdk_ground_station_takes_over(tmp_path):
    """A MAVSDK ground station (the PyPI binding and its C++ core) presses Hold: the daemon yields, exit 4."""
    import asyncio

    mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--seed", "8")

    async def pilot(d: Daemon) -> list[str]:
        cfg = mavsdk_asyncio.Configuration.create_with_component_type(mavsdk_asyncio.ComponentType.GROUND_STATION)
        async with mavsdk_asyncio.Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{sitl.gcs_remote}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            tel, action = TelemetryAsync(system), ActionAsync(system)

            async def mode_is(name: str, timeout: float) -> None:
                async def wait() -> None:
                    async for m in tel.subscribe_flight_mode():
                        if m.name == name:
                            return
                await asyncio.wait_for(wait(), timeout)

            await mode_is("OFFBOARD", 40)
            await action.hold()
            await mode_is("HOLD", 5)
            for _ in range(150):  # the daemon exits within 15 s
                if d.proc.poll() is not None:
                    break
                await asyncio.sleep(0.1)
            modes = []
            end = time.monotonic() + 2.0
            while time.monotonic() < end:  # and never takes the vehicle back
                modes.append((await asyncio.wait_for(anext(aiter(tel.subscribe_flight_mode())), 5)).name)
                await asyncio.sleep(0.3)
            return modes

    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "3", "--goal", "30,0,-5")
        modes = asyncio.run(asyncio.wait_for(pilot(d), 90))
        assert d.wait(5) == 4, d.text()
    finally:
        sitl.stop()
    assert modes and set(modes) == {"HOLD"}, modes
    assert "yielding, mode is HOLD" in d.text()
