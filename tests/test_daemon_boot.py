"""The daemon's boot and take-off against a scripted ArduCopter (no SITL): boot, refused arming, GUIDED ->
arm -> NAV_TAKEOFF with the altitude -> climb, the auto-disarm retry, the LOITER / BRAKE hand-back; SIMSTATE."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink
from test_daemon_mission import Host  # the mission's host: phases and console lines

from armor_mav.controllers import load_controller
from armor_mav.daemon import mission as mission_mod
from armor_mav.daemon.autopilot_modes import APM_MODES
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import COMP_ID, parse_url
from armor_mav.daemon.geodesy import ned_from_geodetic
from armor_mav.daemon.mission import Mission
from armor_mav.daemon.phases import ACTIVE, EXIT_ERROR, EXIT_OK, EXIT_REFUSED, Stop
from armor_mav.daemon.tick import ControlTick
from armor_mav.daemon.vehicle_state import TRUTH_MESSAGES, VehicleState, decode_truth
from armor_mav.daemon.waiting import Waits

M = mavlink
HOME = (-35.363262, 149.165237, 584.0)  # ArduPilot SITL's default home (CMAC)


class FakeArduCopter:
    """A scripted ArduCopter on the other side of the mission's sender, on a fast clock.

    It boots (no LOCAL_POSITION_NED before ``pos_at`` s, arming refused with ArduPilot's texts before
    ``arm_at`` s), answers DO_SET_MODE and arming, climbs on MAV_CMD_NAV_TAKEOFF in GUIDED, and
    disarms by itself ``disarm_delay`` s after arming without a take-off, as ArduPilot's DISARM_DELAY.
    The first ``lose_takeoffs`` take-offs are accepted and then never flown (a lost climb).
    """

    def __init__(self, mission: Mission, state: VehicleState, waits: Waits, pos_at: float = 0.3, arm_at: float = 0.8,
                 disarm_delay: float = 0.6, lose_takeoffs: int = 0, refuse_modes: tuple[str, ...] = ()) -> None:
        self.mission, self.state, self.waits = mission, state, waits
        self.mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
        self.pos_at, self.arm_at, self.disarm_delay = pos_at, arm_at, disarm_delay
        self.lose_takeoffs, self.refuse_modes = lose_takeoffs, refuse_modes
        self.t0 = time.monotonic()
        self.mode, self.armed, self.armed_at, self.z, self.climb_to = "STABILIZE", False, 0.0, 0.0, None
        self.takeoffs: list[float] = []  # NAV_TAKEOFF param7 of each accepted take-off
        self.arm_refusals = 0
        self.disarms = 0
        self.texts: list[str] = []

    def now(self) -> float:
        return time.monotonic() - self.t0

    def _deliver(self, msg) -> None:
        msg.pack(self.mav)
        if self.state.update(msg):
            if msg.get_type() == "HEARTBEAT":
                self.mission.on_heartbeat()
            elif msg.get_type() == "COMMAND_ACK":
                self.mission.on_ack(msg)
            self.waits.changed()

    def heartbeat(self) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self._deliver(self.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                                APM_MODES[self.mode], M.MAV_STATE_ACTIVE))

    def text(self, text: str, severity: int = M.MAV_SEVERITY_CRITICAL) -> None:
        self.texts.append(text)
        self._deliver(self.mav.statustext_encode(severity, text.encode()))

    def ack(self, cmd: int, result: int) -> None:
        self._deliver(self.mav.command_ack_encode(cmd, result, 0, 0, 1, COMP_ID))

    # ------------------------------------------------------------ what the mission sends
    def receive(self, m) -> None:
        if m.get_type() != "COMMAND_LONG":
            return
        asyncio.get_running_loop().call_later(0.005, self._command, m)

    def _command(self, m) -> None:
        cmd = m.command
        if cmd == M.MAV_CMD_DO_SET_MODE:
            name = next((n for n, v in APM_MODES.items() if v == int(m.param2)), None)
            if name is None or name in self.refuse_modes:
                return self.ack(cmd, M.MAV_RESULT_FAILED)
            self.mode = name
            self.ack(cmd, M.MAV_RESULT_ACCEPTED)
            self.heartbeat()
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1:
            if self.now() < self.arm_at:
                self.arm_refusals += 1
                self.text("Arm: Need Position Estimate" if self.now() < self.pos_at else "Arm: Gyros inconsistent")
                return self.ack(cmd, M.MAV_RESULT_FAILED)
            self.armed, self.armed_at = True, self.now()
            self.text("Arming motors", M.MAV_SEVERITY_INFO)
            self.ack(cmd, M.MAV_RESULT_ACCEPTED)
            self.heartbeat()
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.mode != "GUIDED" or self.climb_to is not None:
                return self.ack(cmd, M.MAV_RESULT_FAILED)
            self.takeoffs.append(m.param7)
            self.ack(cmd, M.MAV_RESULT_ACCEPTED)
            if len(self.takeoffs) > self.lose_takeoffs:
                self.climb_to = m.param7
        else:
            self.ack(cmd, M.MAV_RESULT_ACCEPTED)

    # ------------------------------------------------------------ its own life
    async def run(self) -> None:
        last_hb = -1.0
        while True:
            t = self.now()
            if self.climb_to is not None and -self.z < self.climb_to:
                self.z -= 0.25
            if self.armed and self.climb_to is None and t - self.armed_at > self.disarm_delay:
                self.armed, self.disarms = False, self.disarms + 1
                self.text("Disarming motors", M.MAV_SEVERITY_INFO)
                self.heartbeat()
            if t - last_hb >= 0.1:
                last_hb = t
                self.heartbeat()
            ms = int(t * 1000) + 1
            self._deliver(self.mav.attitude_encode(ms, 0, 0, 0, 0, 0, 0))
            if t >= self.pos_at:
                self._deliver(self.mav.local_position_ned_encode(ms, 0, 0, self.z, 0, 0, 0))
            await asyncio.sleep(0.01)


class Tx:
    """The mission's sender: records everything and hands it to the fake autopilot."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=COMP_ID)
        self.sent, self.texts, self.autopilot = [], [], None

    def send(self, msg) -> None:
        self.sent.append(msg)
        if self.autopilot is not None:
            self.autopilot.receive(msg)

    def statustext(self, text: str, severity: str = "info") -> None:
        self.texts.append((text, severity))

    def commands(self, cmd: int) -> list:
        return [m for m in self.sent if m.get_type() == "COMMAND_LONG" and m.command == cmd]


