"""Weight files: the networks of :mod:`armor_mav.models` on disk, with their JSON records.

Weight files are ``torch.save`` dicts of plain tensors and strings, read back with
``torch.load(weights_only=True)``; each has a JSON record beside it (``NAME.json``) whose ``architecture``
must agree with the file and whose ``sha256`` must match its bytes. An architecture is, per module, its
class name and the keyword arguments that rebuild it (the module's ``arch()``).

Beside each shipped ``NAME.pt`` lies ``NAME.npz``, the same tensors as numpy arrays, for a companion computer
without torch (:func:`export_npz` writes it from the ``.pt``, :func:`load_arrays` reads it with
``allow_pickle=False``). The one JSON record covers both: its ``numpy`` entry holds the ``.npz``'s sha256.
An ``.npz`` holds ``format``, ``name`` and ``architecture`` (JSON) as 0-d strings and each tensor as
``state/MODULE/PARAM``. torch is imported only by the functions that read or write ``.pt`` files.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from torch import nn

    from armor_mav.inference import Net

FORMAT = "armor-mav-weights/1"
NPZ_FORMAT = "armor-mav-weights-npz/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

# Architecture options renamed since older records were written: old name -> (new name, conversion).
RENAMED_OPTIONS = {"action_lags": ("lagged_actions", bool)}


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def architecture(modules: dict[str, nn.Module]) -> dict:
    return {k: {"class": type(m).__name__, **m.arch()} for k, m in modules.items()}


def save_weights(path: str | Path, name: str, modules: dict[str, nn.Module], record: dict) -> dict:
    """Write ``path`` (.pt) and its JSON record ``path.with_suffix('.json')``; returns the record."""
    import torch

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
    """The JSON record beside weight file ``path`` (.pt or .npz), checked against its architecture and bytes."""
    rpath = path.with_suffix(".json")
    if not rpath.is_file():
        raise ValueError(f"weight file {path.name} has no JSON record {rpath.name}")
    try:
        record = json.loads(rpath.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"JSON record {rpath.name} is not valid JSON: {e}") from None
    if record.get("architecture") != arch:
        raise ValueError(f"JSON record {rpath.name} does not match {path.name}: architecture differs")
    if path.suffix == ".npz":
        entry = record.get("numpy")
        if not isinstance(entry, dict):
            raise ValueError(f"JSON record {rpath.name} lists no numpy file: re-export {path.name} "
                             "(armor-mav weights export)")
        if entry.get("sha256") != sha256(path):
            raise ValueError(f"JSON record {rpath.name} does not match {path.name}: sha256 differs")
    elif record.get("sha256") != sha256(path):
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
    import torch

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


def npz_path(path: str | Path) -> Path:
    """The numpy copy that lies beside weight file ``path``."""
    return Path(path).with_suffix(".npz")


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(array), allow_pickle=False)
    return buf.getvalue()


def write_npz(path: str | Path, name: str, architecture_json: str, state: dict[str, dict[str, np.ndarray]]) -> Path:
    """Write an .npz weight file; the same arrays give the same bytes (fixed member order and time stamps)."""
    members = {"format": np.array(NPZ_FORMAT), "name": np.array(name), "architecture": np.array(architecture_json)}
    members.update({f"state/{k}/{p}": a for k, params in sorted(state.items()) for p, a in sorted(params.items())})
    path = Path(path)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for key, array in members.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, _npy(array))
    return path


def export_npz(path: str | Path) -> Path:
    """Write ``NAME.npz`` beside weight file ``NAME.pt`` (checked first) and list it in the JSON record."""
    import torch

    path = Path(path)
    load_weights(path)  # the .pt and its record must agree before we copy them
    payload = torch.load(path, map_location="cpu", weights_only=True)
    state = {k: {p: t.detach().cpu().numpy() for p, t in params.items()} for k, params in payload["state"].items()}
    out = write_npz(npz_path(path), payload["name"], payload["architecture"], state)
    rpath = path.with_suffix(".json")
    record = json.loads(rpath.read_text())
    record["numpy"] = {"file": out.name, "format": NPZ_FORMAT, "sha256": sha256(out)}
    rpath.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return out


def _check_npz_hash(path: Path) -> None:
    rpath = path.with_suffix(".json")
    try:
        entry = json.loads(rpath.read_text()).get("numpy") if rpath.is_file() else None
    except (json.JSONDecodeError, AttributeError):
        return  # _read_record says what is wrong with the record
    if isinstance(entry, dict) and entry.get("sha256") != sha256(path):
        raise ValueError(f"JSON record {rpath.name} does not match {path.name}: sha256 differs")


def load_arrays(path: str | Path, check_record: bool = True) -> tuple[dict[str, Net], dict]:
    """Load an .npz weight file (no pickle, no torch) into :class:`~armor_mav.inference.Net` per module, with the
    JSON record checked as for .pt; ValueError (one line) if anything disagrees."""
    from armor_mav.inference import Net

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"weight file {path} does not exist (a numpy copy is made from the .pt on a machine with "
                         "torch: armor-mav weights export)")
    if check_record:  # the bytes against the record before anything reads them
        _check_npz_hash(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            members = {k: z[k] for k in z.files}
    except Exception as e:  # corrupt, truncated, pickled objects, or not an npz file
        raise ValueError(f"weight file {path.name} is corrupt or not an npz weight file "
                         f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    meta = {k: members.get(k) for k in ("format", "name", "architecture")}
    if any(v is None or v.dtype.kind != "U" or v.shape != () for v in meta.values()) \
            or str(meta["format"]) != NPZ_FORMAT:
        raise ValueError(f"weight file {path.name} is not an {NPZ_FORMAT} file")
    try:
        arch = json.loads(str(meta["architecture"]))
    except json.JSONDecodeError as e:
        raise ValueError(f"weight file {path.name}: its architecture is not valid JSON: {e}") from None
    record = _read_record(path, arch) if check_record else {}
    state: dict[str, dict[str, np.ndarray]] = {}
    for key, array in members.items():
        if key.startswith("state/"):
            module, _, param = key[len("state/"):].partition("/")
            if array.dtype != np.float32:
                raise ValueError(f"weight file {path.name}: {module}.{param} is {array.dtype}, not float32")
            state.setdefault(module, {})[param] = array
    nets: dict[str, Net] = {}
    for key, spec in arch.items():
        if key not in state or not isinstance(spec, dict) or "class" not in spec:
            raise ValueError(f"weight file {path.name}: unknown or missing module {key!r}")
        options = {k: v for k, v in spec.items() if k != "class"}
        nets[key] = Net(spec["class"], options, state[key])
    return nets, record
