"""The demo orchestration: SITL with the GPS scenario + connect, read back from the flight log."""

from __future__ import annotations

from armor_mav.demo_flight import run_demo


def test_demo_flight_pid(tmp_path):
    lines: list[str] = []
    (r,) = run_demo(tmp_path, controllers=("pid",), fly_for=12.0, printer=lines.append)
    assert r.exit_code == 0 and r.log.is_file() and (tmp_path / "pid.png").stat().st_size > 10_000
    w = r.summary["attacks"]
    assert len(w) == 1 and w[0]["sensor"] == "gps" and "gps drift 15 m" in w[0]["text"]
    # the spoof drags the plain PID away from the goal while it believes it is there
    assert r.summary["final_error_est_m"] < 1.5 and r.true_error_end_m > 1.5, r.summary
    assert any(line.startswith("pid ") for line in lines) and "attack announced by the SITL" in lines[-1]


def test_demo_flight_armor_cancels_the_spoof(tmp_path):
    """The README's main job with the shipped ARMOR: through the same 15 m drift it raises the GPS alert and
    ends near the goal (measured over eight runs: 2.7-4.7 m; the PID ends 15.0 m off)."""
    lines: list[str] = []
    (r,) = run_demo(tmp_path, controllers=("armor",), printer=lines.append)
    assert r.exit_code == 0 and r.log.is_file()
    assert any(a.startswith("ARMOR: GPS spoofing suspected") for a in r.alerts), r.alerts
    assert r.true_error_attack_end_m < 6.0 and r.true_error_end_m < 6.0, (r.true_error_attack_end_m, r.summary)
