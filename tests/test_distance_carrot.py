"""Real distances: the lookahead carrot keeps O_t near, keeps a controller's O_t differences true across its
moves and waypoint switches, and far goals and waypoint missions fly; the extended attack range is opt-in."""

from __future__ import annotations

import numpy as np
import pytest

from armor_mav import observation as oc
from armor_mav.carrot import Carrot
from armor_mav.controllers import Controller, load_controller
from simulator.attacks import AttackSchedule, ScenarioError, make_attack, sample_attack, schedule_from_dict
from training.campaign import load_campaign
from training.common import make_env
from training.evaluate import env_settings, evaluate, fly_env_mission, mission_schedule


class Recorder(Controller):
    """Differences successive O_t as the student does, re-expressing the last one on goal_moved."""

    name = "recorder"

    def reset(self):
        self.prev, self.seen, self.deltas, self.moves = None, [], [], 0

    def goal_moved(self, shift_ned):
        self.prev[oc.OBS_POS] += shift_ned
        self.moves += 1

    def _act(self, obs, privileged):
        if self.prev is not None:
            self.deltas.append(obs[oc.OBS_POS] - self.prev[oc.OBS_POS])
        self.prev = obs.copy()
        self.seen.append(obs.copy())
        return oc.action_towards(obs), {}


def _obs(rel):
    return oc.build_observation(rel, (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0))


@pytest.mark.parametrize("step_m", [0.0, 5.0])
def test_carrot_keeps_goal_near_and_differences_true(step_m):
    inner = Recorder()
    c = Carrot(inner, 15.0, step_m)
    c.reset()
    rel = np.array([-100.0, 30.0, 4.0])
    motion = np.array([1.0, -0.3, -0.04])
    for _ in range(95):  # up to about 5 m short of the goal
        c.act(_obs(rel))
        rel = rel + motion
    seen = np.array([o[oc.OBS_POS] for o in inner.seen])
    assert np.hypot(seen[:, 0], seen[:, 1]).max() <= 15.0 + 1e-4  # never further than the lookahead
    np.testing.assert_allclose(seen[:, 2], 4.0 + motion[2] * np.arange(len(seen)), atol=1e-4)  # height error whole
    assert inner.moves >= 5  # the carrot moved on as the vehicle closed
    # every difference the controller saw is the vehicle's true motion, carrot moves or not
    np.testing.assert_allclose(np.array(inner.deltas), np.tile(motion, (len(inner.deltas), 1)), atol=1e-4)
    # once within the lookahead, the controller is handed the real goal
    c.act(_obs(np.array([3.0, 1.0, 0.0])))
    np.testing.assert_allclose(inner.seen[-1][oc.OBS_POS], [3.0, 1.0, 0.0], atol=1e-6)


def test_carrot_waypoint_switch_keeps_differences_true():
    inner = Recorder()
    c = Carrot(inner, 15.0, 5.0)
    c.reset()
    rel = np.array([-40.0, 0.0, 0.0])
    for _ in range(5):
        c.act(_obs(rel))
        rel = rel + [1.0, 0.0, 0.0]
    shift = np.array([0.0, -60.0, 0.0])  # old goal - new goal: the new goal is 60 m east
    c.goal_moved(shift)
    rel = rel + shift
    for _ in range(5):
        c.act(_obs(rel))
        rel = rel + [1.0, 0.0, 0.0]
    np.testing.assert_allclose(np.array(inner.deltas), [[1.0, 0.0, 0.0]] * len(inner.deltas), atol=1e-4)
    assert np.linalg.norm(inner.seen[-1][oc.OBS_POS]) <= 15.0 + 1e-4
    assert inner.seen[-1][1] < -5.0  # the carrot lies east now, on the way to the new goal


def test_carrot_moves_do_not_disturb_the_students_held_offset():
    """The student's running GPS-offset sum B reads O_t differences: a carrot move reported through goal_moved
    leaves it where it was, while the same move unreported reads as a spoofed position jump."""
    def run(report: bool) -> float:
        ctl = load_controller("armor")
        ctl.reset()
        rel = np.array([-14.0, 0.0, 0.0])
        before = None
        for k in range(60):
            if k == 40:
                before = ctl._student.offset.copy()
                shift = np.array([-10.0, 0.0, 0.0])
                if report:
                    ctl.goal_moved(shift)
                rel = rel + shift
            ctl.act(_obs(rel))
        return float(np.linalg.norm(ctl._student.offset - before))

    assert run(report=True) < 0.5 * run(report=False)


def test_far_goals_fly_with_the_carrot_and_widen_the_geofence():
    env = make_env(env_settings("observation", "control", 80.0, (90.0, 100.0)))
    assert env.unwrapped.bounds.max_xy >= 130.0
    env.close()
    assert make_env(env_settings("observation", "control", 80.0)).unwrapped.bounds.max_xy == 80.0
    r = evaluate("armor", "none", 1, seed=7000, episode_s=80.0, progress=False, goal_distance=(90.0, 100.0),
                 carrot_m=15.0)
    assert r["crash"] == 0.0 and r["success_5m"] == 1.0, r


