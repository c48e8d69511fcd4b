"""Controllers for the daemon: the shipped ones from ``armor_mav.controllers`` by name.

A controller has ``reset()`` and ``act(obs) -> (action, info)``; ``info`` may carry
``mu``, ``sigma`` and ``attack_probs``. It must be deterministic: the same observations
after a reset give the same actions (the replay re-run relies on it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from armor_mav.observation import action_towards


class GoalPid:
    """The plain autopilot's choice: a setpoint straight towards the goal."""

    name = "pid"

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        return action_towards(obs), {}


def load(name: str) -> Any:
    """The controller called ``name``; ValueError/FileNotFoundError with a clear message otherwise."""
    try:
        from armor_mav.controllers import load_controller
    except ImportError:
        load_controller = None
    if load_controller is not None:
        return load_controller(name)
    if name == "pid":
        return GoalPid()
    raise ValueError(f"unknown controller {name!r} (available: pid)")


def describe(ctrl: Any, name: str) -> dict[str, Any]:
    """Metadata about a controller for the flight log (name, weights record when it has one)."""
    out: dict[str, Any] = {"controller": name, "class": type(ctrl).__name__}
    for attr in ("record", "weights_record", "weights", "info"):
        v = getattr(ctrl, attr, None)
        if isinstance(v, (dict, str)):
            out["weights_record"] = v
            break
    return out
