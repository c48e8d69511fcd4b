"""Controllers for the daemon: the shipped ones from :mod:`armor_mav.controllers` by name, adapted for a tick.

A controller has ``reset()`` and ``act(obs) -> (action, info)``; ``info`` may carry ``mu``,
``sigma`` and ``attack_probs``. It must be deterministic: the same observations after a reset
give the same actions (the replay re-run relies on it), so torch runs on one thread.

Weights: the ARMOR family (``controllers.SAME_ON_BOTH_FORMATS``) loads from the numpy copy ``NAME.npz`` whenever
it exists - the same actions bit for bit as the ``.pt``, without importing torch. The torch-stepped controllers
(baseline-rl, rarl, hrp) load the ``.pt`` where torch is installed and the ``.npz`` where it is not (a light
install on a companion computer); those agree to float32 rounding, so a re-run on the other kind of install
reports a difference of that size.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from armor_mav.observation import ATTACK_CLASSES


def weights_format(name: str, weights_dir: str | Path | None = None) -> str | None:
    """The weight file format :func:`load` reads for ``name``: "npz" or "pt"; None for pid and pid-ekf."""
    from armor_mav.controllers import SAME_ON_BOTH_FORMATS, torch_available, weight_path

    try:
        npz = weight_path(name, weights_dir, "npz")
    except KeyError:
        return None
    if not torch_available() or (name in SAME_ON_BOTH_FORMATS and npz.is_file()):
        return "npz"
    return "pt"


def load(name: str, weights_dir: str | Path | None = None) -> Any:
    """The controller called ``name``; ValueError with a one-line message when it cannot be loaded."""
    from armor_mav.controllers import NAMES, load_controller

    if name not in NAMES:
        raise ValueError(f"unknown controller {name!r}; expected one of {', '.join(NAMES)}")
    fmt = weights_format(name, weights_dir)
    if fmt == "pt":
        import torch

        torch.set_num_threads(1)
    ctrl = load_controller(name, weights_dir, fmt)
    if getattr(ctrl, "needs_privileged", False):
        raise ValueError(f"controller {name!r} needs the simulator's privileged state and cannot fly a vehicle")
    return ctrl


def fast_act(ctrl: Any) -> Callable[[np.ndarray], tuple[np.ndarray, dict]]:
    """``ctrl.act`` under ``torch.inference_mode`` (faster than no_grad alone, same numbers) for a controller that
    runs torch modules; the others' ``act`` as it is."""
    if not getattr(ctrl, "uses_torch", True):
        return ctrl.act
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
    """Flight-log metadata about a controller: its name and, for learned ones, the weight file :func:`load` reads
    (``weights_file``, ``weights_format``, ``weights_sha256``) and its record."""
    from armor_mav.controllers import weight_path

    out: dict[str, Any] = {"controller": name}
    fmt = weights_format(name, weights_dir)
    if fmt is None:
        return out  # pid: no weights
    path = weight_path(name, weights_dir, fmt)
    out["weights_file"] = str(path)
    out["weights_format"] = fmt
    if path.is_file():
        out["weights_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    rec = path.with_suffix(".json")  # one record for both formats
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
