"""Weight files: shipped ones load with weights_only; corrupt or mismatched ones are refused in one line."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from armor_mav import models, weight_files
from armor_mav.controllers import NAMES, load_controller

SHIPPED = sorted(weight_files.WEIGHTS_DIR.glob("*.pt"))


def _save_small(tmp_path: Path) -> Path:
    mods = {"policy": models.Policy(12), "critic": models.SafetyCritic()}
    weight_files.save_weights(tmp_path / "hrp.pt", "hrp", mods, {"seed": 1, "switch": {"threshold": 0.4}})
    return tmp_path / "hrp.pt"


def test_shipped_weights_exist_and_load_with_weights_only():
    names = {p.stem for p in SHIPPED}
    assert {"armor", "baseline-rl", "rarl", "hrp", "armor-zs-gps", "armor-zs-gyro"} <= names
    for p in SHIPPED:
        payload = torch.load(p, map_location="cpu", weights_only=True)
        assert payload["format"] == weight_files.FORMAT
        rec = json.loads(p.with_suffix(".json").read_text())
        for key in ("command", "seed", "git_revision", "timesteps", "wall_time_s", "final_metrics"):
            assert key in rec, (p.name, key)
        weight_files.load_weights(p)
    assert sum(p.stat().st_size for p in weight_files.WEIGHTS_DIR.iterdir()) < 6_000_000  # a few MB, armor-v1 included


@pytest.mark.parametrize("name", NAMES)
def test_every_controller_loads_and_acts(name):
    ctl = load_controller(name)
    ctl.reset()
    obs = np.array([5, -3, 2, 0, 0, 0, 0, 0, 0.1, 0, 0, 0], np.float32)
    priv = np.zeros(34, np.float32)
    for _ in range(3):
        a, info = ctl.act(obs, privileged=priv) if ctl.needs_privileged else ctl.act(obs)
        assert a.shape == (3,) and np.all(np.abs(a) <= 1.0) and np.all(np.isfinite(a))
    if name.startswith("armor"):
        assert info["mu"].shape == (20,) and info["sigma"].shape == (20,)
        assert set(info["attack_probs"]) == {"none", "gps", "gyro", "accel", "mag", "flow"}


def test_round_trip_keeps_tensors(tmp_path):
    p = _save_small(tmp_path)
    mods, rec = weight_files.load_weights(p)
    assert rec["switch"]["threshold"] == 0.4
    x = torch.zeros(1, 12)
    assert mods["policy"](x).shape == (1, 3)


def test_corrupt_file_is_refused(tmp_path):
    p = _save_small(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt|sha256"):
        weight_files.load_weights(p)
    p.write_bytes(b"not a torch file at all")
    with pytest.raises(ValueError, match="corrupt") as e:
        weight_files.load_weights(p, check_record=False)
    assert "\n" not in str(e.value)


def test_record_mismatch_is_refused(tmp_path):
    p = _save_small(tmp_path)
    rec = json.loads(p.with_suffix(".json").read_text())
    rec["architecture"]["policy"]["hidden"] = 128
    p.with_suffix(".json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="does not match"):
        weight_files.load_weights(p)
    p.with_suffix(".json").unlink()
    with pytest.raises(ValueError, match="no JSON record"):
        weight_files.load_weights(p)


def test_shape_mismatch_is_refused(tmp_path):
    p = _save_small(tmp_path)
    payload = torch.load(p, weights_only=True)
    payload["state"]["policy"]["net.0.weight"] = torch.zeros(64, 13)
    torch.save(payload, p)
    with pytest.raises(ValueError, match=r"net\.0\.weight has shape \(64, 13\)"):
        weight_files.load_weights(p, check_record=False)


def test_cli_refuses_bad_weights_in_one_line(tmp_path):
    src = weight_files.WEIGHTS_DIR / "baseline-rl.pt"
    shutil.copyfile(src, tmp_path / "baseline-rl.pt")
    shutil.copyfile(src.with_suffix(".json"), tmp_path / "baseline-rl.json")
    (tmp_path / "baseline-rl.pt").write_bytes(b"\x00" * 100)
    r = subprocess.run([str(Path(sys.executable).parent / "armor-mav"), "evaluate", "--controller", "baseline-rl",
                        "--attack", "none", "--missions", "1", "--weights-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1 and lines[0].startswith("armor-mav: error:") and "baseline-rl" in lines[0], r.stderr


def test_corrected_teacher_sees_the_observation_minus_its_bias():
    """With ``corrected`` the encoder's O_t block is O_t - bias: the same true state reported with a 7 m
    GPS offset (and that offset in X_t) enters the encoder as the unspoofed O_t."""
    from armor_mav import observation as oc

    torch.manual_seed(0)
    vae = models.TeacherVAE(32, corrected=True).eval()
    seen: list[torch.Tensor] = []
    vae.body[0].register_forward_pre_hook(lambda m, args: seen.append(args[0].clone()))
    obs = torch.tensor([3.0, -2.0, 1.0, 0.5, 0.0, 0.1, 0.02, -0.01, 0.3, 0.0, 0.0, 0.0])
    priv = torch.zeros(oc.PRIV_DIM)
    spoofed_obs, spoofed_priv = obs.clone(), priv.clone()
    spoofed_obs[:2] += torch.tensor([7.0, -3.0])
    spoofed_priv[oc.BIAS_SLICE.start:oc.BIAS_SLICE.start + 2] = torch.tensor([7.0, -3.0])
    with torch.no_grad():
        vae(models.scale_state(obs, priv))
        vae(models.scale_state(spoofed_obs, spoofed_priv))
        plain = models.TeacherVAE(32).eval()
        plain.body[0].register_forward_pre_hook(lambda m, args: seen.append(args[0].clone()))
        plain(models.scale_state(spoofed_obs, spoofed_priv))
    clean_in, spoofed_in, plain_in = (x[:oc.OBS_DIM] for x in seen)
    torch.testing.assert_close(spoofed_in, clean_in, atol=1e-6, rtol=1e-6)
    assert not torch.allclose(plain_in, clean_in, atol=1e-3)  # the plain teacher reads the spoofed O_t
    assert models.TeacherVAE(32).arch() == {"hidden": 32, "latent": 20}  # older records stay valid


def test_weight_file_names_stay_importable_from_models():
    for name in ("FORMAT", "WEIGHTS_DIR", "architecture", "load_weights", "save_weights", "sha256"):
        assert getattr(models, name) is getattr(weight_files, name)


def test_shipped_armor_record_with_the_old_action_lags_key_loads_as_lagged_actions():
    """armor-v1.pt was written when the option was an int ``action_lags``: it still loads, as ``lagged_actions``."""
    rec = json.loads((weight_files.WEIGHTS_DIR / "armor-v1.json").read_text())
    assert rec["architecture"]["student"].get("action_lags") == 1  # the shipped record keeps its old key
    mods, _ = weight_files.load_weights(weight_files.WEIGHTS_DIR / "armor-v1.pt")
    student = mods["student"]
    assert isinstance(student, models.TrackingStudent) and student.lagged_actions is True
    assert student.arch()["lagged_actions"] is True and "action_lags" not in student.arch()
    assert not any(spec.get("integrate_velocity") for p in SHIPPED  # the removed option was never shipped
                   for spec in json.loads(p.with_suffix(".json").read_text())["architecture"].values())


def test_record_with_a_removed_option_is_refused_in_one_line(tmp_path):
    student = models.TrackingStudent(hidden=8)
    p = tmp_path / "s.pt"
    weight_files.save_weights(p, "s", {"student": student}, {})
    payload = torch.load(p, weights_only=True)
    arch = json.loads(payload["architecture"])
    arch["student"]["integrate_velocity"] = True
    payload["architecture"] = json.dumps(arch)
    torch.save(payload, p)
    with pytest.raises(ValueError, match="integrate_velocity") as e:
        weight_files.load_weights(p, check_record=False)
    assert "\n" not in str(e.value)
