"""The daemon trusts one autopilot: the address it was found at, and a clock that runs forward."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Intruder, Sitl, wait_until_found
from test_daemon_sitl import POSCTL, PX4_AP, QUAD, STATE_ACTIVE, Daemon

from armor_mav.daemon.vehicle_state import ClockGate, VehicleState
from armor_mav.flightlog import read_flight

AP = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
HOME, STRANGER = ("127.0.0.1", 14580), ("127.0.0.1", 40000)


def _msg(m, addr=HOME):
    """A message as the connection hands it over: decoded, with the address it came from."""
    out = AP.decode(bytearray(m.pack(AP)))
    out._armor_addr = addr
    return out


def _local(t_ms: int, x: float = 1.0, addr=HOME):
    return _msg(mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.0, -5.0, 0.0, 0.0, 0.0), addr)


def _found() -> VehicleState:
    st = VehicleState()
    assert st.discover(_msg(mavlink.MAVLink_heartbeat_message(QUAD, PX4_AP, 0, 6 << 16, STATE_ACTIVE, 3)))
    return st


def test_clock_gate_refuses_one_rewind_or_jump_and_follows_a_real_restart():
    g = ClockGate(max_jump_ms=10_000, resync_after=30)
    assert all(g.accept(t) for t in range(50_000, 51_000, 33))
    assert not g.accept(50_000 + 1_000_000)  # one forged stamp 1000 s ahead
    assert not g.accept(100)  # one forged stamp in the past
    assert g.accept(51_020) and g.refused == 2 and g.restarts == 0
    # the autopilot reboots: its clock starts again near zero and runs forward
    results = [g.accept(200 + 33 * k) for k in range(30)]
    assert results[:29] == [False] * 29 and results[29] is True
    assert g.restarts == 1 and g.last_ms == 200 + 33 * 29
    assert g.accept(200 + 33 * 30)


def test_interleaved_forgeries_never_move_the_clock():
    g = ClockGate(resync_after=30)
    t = 10_000
    for k in range(300):  # a forger alternating with the real stream never gets 30 in a row
        t += 33
        assert g.accept(t)
        assert not g.accept(t + 1_000_000 + k)
    assert g.last_ms == t and g.restarts == 0


def test_telemetry_from_another_address_is_refused_and_counted():
    st = _found()
    assert st.update(_local(1000, x=1.0))
    assert not st.update(_local(1033, x=-73.0, addr=STRANGER))  # forged in the autopilot's name
    assert st.local.x == 1.0 and st.wrong_sender == 1
    assert not st.update(_msg(mavlink.MAVLink_heartbeat_message(QUAD, PX4_AP, 0, POSCTL, STATE_ACTIVE, 3),
                              STRANGER))
    assert st.mode != "POSCTL"


def test_forged_time_does_not_reach_the_state():
    st = _found()
    assert st.update(_local(1000))
    assert not st.update(_local(1000 + 1_000_000, x=50.0))
    assert st.local.time_boot_ms == 1000 and st.clock_refused == 1


def _forged_frames() -> list[bytes]:
    """In the autopilot's name: a position far away, a jumped clock, POSCTL."""
    return [m.pack(AP) for m in (
        mavlink.MAVLink_local_position_ned_message(1_000_000, -80.0, 0.0, -5.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_attitude_message(1_000_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_heartbeat_message(QUAD, PX4_AP, 0, POSCTL, STATE_ACTIVE, 3))]


def test_forged_stream_neither_steers_nor_ends_nor_takes_over_the_flight(tmp_path):
    """The measured attack: forged LOCAL_POSITION_NED/ATTITUDE/HEARTBEAT as system 1 from another process."""
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--truth-on-companion", "--seed", "3", "--sensors", "white")
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "4", "--goal=6,0,-4", "--fly-for", "12")
        wait_until_found(d)
        with Intruder(sitl.api_remote, _forged_frames, 0.01) as forger:  # from a second socket
            rc = d.wait(90)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 0, out
    assert "flew for 12 s" in out and "yield" not in out
    assert forger.sent > 100
    fd = read_flight(d.mcap())
    assert fd.metadata["result"]["wrong_sender"] > 100  # every forged frame refused, and counted
    ticks = fd.on("/armor/tick")
    assert len(ticks) >= 12 * 30 - 5  # the whole --fly-for, on the real clock
    assert max(m.data["t_boot"] for m in ticks) < 1000  # never the forged clock
    truth = fd.on("/sim/ground_truth")[-1].data["pos"]
    assert abs(truth[0] - 6.0) < 1.5 and abs(truth[1]) < 1.5  # flew to the goal, not towards x = -80


def test_a_restarted_sequence_with_a_mode_change_is_a_reboot_not_a_takeover():
    """The rebooted autopilot's first frames (sequence from 0, boot mode HOLD) end the flight as a reboot."""
    import asyncio

    from test_daemon_mission import HOLD, OFFBOARD, _mission

    from armor_mav.daemon.phases import ACTIVE, EXIT_REBOOTED, REBOOTED

    async def main():
        m, state, waits, tx, host = _mission()
        waits.start()

        def heartbeat(seq: int, custom_mode: int) -> None:
            mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            mav.seq = seq
            hb = mav.heartbeat_encode(QUAD, PX4_AP, 1, custom_mode, STATE_ACTIVE)
            hb.pack(mav)
            assert state.update(hb)
            m.on_heartbeat()

        heartbeat(120, OFFBOARD)
        heartbeat(150, OFFBOARD)
        m.offboard_engaged, m.requested_mode, m.offboard_confirmed, host.phase = True, "OFFBOARD", True, ACTIVE
        heartbeat(0, HOLD)  # a new boot: the sequence starts again, two heartbeats in the boot mode
        heartbeat(1, HOLD)
        assert state.seq_restarts == 1 and host.phase == REBOOTED
        assert waits.stop_request[0] == EXIT_REBOOTED and "autopilot rebooted" in waits.stop_request[1]
        assert tx.texts == [("ARMOR: autopilot rebooted, stopping", "warning")]

    asyncio.run(main())


def test_sitl_restarted_on_the_same_port_is_reported_as_a_reboot(tmp_path):
    """A real SITL process stopped and started again on the same ports while the daemon flies: exit 6, not 4."""
    import time

    sitl = Sitl(tmp_path / "sitl.log", "--truth-on-companion", "--seed", "3")  # real time: the flight lasts
    try:
        d = Daemon(sitl, tmp_path, "--controller", "pid", "--takeoff", "4", "--goal=6,0,-4", "--fly-for", "60")
        deadline = time.monotonic() + 60
        while "confirmed by heartbeat" not in d.text() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)
        sitl.stop()
        sitl.start()  # the same command line: the same ports
        rc = d.wait(60)
    finally:
        sitl.stop()
    out = d.text()
    assert rc == 6, out
    assert "autopilot rebooted" in out and "yield" not in out
    result = read_flight(d.mcap()).metadata["result"]
    assert result["exit_code"] == 6 and result["seq_restarts"] >= 1


def test_a_clock_that_goes_back_is_a_sign_of_a_reboot_and_its_restart_is_counted():
    st = _found()
    for k in range(60):
        assert st.update(_local(50_000 + 33 * k))
    assert not st.reboot_suspected()
    assert not st.update(_local(200))  # the clock went back: refused, and noted as a sign
    assert st.reboot_suspected() and "time_boot_ms went back to 200 ms" in st.reboot_sign
    for k in range(1, 30):
        st.update(_local(200 + 33 * k))
    assert st.clock_restarts == 1 and st.local.time_boot_ms == 200 + 33 * 29
