"""The replay figures as a reader sees them: which panels, which legend entries, one line per controller."""

from __future__ import annotations

import matplotlib
import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from test_replay import _write_flight

from armor_mav import replay, replay_plot
from armor_mav.flightlog import FlightLog, flight_filename

matplotlib.use("Agg")


def _write_pid_flight(path, controller: str = "pid") -> None:
    """A flight without attack head: ticks with no attack_probs or sigma, ground truth 2 m east of the estimate."""
    log = FlightLog(path, {"controller": controller})
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    t0 = 1_000_000_000_000
    for k in range(300):
        t_ns = t0 + int(k * 1e9 / 30)
        pos = [k / 30.0, 0.0, -5.0]
        log.write("/armor/tick", {"tick": k, "t_boot": 5.0 + k / 30.0, "goal": [10.0, 0.0, -5.0], "pos": pos,
                                  "obs": [0.0] * 12, "action": [0.0] * 3, "reset": k == 0, "ok": True}, t_ns)
        log.write("/sim/ground_truth", {"pos": [pos[0], 2.0, -5.0]}, t_ns)
        m = mav.local_position_ned_encode(int((5.0 + k / 30.0) * 1000), *pos, 0.0, 0.0, 0.0)
        m.pack(mav)
        log.mavlink("rx", m, t_ns)
    log.close()


def _titles(fig) -> list[str]:
    return [ax.get_title() for ax in fig.axes]


def _legend(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def test_a_controller_without_attack_head_gets_no_empty_panels(tmp_path):
    _write_pid_flight(tmp_path / "p.mcap")
    fl = replay.load(tmp_path / "p.mcap")
    assert fl.controller == "pid"
    assert replay_plot.panels(fl) == ["distance", "altitude"]
    fig = replay_plot.figure(fl)
    assert not any("attack probabilities" in t or "sigma" in t for t in _titles(fig))
    dist = fig.axes[1]
    assert dist.get_title() == "distance to goal and spoof offset"
    lines = {ln.get_label(): ln for ln in dist.get_lines()}
    assert {"true distance to goal", "estimated distance to goal", "spoof offset |estimate - truth|"} <= set(lines)
    offset = lines["spoof offset |estimate - truth|"].get_ydata()
    assert np.allclose(offset[np.isfinite(offset)], 2.0)  # estimate minus truth
    assert all(ax.get_shared_x_axes().joined(fig.axes[1], ax) for ax in fig.axes[1:])  # one time axis


def test_estimate_truth_colours_windows_alerts_and_threshold(tmp_path):
    _write_flight(tmp_path / "f.mcap")  # an attack head, a GPS window 20-40 s, one alert at 21.5 s
    fl = replay.load(tmp_path / "f.mcap")
    assert replay_plot.panels(fl) == ["distance", "altitude", "attack probabilities", "latent sigma"]
    fig = replay_plot.figure(fl)
    top, *time_axes = fig.axes
    colours: dict[str, set] = {"estimate": set(), "truth": set()}
    for ax in (top, time_axes[1]):
        for ln in ax.get_lines():
            if ln.get_label() in colours:
                colours[ln.get_label()].add(ln.get_color())
    assert colours == {"estimate": {replay_plot.ESTIMATE}, "truth": {replay_plot.TRUTH}}
    assert "attack window" in _legend(top)  # the window on the top view too
    assert all("attack window" in _legend(ax) for ax in time_axes)
    probs = _legend(time_axes[2])
    assert "alert threshold 0.6" in probs
    assert any(t.startswith("alert 'GPS spoofing suspected' at 21.5") for t in probs), probs


def test_the_comparison_has_one_line_per_controller(tmp_path):
    flights = []
    for name in ("armor", "pid", "pid-ekf"):
        _write_pid_flight(tmp_path / f"log{len(flights)}.mcap", name)
        flights.append(replay.load(tmp_path / f"log{len(flights)}.mcap"))
    fig = replay_plot.comparison(flights)
    dist = fig.axes[1]
    assert [ln.get_label() for ln in dist.get_lines() if not ln.get_label().startswith(("_", "5 m"))] == \
        ["armor", "pid", "pid-ekf"]
    png = replay_plot.compare(flights, tmp_path / "c.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_log_files_are_named_after_the_controller():
    assert flight_filename(1, "pid-ekf", t=0).startswith("pid-ekf-19700101T000000Z-sys1")
    assert flight_filename(2, "../x y", t=0).startswith("x_y-")  # never a path
    assert flight_filename(1, None, t=0).startswith("flight-")