@pytest.fixture
def fast(monkeypatch):
    """The mission's back-offs, shortened to the fake's clock."""
    monkeypatch.setattr(mission_mod, "ARM_RETRY_S", 0.1)
    monkeypatch.setattr(mission_mod, "TEXT_GRACE_S", 0.02)
    monkeypatch.setattr(mission_mod, "ANCHOR_RETRY_S", 0.1)


def _fly(ready_timeout: float = 5.0, **fake):
    """Fly the mission against a FakeArduCopter to ACTIVE, stop it, hand back; returns what happened."""
    async def main():
        state = VehicleState()
        cfg = DaemonConfig(url=parse_url("udpout:127.0.0.1:9"), log_dir=None, verbose=False, takeoff_alt=3.0,
                           ready_timeout_s=ready_timeout, takeoff_timeout_s=5.0, prestream_s=0.1)
        waits, tx, host = Waits(), Tx(), Host()
        m = Mission(cfg, host, state, tx, ControlTick(load_controller("pid"), cfg), waits)
        ap = FakeArduCopter(m, state, waits, **fake)
        tx.autopilot = ap
        waits.start()
        hb = ap.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_STANDBY)
        hb.pack(ap.mav)
        assert state.discover(hb)
        life = asyncio.create_task(ap.run())

        async def stop_when_active():
            while host.phase != ACTIVE:
                await asyncio.sleep(0.01)
            waits.request_stop(EXIT_OK, "done")

        stopper = asyncio.create_task(stop_when_active())
        try:
            await m.fly()
        except Stop as s:
            result = (s.code, s.reason)
        await m.hand_back()
        life.cancel()
        stopper.cancel()
        return result, ap, tx, host, state

    return asyncio.run(main())


def test_ardupilot_boots_then_guided_arm_and_takeoff_with_the_altitude_and_hands_back_in_loiter(fast):
    (code, reason), ap, tx, host, state = _fly()
    assert (code, reason) == (EXIT_OK, "done"), host.said
    # it waited for the position estimate, and asked again for the NED anchor meanwhile
    assert any("position estimate after" in s for s in host.said)
    assert len(tx.commands(M.MAV_CMD_REQUEST_MESSAGE)) > 2
    # arming was refused while booting, retried, reported with ArduPilot's reason, then accepted
    assert ap.arm_refusals >= 2
    refusals = [s for s in host.said if s.startswith("arming refused")]
    assert refusals and "FAILED: Arm: " in refusals[0]
    assert len(refusals) == len(set(refusals))  # each reason once
    # GUIDED before arming, NAV_TAKEOFF with the altitude in param7, one take-off only
    modes = [int(c.param2) for c in tx.commands(M.MAV_CMD_DO_SET_MODE)]
    assert modes[0] == APM_MODES["GUIDED"]
    first_arm = tx.sent.index(tx.commands(M.MAV_CMD_COMPONENT_ARM_DISARM)[0])
    assert tx.sent.index(tx.commands(M.MAV_CMD_DO_SET_MODE)[0]) < first_arm
    assert ap.takeoffs == [3.0] and ap.disarms == 0
    assert -state.local.z >= 0.9 * 3.0
    # handed back in LOITER
    assert modes[-1] == APM_MODES["LOITER"] and ap.mode == "LOITER"
    assert tx.texts[-1] == ("ARMOR: released, vehicle in LOITER", "info")


def test_ardupilot_auto_disarm_before_the_climb_retries_the_sequence_once(fast):
    (code, reason), ap, tx, host, _ = _fly(lose_takeoffs=1)
    assert (code, reason) == (EXIT_OK, "done"), host.said
    assert ap.takeoffs == [3.0, 3.0] and ap.disarms == 1
    assert any("disarmed before the climb" in s and "once more" in s for s in host.said)


