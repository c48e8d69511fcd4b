"""The core install on a companion computer: ``pip install armor-mav`` into a fresh venv, no torch, no PyBullet.

The venv gets the project without extras, built as a wheel from a copy of the sources (so the wheel's package
data is what is tested; pip resolves the dependencies from the machine's configured index); the SITL runs from
this test's own environment, which has the simulator. ``connect`` flies ARMOR and the PID through it from the
light venv, and that venv's ``replay`` re-runs the log.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_support import REPO, Sitl

HEAVY = ("torch", "pybullet", "gymnasium", "stable_baselines3", "matplotlib")
INSTALL_TIMEOUT_S = 300
SOURCES = ("pyproject.toml", "README.md", "armor_mav", "simulator", "training")


@pytest.fixture(scope="module")
def light(tmp_path_factory) -> Path:
    """A fresh venv with ``pip install SOURCES`` (no extras, not editable); returns its bin folder."""
    root = tmp_path_factory.mktemp("light")
    src, venv = root / "src", root / "venv"
    src.mkdir()
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy(REPO / name, src / name)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    t = time.monotonic()
    r = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", str(src)],
                       capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S, env=_env())
    assert r.returncode == 0, r.stdout + r.stderr
    print(f"core install: {time.monotonic() - t:.1f} s")
    return venv / "bin"


def _env() -> dict[str, str]:
    """The environment without this venv's traces (so nothing leaks into the light one)."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if ".venv" not in p)
    return {**env, "PYTHONUNBUFFERED": "1"}


def _run(light: Path, *args: str, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([str(light / "armor-mav"), *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, env=_env())


def test_core_install_has_neither_torch_nor_pybullet(light, tmp_path):
    for mod in HEAVY:
        r = subprocess.run([str(light / "python"), "-c", f"import {mod}"], capture_output=True, text=True,
                           cwd=tmp_path, env=_env())
        assert r.returncode != 0 and "ModuleNotFoundError" in r.stderr, (mod, r.stderr)
    r = subprocess.run([str(light / "python"), "-c", "import armor_mav, pymavlink, mcap, numpy; "
                        "print(armor_mav.__file__)"], capture_output=True, text=True, cwd=tmp_path, env=_env())
    assert r.returncode == 0 and "site-packages" in r.stdout, r.stderr  # the installed wheel, not the checkout
    weights = Path(r.stdout.strip()).parent / "weights"
    assert {p.stem for p in weights.glob("*.npz")} == {p.stem for p in (REPO / "armor_mav" / "weights").glob("*.pt")}


@pytest.mark.parametrize(("command", "extra"), [(["sitl"], "sim"), (["demo"], "sim"), (["train", "student"], "train"),
                                                (["weights", "export"], "train")])
def test_commands_of_a_missing_extra_say_so_in_one_line(light, tmp_path, command, extra):
    r = _run(light, *command, cwd=tmp_path)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"armor-mav: error: armor-mav {command[0]} needs ")
    assert lines[0].endswith(f"pip install 'armor-mav[{extra}]'"), lines


@pytest.mark.parametrize("controller", ["armor", "pid"])
def test_connect_flies_the_sitl_from_the_core_install_and_replays(light, tmp_path, controller):
    """Take-off, goal, hand-back in HOLD, exit 0; the log replays in the light venv, ARMOR's re-run bit for bit."""
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--truth-on-companion", "--seed", "6")
    logs = tmp_path / "logs"
    try:
        r = _run(light, "connect", f"udpin:127.0.0.1:{sitl.api_remote}", "--controller", controller,
                 "--takeoff", "5", "--goal", "12,-6,-6", "--exit-at-goal", "--log-dir", str(logs),
                 cwd=tmp_path, timeout=120)
    finally:
        sitl.stop()
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "goal reached" in out and "OFFBOARD confirmed by heartbeat" in out, out
    assert "ARMOR: released, vehicle in HOLD" in out, out
    (log,) = sorted(logs.glob("*.mcap"))
    rep = _run(light, "replay", str(log), "--controller", "flown", "--json", cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    s = json.loads(rep.stdout)
    assert s["final_error_true_m"] < 3.0, s  # at the goal, within the GPS receiver's wander
    assert s["rerun"]["exact"] and s["rerun"]["ticks"] > 50, s["rerun"]
    if controller == "armor":
        meta = subprocess.run([str(light / "python"), "-c", "import json, sys; from armor_mav.flightlog import "
                               "read_flight; print(json.dumps(read_flight(sys.argv[1]).metadata['flight']))", str(log)],
                              capture_output=True, text=True, cwd=tmp_path, env=_env())
        flight = json.loads(meta.stdout)
        assert flight["weights_format"] == "npz" and flight["weights_file"].endswith("armor.npz"), flight
    plot = _run(light, "replay", str(log), "--plot", str(tmp_path / "f.png"), cwd=tmp_path)
    assert plot.returncode == 2 and plot.stderr.strip().endswith("pip install 'armor-mav[plot]'"), plot.stderr
