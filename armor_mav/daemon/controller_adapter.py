"""Controllers for the daemon: the shipped ones from :mod:`armor_mav.controllers` by name, adapted for a tick.

A controller has ``reset()`` and ``act(obs) -> (action, info)``; ``info`` may carry ``mu``,
``sigma`` and ``attack_probs``. It must be deterministic: the same observations after a reset
give the same actions (the replay re-run relies on it), so torch runs on one thread.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from armor_mav.observation import ATTACK_CLASSES


def load(name: str, weights_dir: str | Path | None = None) -> Any:
    """The controller called ``name``; ValueError with a one-line message when it cannot be loaded."""
    import torch

    from armor_mav.controllers import NAMES, load_controller

    torch.set_num_threads(1)
    if name not in NAMES:
        raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(NAMES)}")
    ctrl = load_controller(name, weights_dir)
    if getattr(ctrl, "needs_privileged", False):
        raise ValueError(f"controller {name!r} needs the simulator's privileged state and cannot fly a vehicle")
    return ctrl


def fast_act(ctrl: Any) -> Callable[[np.ndarray], tuple[np.ndarray, dict]]:
    """``ctrl.act`` under ``torch.inference_mode`` (faster than no_grad alone, same numbers)."""
    try:
        import torch
    except ImportError:
        return ctrl.act

    def act(obs: np.ndarray) -> tuple[np.ndarray, dict]:
        with torch.inference_mode():
            return ctrl.act(obs)

    return act


def is_learned(name: str) -> bool:
    """True for a controller with trained weights: it was trained at the contract's CONTROL_HZ step."""
    from armor_mav.controllers import weight_path

    try:
        weight_path(name)
    except KeyError:
        return False
    return True


def describe(name: str, weights_dir: str | Path | None = None) -> dict[str, Any]:
    """Flight-log metadata about a controller: its name and, for learned ones, the weights record."""
    from armor_mav.controllers import weight_path

    out: dict[str, Any] = {"controller": name}
    try:
        path = weight_path(name, weights_dir)
    except KeyError:
        return out  # pid: no weights
    out["weights_file"] = str(path)
    if path.is_file():
        out["weights_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    rec = path.with_suffix(".json")
    if rec.is_file():
        try:
            out["weights_record"] = json.loads(rec.read_text())
        except ValueError:
            pass
    return out


def plain_info(info: dict[str, Any]) -> dict[str, Any]:
    """Controller info as JSON-ready values; ``attack_probs`` as a list in ATTACK_CLASSES order."""
    out: dict[str, Any] = {}
    for k, v in info.items():
        if k == "attack_probs" and isinstance(v, dict):
            v = [float(v.get(c, float("nan"))) for c in ATTACK_CLASSES]
        elif isinstance(v, (np.ndarray, np.generic)) or hasattr(v, "numpy"):
            v = np.asarray(v).tolist()
        out[k] = v
    return out
