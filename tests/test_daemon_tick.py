"""The control tick on its own: telemetry messages in, setpoint and report out, no link."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from armor_mav.carrot import Carrot
from armor_mav.controllers import load_controller
from armor_mav.daemon.alerts import AlertConfig
from armor_mav.daemon.config import DaemonConfig
from armor_mav.daemon.connection import parse_url
from armor_mav.daemon.phases import EXIT_ERROR, EXIT_OK
from armor_mav.daemon.records import AlertRecord, SafetyRecord
from armor_mav.daemon.tick import ControlTick, TickTrigger
from armor_mav.observation import ATTACK_CLASSES, action_towards, observation_from_mavlink, setpoint_from_action

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def lp(t_ms: int, x: float = 0.0, y: float = 0.0, z: float = -5.0, vx: float = 0.0):
    return MAV.local_position_ned_encode(t_ms, x, y, z, vx, 0.0, 0.0)


def att(t_ms: int, yaw: float = 0.1):
    return MAV.attitude_encode(t_ms, 0.01, -0.02, yaw, 0.0, 0.0, 0.0)


def config(**kw) -> DaemonConfig:
    return DaemonConfig(url=parse_url("udpout:127.0.0.1:9"), log_dir=None, verbose=False, **kw)


def run(tick: ControlTick, local, attitude, latency_us: float = 500.0):
    d = tick.decide(local, attitude)
    return d, tick.conclude(d, latency_us)


class Recording:
    """Wraps a controller: records resets and goal moves; ``fail``/``info`` change what act returns."""

    def __init__(self, inner=None, info=None, fail: bool = False) -> None:
        self.inner = inner or load_controller("pid")
        self.resets, self.moves, self.info, self.fail = 0, [], info, fail

    def reset(self) -> None:
        self.resets += 1
        self.inner.reset()

    def goal_moved(self, shift) -> None:
        self.moves.append(np.asarray(shift, float))

    def act(self, obs):
        if self.fail:
            raise RuntimeError("boom")
        a, info = self.inner.act(obs)
        return a, dict(info, **(self.info or {}))


def test_tick_sends_the_controllers_setpoint_and_records_it():
    tick = ControlTick(load_controller("pid"), config(waypoints=[(10.0, 0.0, -5.0)]))
    tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    m, a = lp(2000, 1.0, 0.5, -5.0, vx=0.3), att(2000)
    d, out = run(tick, m, a, latency_us=812.0)
    obs = observation_from_mavlink(m, a, np.array([10.0, 0.0, -5.0]))
    want = setpoint_from_action([1.0, 0.5, -5.0], action_towards(obs))
    assert d.verdict.ok and np.array_equal(d.verdict.setpoint, want)
    r = out.record
    assert (r.tick, r.t_boot, r.wp, r.ok, r.reason, r.latency_us) == (1, 2.0, 0, True, "", 812.0)
    assert r.obs == obs.tolist() and r.sent == want.tolist() and r.goal == [10.0, 0.0, -5.0]
    assert out.texts == [] and out.stops == [] and out.records == [] and out.distance == pytest.approx(9.0139, 1e-4)
    assert tick.ticks == 1 and tick.latencies_us == [812.0]


def test_a_hold_is_reported_once_per_reason():
    tick = ControlTick(load_controller("pid"), config(waypoints=[(500.0, 0.0, -5.0)]))  # outside the fence
    tick.safety.reset(np.array([99.0, 0.0, -5.0]))
    d1, out1 = run(tick, lp(1000, 99.0), att(1000))
    assert not d1.verdict.ok and np.array_equal(d1.verdict.setpoint, [99.0, 0.0, -5.0])
    assert out1.texts == [("ARMOR hold: setpoint outside geofence", "warning")]
    assert out1.records == [SafetyRecord("setpoint outside geofence", hold=[99.0, 0.0, -5.0])]
    _, out2 = run(tick, lp(1034, 99.0), att(1034))
    assert out2.texts == [] and out2.records == [] and not out2.record.ok


def test_a_failing_controller_holds_and_stops_with_an_internal_error():
    tick = ControlTick(Recording(fail=True), config())
    tick.safety.reset(np.array([1.0, 2.0, -5.0]))
    d, out = run(tick, lp(1000), att(1000))
    assert not d.verdict.ok and np.array_equal(d.verdict.setpoint, [1.0, 2.0, -5.0])  # the hold point
    assert out.error == "controller failed: RuntimeError: boom"
    assert out.texts[0] == ("ARMOR: controller error, holding", "error")
    assert out.stops == [(EXIT_ERROR, "controller failed: RuntimeError: boom")]


def test_no_attitude_means_a_non_finite_observation_and_a_hold():
    tick = ControlTick(load_controller("pid"), config())
    tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    d, out = run(tick, lp(1000), None)
    assert np.all(np.isnan(d.obs)) and not d.verdict.ok and "non-finite" in d.verdict.reason


def test_reset_waypoints_goal_reached_and_stop():
    ctrl = Recording()
    tick = ControlTick(ctrl, config(waypoints=[(0.0, 0.0, -5.0), (4.0, 0.0, -5.0)], settle_s=1.0,
                                    acceptance_radius=0.5, exit_at_goal=True))
    tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    tick.request_reset()
    outs = [run(tick, lp(1000 + 100 * k), att(1000 + 100 * k))[1] for k in range(12)]
    assert ctrl.resets == 1 and outs[0].record.reset and not outs[1].record.reset
    # 1 s inside the radius of waypoint 0: on to waypoint 1, the controller told the goal moved by old - new
    assert [o.record.wp for o in outs] == [0] * 11 + [1]
    assert outs[10].notes and outs[10].notes[0].startswith("waypoint 1 reached")
    assert len(ctrl.moves) == 1 and np.array_equal(ctrl.moves[0], [-4.0, 0.0, 0.0])
    outs = [run(tick, lp(3000 + 100 * k, 4.0), att(3000 + 100 * k))[1] for k in range(12)]
    reached = [o for o in outs if ("ARMOR: goal reached", "info") in o.texts]
    assert len(reached) == 1 and reached[0].stops == [(EXIT_OK, "goal reached")] and tick.mission_done


def test_fly_for_counts_autopilot_time_in_control():
    tick = ControlTick(load_controller("pid"), config(fly_for_s=2.0))
    tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    stops = [run(tick, lp(5000 + 500 * k), att(5000 + 500 * k))[1].stops for k in range(6)]
    assert stops == [[], [], [], [], [(EXIT_OK, "flew for 2 s")], [(EXIT_OK, "flew for 2 s")]]


def test_attack_alert_from_the_controllers_attack_head():
    probs = {c: 0.0 for c in ATTACK_CLASSES} | {"gps": 0.9}
    tick = ControlTick(Recording(info={"attack_probs": probs}), config(alerts=AlertConfig(confirm_s=0.5)))
    tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    outs = [run(tick, lp(1000 + 100 * k), att(1000 + 100 * k))[1] for k in range(8)]
    fired = [(k, o) for k, o in enumerate(outs) if o.alerts]
    assert [k for k, _ in fired] == [5]
    o = fired[0][1]
    assert o.texts == [("ARMOR: GPS spoofing suspected (p=0.90)", "warning")]
    rec = o.records[0]
    assert isinstance(rec, AlertRecord) and (rec.kind, rec.event, rec.t_boot, rec.t) == ("gps", "suspected", 1.5, 0.5)
    assert o.record.alerts_active == ["gps"] and outs[4].record.alerts_active == []
    assert o.record.info["attack_probs"][ATTACK_CLASSES.index("gps")] == 0.9
    assert [a.text for a in tick.alerts] == ["ARMOR: GPS spoofing suspected (p=0.90)"]


def test_trigger_pairs_position_with_attitude_and_limits_the_rate():
    trig = TickTrigger(30.0)
    m = lp(1000)
    assert trig.on_local(m, att(990)) == ()  # its ATTITUDE is older: wait for the one of the same instant
    assert trig.on_attitude(att(999)) == (m,)  # within 2 ms counts as the same instant
    # 100 Hz telemetry, each ATTITUDE right after its LOCAL_POSITION_NED: ticks at the 30 Hz control rate
    ticked = [t for t in range(1010, 2010, 10) if trig.on_local(lp(t), att(t - 10)) + trig.on_attitude(att(t))]
    assert len(ticked) == 30 and all(20 <= b - a <= 40 for a, b in zip(ticked, ticked[1:], strict=False))
    # a LOCAL_POSITION_NED whose ATTITUDE never came ticks when the next one arrives, before it
    trig = TickTrigger(30.0)
    a1, a2 = lp(5000), lp(5040)
    assert trig.on_local(a1, att(4000)) == ()
    assert trig.on_local(a2, att(5040)) == (a1, a2)
    # the autopilot restarted (its clock went back): ticks resume at once
    assert trig.on_local(lp(100), att(100)) != ()


def test_a_carrot_cruises_through_every_waypoint_but_the_last():
    ctrl = Carrot(load_controller("pid"), 15.0, 5.0)
    tick = ControlTick(ctrl, config(waypoints=[(0.0, 0.0, -5.0), (4.0, 0.0, -5.0)], settle_s=1.0,
                                    acceptance_radius=0.5))
    tick.safety.reset(np.array([0.0, 0.0, -5.0]))
    tick.request_reset()
    seen = []
    for k in range(12):
        run(tick, lp(1000 + 100 * k), att(1000 + 100 * k))
        seen.append(ctrl.pass_through)
    assert seen[0] is True and seen[-1] is False and tick.wp == 1
