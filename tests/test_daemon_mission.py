"""The mission's waits and commands without a link: futures resolved by messages, ended by a stop request."""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.controllers import load_controller
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import COMP_ID, parse_url
from armor_mav.daemon.mission import Mission
from armor_mav.daemon.phases import ACTIVE, EXIT_ERROR, EXIT_OK, EXIT_REFUSED, EXIT_YIELDED, YIELDED, Stop
from armor_mav.daemon.tick import ControlTick
from armor_mav.daemon.vehicle_state import VehicleState
from armor_mav.daemon.waiting import Waits

AP = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
OFFBOARD, HOLD = 6 << 16, (4 << 16) | (3 << 24)
QUAD, PX4_AP, STATE_ACTIVE = mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_STATE_ACTIVE


def test_until_resolves_on_a_state_change_without_polling():
    async def main():
        w, box = Waits(), {"v": 0}
        w.start()
        loop = asyncio.get_running_loop()
        loop.call_later(0.05, lambda: (box.update(v=1), w.changed()))  # changed but not yet true
        loop.call_later(0.10, lambda: (box.update(v=2), w.changed()))
        t = time.monotonic()
        await w.until(lambda: box["v"] == 2, 5.0, "v")
        return time.monotonic() - t

    assert 0.09 < asyncio.run(main()) < 1.0


def test_until_times_out_with_its_exit_code_and_a_stop_wins():
    async def timeout():
        w = Waits()
        w.start()
        await w.until(lambda: False, 0.05, "an autopilot heartbeat", EXIT_REFUSED)

    with pytest.raises(Stop) as e:
        asyncio.run(timeout())
    assert (e.value.code, e.value.reason) == (EXIT_REFUSED, "timed out waiting for an autopilot heartbeat")

    async def stopped():
        w = Waits()
        w.start()
        asyncio.get_running_loop().call_later(0.05, w.request_stop, EXIT_OK, "stopped by SIGTERM")
        asyncio.get_running_loop().call_later(0.06, w.request_stop, EXIT_ERROR, "a later request loses")
        await w.until(lambda: False, 10.0, "never")

    t = time.monotonic()
    with pytest.raises(Stop) as e:
        asyncio.run(stopped())
    assert (e.value.code, e.value.reason) == (EXIT_OK, "stopped by SIGTERM") and time.monotonic() - t < 1.0


def test_an_uninterruptible_wait_ignores_the_stop_request():
    async def main():
        w = Waits()
        w.start()
        w.request_stop(EXIT_OK, "done")
        fut = asyncio.get_running_loop().create_future()
        asyncio.get_running_loop().call_later(0.05, fut.set_result, 7)
        assert await w.done(fut, 1.0, interruptible=False)
        with pytest.raises(Stop):
            await w.done(asyncio.get_running_loop().create_future(), 1.0)
        return fut.result()

    assert asyncio.run(main()) == 7


