"""When the attack stops: error at attack end, worst error after it, error at mission end; flying on after the
attack leaves the judgement at attack end unchanged; campaigns table the three."""

from __future__ import annotations

import json

import numpy as np

from training.campaign import load_campaign, run_campaign
from training.evaluate import after_attack, attack_end_index, evaluate, summarise_after_attack


def test_after_attack_metrics_definition():
    active = np.array([False, True, True, True, False, False, False])
    errors = np.array([0.0, 1.0, 2.0, 3.0, 3.5, 6.0, 0.4])
    assert attack_end_index(active) == 4
    m = after_attack(errors, active)
    assert m == {"error_at_attack_end": 3.5, "worst_error_after_attack": 6.0, "error_at_mission_end": 0.4}
    # still under attack at the end, or never attacked: nothing after the attack to judge
    assert attack_end_index(np.array([False, True, True])) is None
    assert after_attack(errors[:3], np.array([False, True, True]))["error_at_attack_end"] is None
    settling = after_attack(np.array([5.0, 4.0, 3.0, 2.0, 1.0, 0.5, 0.3]), np.array([True, True] + [False] * 5))
    assert settling["error_at_attack_end"] == settling["worst_error_after_attack"] == 3.0
    s = summarise_after_attack([m, settling])
    assert s["missions_attack_ended"] == 2
    assert s["no_excursion"] == 0.5  # the first mission's error grew 2.5 m after the attack, the second's 0
    assert s["mission_end_0p5m"] == 1.0 and np.isclose(s["excursion_max"], 2.5)


def test_flying_on_keeps_the_judgement_at_attack_end():
    kw = dict(seed=1000, episode_s=80.0, progress=False, until_attack_end=True)
    stop = evaluate("pid", "gps", 2, **kw)
    on = evaluate("pid", "gps", 2, fly_on=True, **kw)
    for k in ("success_5m", "success_0p5m", "crash", "drift_mean", "final_distance_mean"):
        assert stop[k] == on[k], k
    assert on["fly_on"] and "fly_on" not in stop
    # stopping at attack end: the three errors are one; flying on: the mission end is later and PID settles
    for m in stop["per_mission_after_attack"]:
        assert m["error_at_attack_end"] == m["worst_error_after_attack"] == m["error_at_mission_end"]
    a = on["per_mission_after_attack"]
    assert [m["error_at_attack_end"] for m in a] == [m["error_at_attack_end"] for m in stop["per_mission_after_attack"]]
    assert all(m["worst_error_after_attack"] >= m["error_at_attack_end"] for m in a)
    # the plain autopilot flies back to the goal once GPS is honest (to within the GPS receiver's own wander)
    assert all(m["error_at_mission_end"] < min(2.5, m["worst_error_after_attack"]) for m in a)


def test_campaign_after_attack_table(tmp_path):
    f = tmp_path / "after.toml"
    f.write_text('name = "after"\nmissions = 1\nseed = 1000\ninjection = "estimator"\nuntil_attack_end = true\n'
                 'fly_on = true\ngoal_distance = [30, 60]\ncarrot_m = 15.0\ncontrollers = ["pid"]\n'
                 'attacks = ["none", "gps"]\n')
    rep = run_campaign(load_campaign(f), tmp_path / "out", workers=1, progress=False)
    md = (tmp_path / "out" / "results.md").read_text()
    assert "When the attack stops" in md and "| gps | pid | 1 |" in md
    assert "error_at_mission_end_mean" in (tmp_path / "out" / "results.csv").read_text()
    meta = json.loads((tmp_path / "out" / "results.json").read_text())["meta"]
    assert meta["fly_on"] and meta["goal_distance"] == [30.0, 60.0] and meta["carrot_m"] == 15.0
    gps = next(r for r in rep["results"] if r["attack"] == "gps")
    assert gps["missions_attack_ended"] == 1 and gps["error_at_mission_end_mean"] < 2.5
