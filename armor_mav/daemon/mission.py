"""The mission sequence, as async steps that await the vehicle (in the manner of a MAVSDK script).

Discover the autopilot -> request telemetry -> wait, through the autopilot's boot, for its position
estimate -> optionally arm (retried while the pre-arm checks refuse) and take off -> stream hold
setpoints, then ask for OFFBOARD (PX4) / GUIDED (ArduPilot) and confirm it from the heartbeat ->
control until a stop is requested -> hand the vehicle back in HOLD (PX4) / LOITER, else BRAKE
(ArduPilot), or LAND. Commands await their COMMAND_ACK future, mode changes await the heartbeat that
shows the mode, and every wait ends at once on a stop request (:mod:`.waiting`).

Take-off: PX4 arms, then climbs on NAV_TAKEOFF to MIS_TAKEOFF_ALT. ArduPilot switches to GUIDED,
arms and gets NAV_TAKEOFF with the altitude at once, since it disarms by itself a few seconds after
arming without a climb (DISARM_DELAY); if it disarms before the climb, the sequence runs once more.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.daemon import phases as ph
from armor_mav.daemon.autopilot_modes import ARDUPILOT, generic_mode, set_mode_params
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import AUTOPILOT_COMP_ID, COMP_ID
from armor_mav.daemon.phases import Stop
from armor_mav.daemon.sender import Sender
from armor_mav.daemon.tick import ControlTick
from armor_mav.daemon.vehicle_state import VehicleState
from armor_mav.daemon.waiting import Waits

# Streams we ask for (Hz; None = the control rate, 0 = off). What O_t needs at the control rate,
# raw IMU at a rate useful for looking into an attack afterwards, duplicates of O_t off.
STREAMS = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: None, mavlink.MAVLINK_MSG_ID_ATTITUDE: None,
           mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5,
           mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 10, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0,
           mavlink.MAVLINK_MSG_ID_ODOMETRY: 0,
           # E_t's sensor messages, at PX4's ONBOARD rates (an ArduPilot streams them on request too)
           mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD: 10, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 10,
           mavlink.MAVLINK_MSG_ID_ALTITUDE: 10, mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1}
# Messages requested once: where local NED is anchored.
REQUESTED = (mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
# ArduPilot: EKF_STATUS_REPORT instead of PX4's ESTIMATOR_STATUS, OPTICAL_FLOW instead of OPTICAL_FLOW_RAD, and no
# ODOMETRY (it has no stream for either of the two it lacks)
ARDUPILOT_STREAMS = {**{k: v for k, v in STREAMS.items() if k not in (mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
                                                                       mavlink.MAVLINK_MSG_ID_ODOMETRY,
                                                                       mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD)},
                     apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1, mavlink.MAVLINK_MSG_ID_OPTICAL_FLOW: 10}
ANCHOR_RETRY_S = 2.0  # while booting: ask again for the NED anchor this often
ARM_RETRY_S = 1.5  # between two arming attempts the autopilot refused
TEXT_GRACE_S = 0.2  # after a refusal, for the autopilot's STATUSTEXT saying why
TAKEOFF_TRIES = 2  # ArduPilot: GUIDED -> arm -> NAV_TAKEOFF, once more after an auto-disarm
ACK_WAIT_S = 1.5  # after an accepted DO_SET_MODE, how long to wait for a heartbeat showing the mode
REFUSED_PAUSE_S = 0.2  # after a refused DO_SET_MODE, before asking again


class PhaseHost(Protocol):
    """What the mission needs from the service around it."""

    phase: str

    def set_phase(self, phase: str, reason: str = "") -> None: ...

    def say(self, text: str) -> None: ...


class Mission:
    def __init__(self, cfg: DaemonConfig, host: PhaseHost, state: VehicleState, tx: Sender, tick: ControlTick,
                 waits: Waits) -> None:
        self.cfg, self.host, self.state, self.tx, self.tick, self.waits = cfg, host, state, tx, tick, waits
        self.requested_mode = ""
        self.offboard_engaged = False  # from then on, hand back on exit
        self.offboard_confirmed = False
        self.requested_shown = False  # a heartbeat showed the requested mode (believed or not): never ask again
        self.offboard_shown = False  # a heartbeat showed OFFBOARD after we asked for it
        self._away_run = 0  # heartbeats in a row since then that show another mode
        self._mode_seen: asyncio.Future | None = None
        self._acks: dict[int, asyncio.Future] = {}

    # ------------------------------------------------------------ what the receive path tells us
    def on_heartbeat(self) -> None:
        """After each heartbeat: confirm a requested mode; yield when someone else changed it."""
        st = self.state
        if self.requested_mode and st.shown_mode == self.requested_mode:
            self.requested_shown = True
        if self._mode_seen is not None and not self._mode_seen.done() and st.mode == self.requested_mode:
            self._mode_seen.set_result(True)
        offboard = generic_mode(st.kind, "offboard")
        if self.offboard_engaged and self.requested_mode == offboard and st.shown_mode == offboard:
            self.offboard_shown = True
        if self.offboard_shown:
            self._away_run = 0 if st.shown_mode == offboard else self._away_run + 1
        if self.offboard_engaged and st.mode == offboard and self.requested_mode == offboard:
            self.offboard_confirmed = True
        released = self.host.phase in (ph.HANDBACK, ph.DONE, ph.YIELDED, ph.REBOOTED)
        # once OFFBOARD was shown (even before it was believed), another mode held as long as a change must be
        # is someone else's (pilot, GCS, the autopilot's failsafe), unless the autopilot just rebooted
        away = self._away_run >= st.mode_heartbeats and st.shown_mode != offboard
        if (self.offboard_confirmed and st.mode != offboard or away) and not released:
            if st.reboot_suspected():
                self.rebooted(st.reboot_sign)
            else:
                self.yield_to(st.shown_mode if away else st.mode)

    def rebooted(self, sign: str) -> None:
        """The autopilot restarted under us: stop commanding now; nothing to hand back."""
        if self.host.phase in (ph.DONE, ph.YIELDED, ph.REBOOTED):
            return
        self.host.set_phase(ph.REBOOTED, sign)
        self.tx.statustext("ARMOR: autopilot rebooted, stopping", "warning")
        self.waits.request_stop(ph.EXIT_REBOOTED, f"autopilot rebooted ({sign})")

    def yield_to(self, mode: str) -> None:
        """Someone else took over: stop commanding now."""
        self.host.set_phase(ph.YIELDED, f"mode changed to {mode}")
        self.tx.statustext(f"ARMOR: yielding, mode is {mode}", "warning")
        self.waits.request_stop(ph.EXIT_YIELDED, f"yielded to the pilot (mode {mode})")

    def on_ack(self, m: Any) -> None:
        if m.target_system in (0, self.tx.mav.srcSystem) and m.target_component in (0, COMP_ID):
            fut = self._acks.get(m.command)
            if fut is not None and not fut.done() and m.result != mavlink.MAV_RESULT_IN_PROGRESS:
                fut.set_result(int(m.result))

    # ------------------------------------------------------------ commands
    def _command_long(self, cmd: int, confirmation: int, *params: float) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        return self.tx.mav.command_long_encode(self.state.sysid or 1, AUTOPILOT_COMP_ID, cmd, confirmation, *p)

    async def command(self, cmd: int, *params: float, timeout: float = 0.5, retries: int = 3,
                      check_stop: bool = True) -> int | None:
        """COMMAND_LONG with retries; returns the MAV_RESULT or None if never acknowledged."""
        fut = asyncio.get_running_loop().create_future()
        self._acks[cmd] = fut
        try:
            for attempt in range(retries):
                self.tx.send(self._command_long(cmd, attempt, *params))
                if await self.waits.done(fut, timeout, interruptible=check_stop):
                    return fut.result()
            return None
        finally:
            self._acks.pop(cmd, None)

    async def set_mode(self, what: str, confirm_s: float, check_stop: bool = True) -> bool:
        """DO_SET_MODE to the autopilot's mode for ``what``; True once a heartbeat shows it."""
        name = generic_mode(self.state.kind, what)
        # once a heartbeat has shown the mode we never ask again: if it changes after that,
        # someone else changed it, and we do not fight them
        # (a heartbeat that shows it is enough to stop asking: believing it takes two, see VehicleState)
        self.requested_mode, self.requested_shown = name, False
        seen = self._mode_seen = asyncio.get_running_loop().create_future()
        if self.state.mode == name:
            seen.set_result(True)
        end = time.monotonic() + confirm_s
        while time.monotonic() < end and not seen.done() and not self.requested_shown:
            res = await self.command(mavlink.MAV_CMD_DO_SET_MODE, *set_mode_params(self.state.kind, name),
                                     check_stop=check_stop)
            if res == mavlink.MAV_RESULT_ACCEPTED:
                await self.waits.done(seen, ACK_WAIT_S, interruptible=check_stop)
            elif res is not None and not seen.done():
                await asyncio.sleep(REFUSED_PAUSE_S)
        if not seen.done() and self.requested_shown:
            await self.waits.done(seen, max(0.0, end - time.monotonic()), interruptible=check_stop)
        if check_stop:
            self.waits.check()
        return seen.done()

    def request_streams(self) -> None:
        """SET_MESSAGE_INTERVAL for the telemetry we use, REQUEST_MESSAGE for the NED anchor."""
        streams = ARDUPILOT_STREAMS if self.state.kind == ARDUPILOT else STREAMS
        for msg_id, hz in streams.items():
            interval = -1 if hz == 0 else int(1e6 / (self.cfg.rate_hz if hz is None else hz))
            self.tx.send(self._command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval))
        self.request_anchor()

    def request_anchor(self) -> None:
        for msg_id in REQUESTED:
            self.tx.send(self._command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id))

    # ------------------------------------------------------------ the sequence
    async def fly(self) -> None:
        """From discovery to control; returns only by raising :class:`Stop`."""
        cfg, st, waits = self.cfg, self.state, self.waits
        self.host.say(f"waiting for an autopilot heartbeat on {cfg.url}")
        await waits.until(lambda: st.sysid is not None and st.heartbeats > 0, cfg.discover_timeout_s,
                          "an autopilot heartbeat", ph.EXIT_REFUSED)
        self.host.set_phase(ph.SETUP)
        ready_by = time.monotonic() + cfg.ready_timeout_s
        self.request_streams()
        await waits.until(lambda: st.attitude is not None, cfg.telemetry_timeout_s,
                          "LOCAL_POSITION_NED and ATTITUDE telemetry", ph.EXIT_REFUSED)
        await self._wait_position(ready_by)
        if not st.in_air():
            if cfg.takeoff_alt is None:
                raise Stop(ph.EXIT_REFUSED, "the vehicle is on the ground: pass --takeoff ALT to take off")
            await self._takeoff(cfg.takeoff_alt, ready_by)
        self.tick.safety.reset(st.position())
        self.host.set_phase(ph.PRESTREAM)
        t_start = st.local.time_boot_ms
        await waits.until(lambda: st.local.time_boot_ms - t_start >= cfg.prestream_s * 1000, 10.0,
                          "telemetry during the setpoint pre-stream")
        self.offboard_engaged = True
        self.tick.request_reset()
        if not await self.set_mode("offboard", cfg.mode_timeout_s):
            if self.offboard_shown:  # it entered, and someone else took it over at once
                self.yield_to(st.shown_mode)
                self.waits.check()
            raise Stop(ph.EXIT_ERROR, f"the autopilot did not enter {generic_mode(st.kind, 'offboard')}")
        self.host.set_phase(ph.ACTIVE, f"{st.mode} confirmed by heartbeat, controller {cfg.controller}")
        self.tx.statustext(f"ARMOR: {cfg.controller} in control")
        await waits.stopped()

    def _last_words(self) -> str:
        return f"; the autopilot last said: {self.state.last_text!r}" if self.state.last_text else ""

    async def _wait_position(self, ready_by: float) -> None:
        """Through the autopilot's boot: wait for LOCAL_POSITION_NED (its position estimate), asking again
        for the NED anchor (GPS_GLOBAL_ORIGIN, HOME_POSITION) until one came."""
        st, waits = self.state, self.waits
        if st.local is not None:
            return
        self.host.say(f"waiting up to {self.cfg.ready_timeout_s:g} s for the autopilot's position estimate "
                      "(LOCAL_POSITION_NED): it may still be booting")
        t0 = time.monotonic()
        while not await waits.holds(lambda: st.local is not None,
                                    max(0.0, min(ANCHOR_RETRY_S, ready_by - time.monotonic()))):
            if time.monotonic() >= ready_by:
                raise Stop(ph.EXIT_REFUSED, f"timed out after {self.cfg.ready_timeout_s:g} s waiting for a position "
                                            f"estimate (LOCAL_POSITION_NED){self._last_words()}")
            if st.reference() is None:
                self.request_anchor()
        self.host.say(f"position estimate after {time.monotonic() - t0:.1f} s")

    async def _arm(self, ready_by: float) -> None:
        """Arm, asking again every ARM_RETRY_S while the autopilot refuses (its pre-arm checks), until ``ready_by``."""
        st = self.state
        said, refusals = "", 0
        while True:
            res = await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if res == mavlink.MAV_RESULT_ACCEPTED:
                if refusals:
                    self.host.say(f"armed after {refusals} refused attempts")
                return
            refusals += 1
            await self.waits.sleep(TEXT_GRACE_S)
            reason = result_name(res) + (f": {st.last_text}" if st.last_text else "")
            if time.monotonic() + ARM_RETRY_S > ready_by:
                raise Stop(ph.EXIT_ERROR, f"arming refused for {self.cfg.ready_timeout_s:g} s ({reason})")
            if reason != said:
                self.host.say(f"arming refused ({reason}); asking again every {ARM_RETRY_S:g} s")
                said = reason
            await self.waits.sleep(ARM_RETRY_S - TEXT_GRACE_S)

    async def _takeoff(self, alt: float, ready_by: float) -> None:
        self.host.set_phase(ph.TAKEOFF, f"to {alt:.1f} m")
        if self.state.kind == ARDUPILOT:
            await self._takeoff_ardupilot(alt, ready_by)
        else:
            await self._takeoff_px4(alt, ready_by)
        self.host.say(f"at {-self.state.local.z:.1f} m")

    async def _takeoff_px4(self, alt: float, ready_by: float) -> None:
        st = self.state
        # PX4 climbs to MIS_TAKEOFF_ALT when NAV_TAKEOFF's altitude is NaN
        self.tx.send(self.tx.mav.param_set_encode(st.sysid, AUTOPILOT_COMP_ID, b"MIS_TAKEOFF_ALT", float(alt),
                                                  mavlink.MAV_PARAM_TYPE_REAL32))
        await asyncio.sleep(0.1)
        if not st.armed:
            await self._arm(ready_by)
        nan = float("nan")
        res = await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan)
        if res != mavlink.MAV_RESULT_ACCEPTED:
            raise Stop(ph.EXIT_ERROR, f"take-off refused (result {res})")
        await self.waits.until(lambda: -st.local.z >= 0.9 * alt, self.cfg.takeoff_timeout_s, "the take-off altitude")

    async def _takeoff_ardupilot(self, alt: float, ready_by: float) -> None:
        """GUIDED -> arm -> NAV_TAKEOFF(alt) at once -> the climb; once more if it disarmed before climbing."""
        st = self.state
        nan = float("nan")
        why = ""
        for attempt in range(1, TAKEOFF_TRIES + 1):
            if attempt > 1:
                self.host.say(f"{why}: GUIDED, arm and take-off once more")
            if not await self.set_mode("offboard", self.cfg.mode_timeout_s):
                raise Stop(ph.EXIT_ERROR, "could not switch to GUIDED for take-off")
            if not st.armed:
                await self._arm(ready_by)
            res = await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, float(alt))
            if res == mavlink.MAV_RESULT_ACCEPTED:
                if await self._climb(alt):
                    return
                why = "the autopilot disarmed before the climb (its auto-disarm)"
            else:
                await self.waits.sleep(TEXT_GRACE_S)
                why = f"take-off refused ({result_name(res)}{': ' + st.last_text if st.last_text else ''})"
        raise Stop(ph.EXIT_ERROR, f"{why}, {TAKEOFF_TRIES} times: giving up")

    async def _climb(self, alt: float) -> bool:
        """Wait for 90 % of ``alt``: True there, False if the vehicle disarmed first."""
        st = self.state
        armed_seen = [st.armed]

        def climbed_or_disarmed() -> bool:
            armed_seen[0] = armed_seen[0] or st.armed
            return -st.local.z >= 0.9 * alt or (armed_seen[0] and not st.armed)

        await self.waits.until(climbed_or_disarmed, self.cfg.takeoff_timeout_s, "the take-off altitude")
        return -st.local.z >= 0.9 * alt

    async def hand_back(self) -> None:
        """Leave the vehicle in HOLD / LOITER (else BRAKE), or LAND; the service streams hold setpoints until the
        mode changed."""
        st = self.state
        if not self.offboard_engaged or self.host.phase in (ph.YIELDED, ph.REBOOTED) or \
                st.heartbeat_age() > self.cfg.heartbeat_timeout_s:
            return
        shown = self.offboard_confirmed or self.offboard_shown
        offboard = generic_mode(st.kind, "offboard")
        if shown and st.mode != offboard and st.shown_mode != offboard:
            return  # someone else already has it
        choices = ("land",) if self.cfg.land_at_end else ("hold", "brake") if st.kind == ARDUPILOT else ("hold",)
        self.host.set_phase(ph.HANDBACK, f"to {generic_mode(st.kind, choices[0])}")
        for what in choices:
            if await self.set_mode(what, 3.0, check_stop=False):
                self.tx.statustext(f"ARMOR: released, vehicle in {st.mode}")
                return
        self.tx.statustext(f"ARMOR: hand-back to {choices[0]} not confirmed", "error")


def result_name(result: int | None) -> str:
    """A COMMAND_ACK result's name (``TEMPORARILY_REJECTED``), or ``no answer``."""
    if result is None:
        return "no answer"
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result)