def test_waypoint_mission_is_judged_at_the_final_goal():
    env = make_env(env_settings("observation", "control", 60.0))
    env.reset(seed=1)
    ctl = Carrot(load_controller("pid"), 15.0)
    f = fly_env_mission(ctl, env, 3, AttackSchedule([]), waypoints=[[20.0, 0.0, 0.0], [20.0, 20.0, 0.0]])
    env.close()
    assert f.success_5m and f.errors[-1] == pytest.approx(f.final_distance, abs=1e-9)
    assert f.errors.max() > 20.0  # it went round the waypoints, which lie over 20 m from the goal


def test_extended_range_is_opt_in():
    with pytest.raises(ScenarioError, match="outside"):
        make_attack("gps", magnitude=60.0, start=1.0, duration=30.0)
    assert make_attack("gps", magnitude=60.0, start=1.0, duration=30.0, ranges="extended").magnitude == 60.0
    with pytest.raises(ScenarioError, match="outside"):
        make_attack("gps", magnitude=120.0, ranges="extended")
    with pytest.raises(ScenarioError, match="ranges"):
        make_attack("gps", magnitude=10.0, ranges="huge")
    table = {"attack": [{"family": "gps", "magnitude": 80.0, "start": 2.0, "duration": 30.0}]}
    with pytest.raises(ScenarioError, match="outside"):
        schedule_from_dict(table)
    assert schedule_from_dict({**table, "ranges": "extended"}).specs[0].magnitude == 80.0
    # drawn magnitudes: the paper's draw is unchanged by the option, the extended one reaches past 20 m
    paper = [sample_attack("gps", np.random.default_rng(i)) for i in range(30)]
    assert paper == [sample_attack("gps", np.random.default_rng(i), ranges="paper") for i in range(30)]
    ext = [mission_schedule("gps", 1000, k, ranges="extended").specs[0].magnitude for k in range(30)]
    assert max(ext) > 20.0 and max(s.magnitude for s in paper) <= 20.0


def test_campaign_ranges_key(tmp_path):
    body = 'controllers = ["pid"]\n[[attack]]\nname = "far"\nfamily = "gps"\nmagnitude = 70.0\nstart = 2.0\n' \
           'duration = 30.0\n'
    (tmp_path / "paper.toml").write_text(body)
    with pytest.raises(ScenarioError, match="outside"):
        load_campaign(tmp_path / "paper.toml")
    (tmp_path / "ext.toml").write_text('ranges = "extended"\ngoal_distance = [5, 100]\ncarrot_m = 15.0\n' + body)
    c = load_campaign(tmp_path / "ext.toml")
    assert c.ranges == "extended" and c.goal_distance == (5.0, 100.0) and c.carrot_m == 15.0
    assert c.attacks[0].schedule(c.seed, 0).specs[0].magnitude == 70.0
    (tmp_path / "bad.toml").write_text('goal_distance = [50, 5]\ncontrollers = ["pid"]\nattacks = ["gps"]\n')
    with pytest.raises(ScenarioError, match="goal_distance"):
        load_campaign(tmp_path / "bad.toml")


class Believer(Recorder):
    """Reports a constant spoofed-offset belief through ``recon`` (its estimate of the clean O_t)."""

    offset = np.array([0.0, 20.0, 0.0])

    def _act(self, obs, privileged):
        a, _ = super()._act(obs, privileged)
        recon = obs / oc.OBS_SCALE
        recon[oc.OBS_POS] = (obs[oc.OBS_POS] - self.offset) / oc.OBS_SCALE[oc.OBS_POS]
        return a, {"recon": recon}


def test_carrot_is_placed_from_the_position_the_controller_believes():
    c = Carrot(Believer(), 15.0, 0.0)
    c.reset()
    rel = np.array([-100.0, 0.0, 0.0])
    c.act(_obs(rel))
    np.testing.assert_allclose(c.believed_offset, Believer.offset, atol=1e-3)
    c.act(_obs(rel + [5.0, 0.0, 0.0]))  # far enough on for the carrot to move nearer the goal
    want = c.carrot_offset(rel + [5.0, 0.0, 0.0] - Believer.offset)
    np.testing.assert_allclose(c.offset, want, atol=1e-6)  # on the line from the believed position, not the reported
    assert abs(c.offset[1]) > 15.0


class OffsetReporter(Recorder):
    """Reports its spoofed-offset belief as ``offset`` (m), as pid-ekf and armor-ekf do, and a contrary ``recon``."""

    offset = np.array([-20.0, 0.0, 0.0])

    def _act(self, obs, privileged):
        a, _ = super()._act(obs, privileged)
        return a, {"offset": self.offset.tolist(), "recon": obs / oc.OBS_SCALE}


