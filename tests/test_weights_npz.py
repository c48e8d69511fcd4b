"""The numpy copies of the shipped weights (armor_mav/weights/*.npz): current, checked, and flying like the .pt."""

import json
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from armor_mav import inference, models, weight_files
from armor_mav import observation as oc
from armor_mav.controllers import SAME_ON_BOTH_FORMATS, load_controller
from armor_mav.registry import NAMES

SHIPPED = sorted(weight_files.WEIGHTS_DIR.glob("*.pt"))
LEARNED = [n for n in NAMES if n not in ("pid", "pid-ekf")]
TORCH_STEPPED_ATOL = 1e-6  # baseline-rl, rarl, hrp, armor-teacher: torch and numpy matmuls round differently


def _observations(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [(rng.standard_normal(oc.OBS_DIM) * [5, 5, 5, 1, 1, 1, 0.2, 0.2, 3, 1, 1, 1]).astype(np.float32)
            for _ in range(n)]


@pytest.mark.parametrize("name", LEARNED)
def test_npz_controller_gives_the_same_actions_as_the_pt_one(name):
    """300 random O_t through both: bit for bit for the ARMOR family (numpy-stepped either way), to float32
    rounding for the torch-stepped controllers. HRP's switch and ARMOR's attack probabilities agree too."""
    a, b = load_controller(name, fmt="pt"), load_controller(name, fmt="npz")
    assert type(a) is type(b) and not b.uses_torch
    rng = np.random.default_rng(1)
    for t, obs in enumerate(_observations(300)):
        priv = (rng.standard_normal(oc.PRIV_DIM) * 0.5).astype(np.float32) if a.needs_privileged else None
        (xa, ia), (xb, ib) = a.act(obs, priv), b.act(obs, priv)
        if name in SAME_ON_BOTH_FORMATS:
            assert np.array_equal(xa, xb), (t, xa, xb)
            assert ia["attack_probs"] == ib["attack_probs"] and np.array_equal(ia["mu"], ib["mu"])
        else:
            np.testing.assert_allclose(xb, xa, atol=TORCH_STEPPED_ATOL, rtol=0, err_msg=f"step {t}")
        if name == "hrp":
            assert ia["recovering"] == ib["recovering"]
            assert abs(ia["risk"] - ib["risk"]) < 1e-6


@pytest.mark.parametrize("pt", SHIPPED, ids=lambda p: p.stem)
def test_shipped_npz_is_current_and_listed_in_the_record(pt, tmp_path):
    """Each shipped .npz is what exporting its .pt gives today (same bytes), and the record holds its sha256."""
    shutil.copy(pt, tmp_path / pt.name)
    shutil.copy(pt.with_suffix(".json"), tmp_path / pt.with_suffix(".json").name)
    fresh = weight_files.export_npz(tmp_path / pt.name)
    assert fresh.read_bytes() == weight_files.npz_path(pt).read_bytes()
    record = json.loads(pt.with_suffix(".json").read_text())
    assert record["numpy"] == {"file": f"{pt.stem}.npz", "format": weight_files.NPZ_FORMAT,
                               "sha256": weight_files.sha256(weight_files.npz_path(pt))}
    assert record["sha256"] == weight_files.sha256(pt)  # the .pt's own check is untouched


def test_shipped_npz_files_are_small():
    assert sum(weight_files.npz_path(p).stat().st_size for p in SHIPPED) < 4e6


def _copy(tmp_path, name: str):
    for suffix in (".pt", ".npz", ".json"):
        shutil.copy(weight_files.WEIGHTS_DIR / f"{name}{suffix}", tmp_path / f"{name}{suffix}")
    return tmp_path / f"{name}.npz"


def _rehash(npz) -> None:
    rpath = npz.with_suffix(".json")
    record = json.loads(rpath.read_text())
    record["numpy"]["sha256"] = weight_files.sha256(npz)
    rpath.write_text(json.dumps(record))


def _rewrite(npz, change) -> None:
    """Rewrite ``npz`` with ``change(members)`` applied to its arrays."""
    with np.load(npz, allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    change(members)
    with zipfile.ZipFile(npz, "w") as zf:
        for k, v in members.items():
            with zf.open(f"{k}.npy", "w") as f:
                np.lib.format.write_array(f, v, allow_pickle=True)


def test_tampered_npz_is_refused(tmp_path):
    npz = _copy(tmp_path, "armor")
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256 differs"):
        load_controller("armor", tmp_path, fmt="npz")


def test_npz_not_in_the_record_is_refused(tmp_path):
    npz = _copy(tmp_path, "rarl")
    rpath = npz.with_suffix(".json")
    record = json.loads(rpath.read_text())
    del record["numpy"]
    rpath.write_text(json.dumps(record))
    with pytest.raises(ValueError, match="lists no numpy file"):
        load_controller("rarl", tmp_path, fmt="npz")


def test_npz_with_a_pickled_object_is_refused_in_one_line(tmp_path):
    """allow_pickle=False: an object array (which would unpickle) is refused even when the record matches."""
    npz = _copy(tmp_path, "rarl")
    _rewrite(npz, lambda m: m.update({"state/policy/net.0.bias": np.array([{"x": 1}], dtype=object)}))
    _rehash(npz)
    with pytest.raises(ValueError, match="corrupt or not an npz weight file") as e:
        load_controller("rarl", tmp_path, fmt="npz")
    assert "\n" not in str(e.value)


def test_npz_with_wrong_shapes_or_dtype_is_refused(tmp_path):
    npz = _copy(tmp_path, "rarl")
    _rewrite(npz, lambda m: m.update({"state/policy/net.0.bias": np.zeros(7, np.float32)}))
    _rehash(npz)
    with pytest.raises(ValueError, match=r"rarl\.npz: Policy cannot be built"):
        load_controller("rarl", tmp_path, fmt="npz")
    _rewrite(npz, lambda m: m.update({"state/policy/net.0.bias": np.zeros(64, np.float64)}))
    _rehash(npz)
    with pytest.raises(ValueError, match="not float32"):
        load_controller("rarl", tmp_path, fmt="npz")


@pytest.mark.parametrize("name", ["armor", "baseline-rl", "hrp"])
def test_nan_npz_is_refused_by_the_self_check(tmp_path, name):
    npz = _copy(tmp_path, name)

    def poison(m):
        key = next(k for k in m if k.startswith("state/policy/"))
        m[key] = np.full_like(m[key], np.nan)

    _rewrite(npz, poison)
    _rehash(npz)
    with pytest.raises(ValueError, match="non-finite outputs") as e:
        load_controller(name, tmp_path, fmt="npz")
    assert f"{name}.npz" in str(e.value)


def test_daemon_loader_prefers_the_npz_for_the_armor_family_and_keeps_the_pt_otherwise(tmp_path):
    from armor_mav.daemon.controller_adapter import describe, load, weights_format

    assert weights_format("armor") == "npz" and weights_format("armor-zs-gyro") == "npz"
    assert weights_format("baseline-rl") == "pt" and weights_format("hrp") == "pt"  # torch is installed here
    assert weights_format("pid") is None
    ctrl = load("armor")
    assert isinstance(ctrl.student, inference.NumpyStudent) and not ctrl.uses_torch
    d = describe("armor")
    assert d["weights_file"].endswith("armor.npz") and d["weights_format"] == "npz"
    assert d["weights_sha256"] == d["weights_record"]["numpy"]["sha256"]
    shutil.copy(weight_files.WEIGHTS_DIR / "armor.pt", tmp_path / "armor.pt")  # a folder with only the .pt
    shutil.copy(weight_files.WEIGHTS_DIR / "armor.json", tmp_path / "armor.json")
    assert weights_format("armor", tmp_path) == "pt" and isinstance(load("armor", tmp_path).student, models.nn.Module)


def test_controllers_load_from_npz_with_torch_blocked():
    """With torch unimportable, load_controller reads the .npz by itself and gives the .pt path's actions."""
    code = """
import sys, json
sys.modules["torch"] = None  # import torch now raises
import numpy as np
from armor_mav.controllers import load_controller
from armor_mav.daemon.controller_adapter import load, weights_format
rng = np.random.default_rng(0)
obs = [(rng.standard_normal(12) * 3).astype(np.float32) for _ in range(50)]
out = {}
for name in ("armor", "baseline-rl", "hrp", "rarl"):
    assert weights_format(name) == "npz"
    c = load(name)
    out[name] = [c.act(o)[0].tolist() for o in obs]
print(json.dumps(out))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    rng = np.random.default_rng(0)
    obs = [(rng.standard_normal(12) * 3).astype(np.float32) for _ in range(50)]
    for name, actions in got.items():
        ref = load_controller(name, fmt="pt")
        want = np.array([ref.act(o)[0] for o in obs])
        if name in SAME_ON_BOTH_FORMATS:
            assert np.array_equal(np.array(actions), want)
        else:
            np.testing.assert_allclose(np.array(actions), want, atol=TORCH_STEPPED_ATOL, rtol=0)


def test_model_constants_are_the_inference_ones():
    """models re-exports the torch-free step layout (one place for the fact)."""
    assert models.STEP_ACTION == inference.STEP_ACTION and models.ACTION_LAGS is inference.ACTION_LAGS
    assert models.unexplained_motion is inference.unexplained_motion and models.DT == inference.DT


def test_missing_extra_is_one_line(monkeypatch, capsys):
    from armor_mav.cli import main, missing_extra

    assert missing_extra("sitl", ModuleNotFoundError("x", name="pybullet")) == \
        "armor-mav sitl needs the simulator: pip install 'armor-mav[sim]'"
    assert missing_extra("train", ModuleNotFoundError("x", name="gymnasium")).endswith("'armor-mav[train]'")
    assert missing_extra("replay", ModuleNotFoundError("x", name="matplotlib.pyplot")).endswith("'armor-mav[plot]'")
    assert missing_extra("connect", ModuleNotFoundError("x", name="somethingelse")) is None
    monkeypatch.setitem(sys.modules, "torch", None)
    assert main(["weights", "export"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err == ["armor-mav: error: armor-mav weights needs torch: pip install 'armor-mav[train]'"]


def test_ship_writes_the_npz_too(tmp_path):
    """``armor-mav train STAGE --ship`` (training.stages.ship) puts the numpy copy beside the shipped .pt."""
    from training import stages

    run = tmp_path / "runs" / "hrp" / "model.pt"
    mods = {"policy": models.Policy(2 * models.LATENT_DIM), "critic": models.SafetyCritic(),
            "body": models.ObsBody()}
    weight_files.save_weights(run, "hrp", mods, {"seed": 1, "switch": {"threshold": 0.4}})
    dst = stages.ship(run, "hrp", tmp_path / "weights")
    npz = weight_files.npz_path(dst)
    assert json.loads(dst.with_suffix(".json").read_text())["numpy"]["sha256"] == weight_files.sha256(npz)
    a, b = load_controller("hrp", dst.parent, fmt="pt"), load_controller("hrp", dst.parent, fmt="npz")
    for obs in _observations(20):
        np.testing.assert_allclose(b.act(obs)[0], a.act(obs)[0], atol=TORCH_STEPPED_ATOL, rtol=0)