class FakeTx:
    """Records what the mission sends; ``mav`` only encodes."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=COMP_ID)
        self.sent, self.texts = [], []

    def send(self, msg) -> None:
        self.sent.append(msg)

    def statustext(self, text: str, severity: str = "info") -> None:
        self.texts.append((text, severity))


class Host:
    def __init__(self) -> None:
        self.phase, self.phases, self.said = "setup", [], []

    def set_phase(self, phase: str, reason: str = "") -> None:
        self.phase = phase
        self.phases.append(phase)

    def say(self, text: str) -> None:
        self.said.append(text)


def _mission():
    state = VehicleState(sysid=1, kind="px4")
    cfg = DaemonConfig(url=parse_url("udpout:127.0.0.1:9"), log_dir=None, verbose=False)
    waits, tx, host = Waits(), FakeTx(), Host()
    m = Mission(cfg, host, state, tx, ControlTick(load_controller("pid"), cfg), waits)
    return m, state, waits, tx, host


def _heartbeat(state: VehicleState, mission: Mission, custom_mode: int) -> None:
    hb = AP.heartbeat_encode(QUAD, PX4_AP, 1, custom_mode, STATE_ACTIVE)
    hb.pack(AP)
    assert state.update(hb)
    mission.on_heartbeat()


def _ack(cmd: int, result: int):
    m = AP.command_ack_encode(cmd, result, 0, 0, 1, COMP_ID)
    m.pack(AP)
    return m


def test_command_retries_then_gives_up_and_an_ack_ends_it():
    async def main():
        m, state, waits, tx, _ = _mission()
        waits.start()
        assert await m.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=0.02) is None
        assert [c.confirmation for c in tx.sent] == [0, 1, 2]  # three tries, numbered
        loop = asyncio.get_running_loop()
        loop.call_later(0.01, m.on_ack, _ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_IN_PROGRESS))
        loop.call_later(0.02, m.on_ack, _ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED))
        return await m.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=1.0)

    assert asyncio.run(main()) == mavlink.MAV_RESULT_ACCEPTED


def test_set_mode_counts_only_when_a_heartbeat_shows_it_then_a_pilot_takeover_yields():
    async def main():
        m, state, waits, tx, host = _mission()
        waits.start()
        _heartbeat(state, m, HOLD)
        m.offboard_engaged = True
        loop = asyncio.get_running_loop()
        loop.call_later(0.02, m.on_ack, _ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED))
        loop.call_later(0.10, _heartbeat, state, m, OFFBOARD)  # shown once: not believed yet
        loop.call_later(0.20, _heartbeat, state, m, OFFBOARD)  # twice in a row: believed
        t = time.monotonic()
        assert await m.set_mode("offboard", 5.0)
        took = time.monotonic() - t
        cmds = [c for c in tx.sent if c.command == mavlink.MAV_CMD_DO_SET_MODE]
        assert len(cmds) == 1 and (cmds[0].param2, cmds[0].param3) == (6.0, 0.0)
        assert m.offboard_confirmed and 0.19 < took < 1.0
        host.phase = ACTIVE
        _heartbeat(state, m, HOLD)  # someone else switched to HOLD: one heartbeat is not believed
        assert host.phase == ACTIVE and not tx.texts and waits.stop_request is None
        _heartbeat(state, m, HOLD)
        assert host.phase == YIELDED and tx.texts == [("ARMOR: yielding, mode is HOLD", "warning")]
        assert waits.stop_request == (EXIT_YIELDED, "yielded to the pilot (mode HOLD)")

    asyncio.run(main())


def test_fly_refuses_a_vehicle_on_the_ground_without_takeoff():
    async def main():
        m, state, waits, tx, host = _mission()
        state.sysid = None
        waits.start()

        def telemetry():
            state.sysid, state.heartbeats = 1, 1
            state.local = AP.local_position_ned_encode(1000, 0, 0, 0, 0, 0, 0)
            state.attitude = AP.attitude_encode(1000, 0, 0, 0, 0, 0, 0)
            state.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
            waits.changed()

        asyncio.get_running_loop().call_later(0.05, telemetry)
        await m.fly()

    with pytest.raises(Stop) as e:
        asyncio.run(main())
    assert e.value.code == EXIT_REFUSED and "--takeoff" in e.value.reason


def test_streams_are_requested_by_message_id():
    m, _, _, tx, _ = _mission()
    m.request_streams()
    got = {int(c.param1): c.param2 for c in tx.sent if c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert got[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(1e6 / 30, abs=1)
    assert got[mavlink.MAVLINK_MSG_ID_ODOMETRY] == -1 and got[mavlink.MAVLINK_MSG_ID_HIGHRES_IMU] == 1e5
    asked = [int(c.param1) for c in tx.sent if c.command == mavlink.MAV_CMD_REQUEST_MESSAGE]
    assert asked == [mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN]


def test_vehicle_state_ignores_other_systems():
    st = VehicleState(sysid=1, kind="px4")
    other = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    m = other.local_position_ned_encode(5, 1, 2, 3, 0, 0, 0)
    m.pack(other)
    assert not st.update(m) and st.local is None
    ok = AP.local_position_ned_encode(5, 1, 2, 3, 0, 0, 0)
    ok.pack(AP)
    assert st.update(ok) and list(st.position()) == [1.0, 2.0, 3.0] and st.local_rx > 0