def test_ardupilot_auto_disarm_twice_fails_clearly(fast):
    (code, reason), ap, tx, host, _ = _fly(lose_takeoffs=5)
    assert code == EXIT_ERROR and "disarmed before the climb" in reason and "2 times" in reason
    assert ap.takeoffs == [3.0, 3.0] and ap.disarms == 2


def test_arming_refused_past_the_ready_timeout_fails_with_the_reason(fast):
    (code, reason), ap, *_ = _fly(ready_timeout=1.0, arm_at=60.0)
    assert code == EXIT_ERROR and "arming refused for 1 s" in reason and "Arm: Gyros inconsistent" in reason
    assert ap.arm_refusals >= 3


def test_no_position_estimate_within_the_ready_timeout_is_a_refusal(fast):
    (code, reason), ap, *_ = _fly(ready_timeout=0.5, pos_at=60.0)
    assert code == EXIT_REFUSED and "position estimate (LOCAL_POSITION_NED)" in reason
    assert ap.arm_refusals == 0  # it never tried to arm a vehicle without a position estimate


def test_a_refused_loiter_hands_back_in_brake(fast):
    (code, _), ap, tx, host, _ = _fly(refuse_modes=("LOITER",))
    assert code == EXIT_OK
    modes = [int(c.param2) for c in tx.commands(M.MAV_CMD_DO_SET_MODE)]
    assert APM_MODES["LOITER"] in modes and modes[-1] == APM_MODES["BRAKE"] and ap.mode == "BRAKE"


def test_ardupilot_streams_ask_for_ekf_status_report_not_px4_messages():
    state = VehicleState(sysid=1, kind="ardupilot")
    cfg = DaemonConfig(url=parse_url("udpout:127.0.0.1:9"), log_dir=None, verbose=False)
    tx = Tx()
    Mission(cfg, Host(), state, tx, ControlTick(load_controller("pid"), cfg), Waits()).request_streams()
    asked = {int(c.param1) for c in tx.commands(M.MAV_CMD_SET_MESSAGE_INTERVAL)}
    assert apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT in asked and M.MAVLINK_MSG_ID_LOCAL_POSITION_NED in asked
    assert M.MAVLINK_MSG_ID_ESTIMATOR_STATUS not in asked and M.MAVLINK_MSG_ID_ODOMETRY not in asked


def test_simstate_decodes_to_ned_truth():
    assert "SIMSTATE" in TRUTH_MESSAGES
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    lat, lon = HOME[0] + 1e-4, HOME[1] - 2e-4  # about 11 m north, 18 m west
    m = mav.simstate_encode(0.1, -0.2, 1.5, 0, 0, -9.8, 0, 0, 0, round(lat * 1e7), round(lon * 1e7))
    m.pack(mav)
    rec = decode_truth(m, HOME)
    n, e, _ = ned_from_geodetic(round(lat * 1e7) / 1e7, round(lon * 1e7) / 1e7, HOME[2], HOME)
    assert rec.source == "SIMSTATE"
    assert rec.pos[0] == pytest.approx(n, abs=1e-6) and rec.pos[1] == pytest.approx(e, abs=1e-6)
    assert 10.5 < rec.pos[0] < 11.6 and -18.5 < rec.pos[1] < -17.5
    assert rec.euler == pytest.approx([0.1, -0.2, 1.5], abs=1e-6)
    assert math.isnan(rec.pos[2]) and all(math.isnan(v) for v in rec.vel)  # SIMSTATE carries neither
    assert decode_truth(m, None) is None


def test_a_chunked_statustext_is_joined_before_it_counts():
    state = VehicleState(sysid=1, kind="px4")
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    text = "Arming denied: Resolve system health failures first"  # 51 chars: two chunks
    seen = []
    for seq, part in enumerate((text[:50], text[50:])):
        m = mav.statustext_encode(M.MAV_SEVERITY_CRITICAL, part.encode(), 7, seq)
        m.pack(mav)
        assert state.update(m)
        seen.append(state.new_text)
    assert seen == [None, text] and state.last_text == text and state.texts == 1
    exact = "x" * 50  # exactly one field long: an empty chunk ends it
    for seq, part in enumerate((exact, "")):
        m = mav.statustext_encode(M.MAV_SEVERITY_INFO, part.encode(), 8, seq)
        m.pack(mav)
        state.update(m)
    assert state.last_text == exact and state.texts == 2
    plain = mav.statustext_encode(M.MAV_SEVERITY_INFO, b"Armed", 0, 0)
    plain.pack(mav)
    state.update(plain)
    assert state.new_text == "Armed" and state.texts == 3


@pytest.mark.parametrize("value", ["0", "-5", "nan", "inf"])
def test_a_bad_ready_timeout_is_one_line_error(value, capsys):
    from armor_mav.cli import main

    assert main(["connect", "--ready-timeout", value]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "--ready-timeout" in err[0], err
