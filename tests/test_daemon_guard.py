"""The hold guard puts each hold down to its cause: a stalled telemetry stream or a stuck control loop."""

from __future__ import annotations

import time

import numpy as np

from armor_mav.daemon.guard import HoldGuard


class _Tx:
    """Just what the guard uses of the sender: when the last setpoint went out, and sending a hold."""

    def __init__(self) -> None:
        self.last_setpoint_wall = time.monotonic()  # a setpoint just went out
        self.sent = 0

    def position_unlogged(self, sp) -> bool:
        self.sent += 1
        self.last_setpoint_wall = time.monotonic()
        return True


def _run_guard(loop_beats: bool, telemetry_age: float, seconds: float = 0.6) -> HoldGuard:
    tx = _Tx()
    guard = HoldGuard(tx, lambda: True, lambda: np.zeros(3), 0.2, lambda: telemetry_age)
    guard.start()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if loop_beats:
            guard.loop_beat()  # the watchdog's beat: the event loop is running
        time.sleep(0.02)
    guard.stop()
    assert tx.sent == guard.holds + guard.telemetry_holds > 0
    return guard


def test_loop_running_but_no_telemetry_is_telemetry_late():
    g = _run_guard(loop_beats=True, telemetry_age=1.0)
    assert g.telemetry_holds > 0 and g.holds == 0


def test_stuck_loop_is_controller_late_even_though_nothing_was_read():
    g = _run_guard(loop_beats=False, telemetry_age=1.0)  # a stuck loop reads nothing, so telemetry looks old too
    assert g.holds > 0 and g.telemetry_holds == 0


def test_loop_running_with_fresh_telemetry_is_controller_late():
    g = _run_guard(loop_beats=True, telemetry_age=0.0)
    assert g.holds > 0 and g.telemetry_holds == 0
