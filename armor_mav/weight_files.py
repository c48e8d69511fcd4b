"""Weight files: the networks of :mod:`armor_mav.models` on disk, with their JSON records.

Weight files are ``torch.save`` dicts of plain tensors and strings, read back with
``torch.load(weights_only=True)``; each has a JSON record beside it (``NAME.json``) whose ``architecture``
must agree with the file and whose ``sha256`` must match its bytes. An architecture is, per module, its
class name and the keyword arguments that rebuild it (the module's ``arch()``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import nn

FORMAT = "armor-mav-weights/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

# Architecture options renamed since older records were written: old name -> (new name, conversion).
RENAMED_OPTIONS = {"action_lags": ("lagged_actions", bool)}


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def architecture(modules: dict[str, nn.Module]) -> dict:
    return {k: {"class": type(m).__name__, **m.arch()} for k, m in modules.items()}


def save_weights(path: str | Path, name: str, modules: dict[str, nn.Module], record: dict) -> dict:
    """Write ``path`` (.pt) and its JSON record ``path.with_suffix('.json')``; returns the record."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "name": name, "architecture": json.dumps(architecture(modules), sort_keys=True),
               "state": {k: {p: t.detach().cpu().clone() for p, t in m.state_dict().items()}
                         for k, m in modules.items()}}
    torch.save(payload, path)
    rec = {"name": name, "format": FORMAT, "file": path.name, "sha256": sha256(path),
           "architecture": architecture(modules), **record}
    path.with_suffix(".json").write_text(json.dumps(rec, indent=2, sort_keys=True) + "\n")
    return rec


def _read_record(path: Path, arch: dict) -> dict:
    """The JSON record beside weight file ``path``, checked against the file's architecture and bytes."""
    rpath = path.with_suffix(".json")
    if not rpath.is_file():
        raise ValueError(f"weight file {path.name} has no JSON record {rpath.name}")
    try:
        record = json.loads(rpath.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"JSON record {rpath.name} is not valid JSON: {e}") from None
    if record.get("architecture") != arch:
        raise ValueError(f"JSON record {rpath.name} does not match {path.name}: architecture differs")
    if record.get("sha256") != sha256(path):
        raise ValueError(f"JSON record {rpath.name} does not match {path.name}: sha256 differs")
    return record


def _build(path: Path, key: str, spec: dict) -> nn.Module:
    """A fresh module from its architecture entry (older option names read as today's)."""
    from armor_mav.models import MODULES  # imported here: armor_mav.models re-exports this module's names

    options = dict(spec)
    cls = MODULES.get(options.pop("class", None))
    if cls is None:
        raise ValueError(f"weight file {path.name}: unknown or missing module {key!r}")
    for old, (new, convert) in RENAMED_OPTIONS.items():
        if old in options:
            options[new] = convert(options.pop(old))
    try:
        return cls(**options)
    except TypeError as e:  # an option this version of the class does not have
        raise ValueError(f"weight file {path.name}: module {key} ({cls.__name__}) cannot be built: {e}") from None


def load_weights(path: str | Path, check_record: bool = True) -> tuple[dict[str, nn.Module], dict]:
    """Load a weight file into fresh modules; raise ValueError (one line) if anything disagrees."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"weight file {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt, truncated, or not a torch file
        raise ValueError(f"weight file {path.name} is corrupt or not a torch weight file "
                         f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"weight file {path.name} is not an {FORMAT} file")
    arch = json.loads(payload["architecture"])
    record = _read_record(path, arch) if check_record else {}
    modules: dict[str, nn.Module] = {}
    for key, spec in arch.items():
        if key not in payload["state"]:
            raise ValueError(f"weight file {path.name}: unknown or missing module {key!r}")
        m = _build(path, key, spec)
        state = payload["state"][key]
        expected = m.state_dict()
        if set(state) != set(expected):
            raise ValueError(f"weight file {path.name}: module {key} has tensors {sorted(set(state) ^ set(expected))} "
                             "that do not match its architecture")
        for p, t in state.items():
            if tuple(t.shape) != tuple(expected[p].shape):
                raise ValueError(f"weight file {path.name}: {key}.{p} has shape {tuple(t.shape)}, "
                                 f"architecture needs {tuple(expected[p].shape)}")
        m.load_state_dict(state)
        m.eval()
        modules[key] = m
    return modules, record