def test_a_reported_offset_places_the_carrot_and_outranks_recon():
    """The carrot is placed from the position a controller's reported ``offset`` implies, even when its ``recon``
    says otherwise (here: no offset at all)."""
    c = Carrot(OffsetReporter(), 15.0, 0.0)
    c.reset()
    rel = np.array([-60.0, 0.0, 0.0])
    c.act(_obs(rel))
    np.testing.assert_allclose(c.believed_offset, OffsetReporter.offset)
    c.act(_obs(rel + [5.0, 0.0, 0.0]))
    want = c.carrot_offset(rel + [5.0, 0.0, 0.0] - OffsetReporter.offset)  # from 35 m short, not 55 m
    np.testing.assert_allclose(c.offset, want, atol=1e-6)


class Sinker(Controller):
    """Always asks for the deepest setpoint its action allows (a policy sinking on a low leg)."""

    name = "sinker"

    def _act(self, obs, privileged):
        return np.array([1.0, 0.0, 1.0], np.float32), {}


def test_the_setpoint_is_kept_above_the_floor_on_every_leg():
    c = Carrot(Sinker(), 15.0, 5.0, floor_m=1.0)
    c.reset()
    for rel_z, want in [(-4.0, 1.0), (0.0, 1.0 / 3.0), (2.5, -0.5), (6.0, -1.0)]:  # vehicle above / below the goal
        a, _ = c.act(_obs(np.array([-60.0, 0.0, rel_z])))
        assert abs(a[2] - want) < 1e-6
        setpoint_below_goal = rel_z + oc.ACTION_SCALE * a[2]
        assert setpoint_below_goal <= 1.0 + 1e-6 or a[2] == -1.0
        assert a[0] == 1.0  # only the vertical part is touched
    a, _ = c.act(_obs(np.array([3.0, 0.0, 2.5])))  # within the lookahead, the goal itself: the floor holds too
    assert abs(a[2] + 0.5) < 1e-6
    a, _ = c.act(_obs(np.array([3.0, 0.0, -6.0])))  # well above the goal: the policy's own descent
    assert a[2] == 1.0


class Dawdler(Controller):
    """Heads for the goal at a tenth of the action it could ask for (a learned policy's cautious cruise)."""

    name = "dawdler"

    def _act(self, obs, privileged):
        rel = np.asarray(obs[oc.OBS_POS], np.float64)
        return np.array([*(-0.1 * rel[:2] / np.hypot(rel[0], rel[1])), 0.05]), {}


def test_on_a_far_leg_the_carrot_flies_the_policys_direction_at_cruise():
    c = Carrot(Dawdler(), 15.0, 5.0)
    c.reset()
    a, _ = c.act(_obs(np.array([-60.0, 30.0, 0.0])))
    assert max(abs(a[0]), abs(a[1])) == pytest.approx(1.0)  # as far as one action allows...
    assert a[1] / a[0] == pytest.approx(-0.5, rel=1e-3)  # ...in the policy's own direction
    assert a[2] == pytest.approx(0.05)  # the vertical part is the policy's
    slow = Carrot(Dawdler(), 15.0, 5.0, cruise=False)
    slow.reset()
    a, _ = slow.act(_obs(np.array([-60.0, 30.0, 0.0])))
    assert np.hypot(a[0], a[1]) == pytest.approx(0.1)
    a, _ = c.act(_obs(np.array([3.0, 1.0, 0.0])))  # near the goal: the policy's own action
    assert np.hypot(a[0], a[1]) == pytest.approx(0.1)


def test_a_waypoint_flown_through_is_cruised_up_to():
    """Near a waypoint that more legs follow, the carrot keeps the cruise pace; near the last goal it does not."""
    c = Carrot(Dawdler(), 15.0, 5.0)
    c.reset()
    c.pass_through = True
    a, _ = c.act(_obs(np.array([3.0, 1.0, 0.0])))
    assert max(abs(a[0]), abs(a[1])) == pytest.approx(1.0)
    c.pass_through = False
    a, _ = c.act(_obs(np.array([3.0, 1.0, 0.0])))
    assert np.hypot(a[0], a[1]) == pytest.approx(0.1)
    c.pass_through = True
    c.reset()  # a new flight starts at its first goal, not flown through until the mission says so
    assert c.pass_through is False


def test_an_env_mission_flies_its_waypoints_through_and_stops_at_the_goal():
    env = make_env(env_settings("estimator", "control", 60.0, (30.0, 40.0)))
    ctl = Carrot(load_controller("pid"), 15.0, 5.0)
    seen = []
    real_act = ctl.act

    def spy(obs, **kw):
        seen.append(ctl.pass_through)
        return real_act(obs, **kw)

    ctl.act = spy
    f = fly_env_mission(ctl, env, 7, AttackSchedule([]), waypoints=[[15.0, 15.0, 0.0]])
    env.close()
    assert seen[0] is True and seen[-1] is False  # through the waypoint, then stopping at the goal
    assert f.success_5m
