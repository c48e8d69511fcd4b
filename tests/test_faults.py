"""Faults that must not end a flight or hide a problem: logging failures, log rotation, cut logs, bad weights."""

from __future__ import annotations

import builtins
import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import REPO, Sitl

from armor_mav import flightlog, weight_files
from armor_mav.commands.log import recover
from armor_mav.controllers import load_controller
from armor_mav.daemon.phases import EXIT_LOG_FAILED
from armor_mav.daemon.recorder import FlightRecorder
from armor_mav.daemon.records import StateRecord
from armor_mav.flightlog import FlightLog, read_flight


def _fill(log: FlightLog, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        log.write("/armor/test", {"i": i, "pad": "x" * 200}, t_ns=1_000_000 * (i + 1))


# --------------------------------------------------------------------------- a log cut by kill -9
def test_a_cut_log_is_recovered_for_the_standard_reader(tmp_path):
    """Truncated mid-way (as kill -9 leaves it), the default mcap reader refuses the file; the recovered copy
    reads in default mode with every message of the whole chunks before the cut."""
    src = tmp_path / "flight.mcap"
    log = FlightLog(src, {"controller": "pid"})
    marks = []  # (bytes on disk, messages in them) after each chunk
    for k in range(20):
        _fill(log, 50, 50 * k)
        log.flush()
        marks.append((log.size_bytes, 50 * (k + 1)))
    log.close()
    data = src.read_bytes()
    for cut in (marks[2][0] + 7, (marks[9][0] + marks[10][0]) // 2, marks[15][0] - 1, len(data) - 20):
        cut_file = tmp_path / f"cut-{cut}.mcap"
        cut_file.write_bytes(data[:cut])
        with open(cut_file, "rb") as f, pytest.raises(Exception):  # noqa: B017 - whichever error the reader raises
            list(make_reader(f).iter_messages())
        whole = max(n for size, n in marks if size <= cut)
        out = tmp_path / f"recovered-{cut}.mcap"
        counts = recover(cut_file, out)
        assert not counts["complete"] and counts["stopped"]
        with open(out, "rb") as f:
            reader = make_reader(f)
            got = [json.loads(m.data)["i"] for _, _, m in reader.iter_messages()]
            meta = {r.name: r.metadata for r in reader.iter_metadata()}
        assert got == list(range(len(got))) and whole <= len(got) <= whole + 50, (cut, whole, len(got))
        assert meta["flight"]["controller"] == "pid"


def test_log_recover_from_the_command_line(tmp_path):
    src = tmp_path / "flight.mcap"
    log = FlightLog(src)
    _fill(log, 300)
    log.flush()
    _fill(log, 300, 300)  # the open chunk: lost with the writer
    os.truncate(src, src.stat().st_size)  # no footer, as a killed writer leaves it
    out = tmp_path / "fixed.mcap"
    p = subprocess.run([sys.executable, "-m", "armor_mav.cli", "log", "recover", str(src), str(out)],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "300 messages" in p.stdout
    with open(out, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == 300
    again = subprocess.run([sys.executable, "-m", "armor_mav.cli", "log", "recover", str(src), str(out)],
                           capture_output=True, text=True, cwd=REPO, timeout=60)
    assert again.returncode == 2 and again.stderr.startswith("armor-mav: error:") and "exists" in again.stderr


# --------------------------------------------------------------------------- logging failures
class _FullDisk:
    """A real file that raises ENOSPC once ``limit`` bytes have been written (as a full disk does)."""

    def __init__(self, f, limit: int) -> None:
        self._f, self.limit, self.written = f, limit, 0

    def write(self, b) -> int:
        if self.written + len(b) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written += len(b)
        return self._f.write(b)

    def __getattr__(self, name):
        return getattr(self._f, name)


def test_a_full_disk_stops_logging_once_and_never_raises(tmp_path, monkeypatch):
    said, failures = [], []
    rec = FlightRecorder(said.append)
    rec.on_failure = lambda: failures.append(rec.failure)
    def full_disk_open(path, mode="r"):
        return _FullDisk(builtins.open(path, mode), 20_000) if "x" in mode else builtins.open(path, mode)

    monkeypatch.setattr(flightlog, "open", full_disk_open, raising=False)
    log = rec.open(tmp_path, 1, {"controller": "pid"})
    log.flush_s = 0.0
    for i in range(2000):  # far beyond the limit: every call returns
        rec.record(StateRecord("active", f"step {i}", "OFFBOARD", True, 0))
        rec.text(f"line {i}", 2)
        rec.maybe_flush()
    rec.close({"exit_code": 0})
    assert rec.log is None and len(failures) == 1
    assert "No space left on device" in rec.failure and str(rec.paths[0]) in rec.failure
    assert any("logging stopped" in s for s in said)
    fd = read_flight(rec.paths[0])  # what reached the disk reads back
    assert fd.metadata["flight"]["controller"] == "pid" and not fd.complete


def test_an_unwritable_log_dir_stops_logging_without_raising(tmp_path):
    failures = []
    rec = FlightRecorder(lambda s: None)
    rec.on_failure = lambda: failures.append(1)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert rec.open(blocker / "logs", 1, {}) is None  # a file where the directory should be
    rec.record(StateRecord("active", "", "OFFBOARD", True, 0))
    rec.close({})
    assert failures == [1] and rec.failure and not rec.paths


def _fsize_limit(limit: int):
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def test_a_logging_failure_in_flight_keeps_flying_hands_back_and_exits_5(tmp_path):
    """connect whose log file cannot grow past 60 kB (RLIMIT_FSIZE: writes fail with EFBIG) flies on, tells the
    ground station once, hands back in HOLD and exits EXIT_LOG_FAILED."""
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--seed", "3")
    texts: list[str] = []
    severities: dict[str, int] = {}
    stop = threading.Event()
    gcs = sitl.connect("gcs")

    def listen() -> None:
        while not stop.is_set():
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None:
                texts.append((m.text if isinstance(m.text, str) else bytes(m.text).decode()).rstrip("\0"))
                severities[texts[-1]] = m.severity

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    cmd = [sys.executable, "-m", "armor_mav.cli", "connect", sitl.connect_url, "--controller", "pid",
           "--takeoff", "3", "--goal=4,0,-4", "--fly-for", "12", "--log-dir", str(log_dir)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=120,
                           env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONDONTWRITEBYTECODE": "1"},
                           preexec_fn=_fsize_limit(60_000))
        time.sleep(0.5)
    finally:
        stop.set()
        listener.join(2)
        sitl.stop()
    err = p.stderr
    assert p.returncode == EXIT_LOG_FAILED, err[-3000:]
    assert "Traceback" not in err
    assert "logging stopped" in err and "ARMOR: released, vehicle in HOLD" in err
    assert texts.count("ARMOR: logging stopped") == 1, texts
    assert severities["ARMOR: logging stopped"] == mavlink.MAV_SEVERITY_WARNING
    assert "ARMOR: released, vehicle in HOLD" in texts
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    assert summary["exit_code"] == EXIT_LOG_FAILED and "File too large" in summary["log_failed"]
    fd = read_flight(summary["log"])  # the part that reached the disk is readable
    logged_ticks = len(fd.on("/armor/tick"))
    assert summary["ticks"] > logged_ticks + 60, (summary["ticks"], logged_ticks)  # flew on well after it stopped


# --------------------------------------------------------------------------- rotation
def test_a_log_that_reaches_max_bytes_continues_in_a_new_part(tmp_path):
    said = []
    rec = FlightRecorder(said.append, max_bytes=30_000)
    log = rec.open(tmp_path, 1, {"controller": "pid"})
    log.flush_s = 0.0
    for i in range(3000):
        rec.record(StateRecord("active", f"step {i} " + "y" * 40, "OFFBOARD", True, 0))
        rec.maybe_flush()
    rec.close({"exit_code": 0})
    assert len(rec.paths) >= 3 and rec.failure is None
    assert rec.paths[1].name == rec.paths[0].stem + "-part2.mcap"
    reasons = []
    for k, path in enumerate(rec.paths):
        assert path.stat().st_size < 30_000 + 20_000  # closed soon after reaching the limit
        with open(path, "rb") as f:  # every part is a whole file for the standard reader
            reasons += [json.loads(m.data)["reason"] for _, _, m in make_reader(f).iter_messages()]
        fd = read_flight(path)
        assert fd.complete and fd.metadata["flight"]["controller"] == "pid"
        if k:
            assert fd.metadata["flight"]["part"] == k + 1
    assert [int(r.split()[1]) for r in reasons] == list(range(3000))  # nothing lost, nothing twice
    assert "result" in read_flight(rec.paths[-1]).metadata


def test_log_max_mb_must_be_positive(capsys):
    from armor_mav.cli import main

    assert main(["connect", "--log-max-mb", "0", "--discover-timeout", "1"]) == 2
    assert "--log-max-mb" in capsys.readouterr().err


# --------------------------------------------------------------------------- non-finite weights
def _nan_copy(tmp_path: Path, name: str) -> Path:
    """A copy of a shipped weight file with one tensor set to NaN, its record re-hashed so it still matches."""
    src = weight_files.WEIGHTS_DIR
    shutil.copy(src / f"{name}.pt", tmp_path / f"{name}.pt")
    shutil.copy(src / f"{name}.json", tmp_path / f"{name}.json")
    payload = torch.load(tmp_path / f"{name}.pt", weights_only=True)
    first = next(iter(payload["state"]["policy"]))
    payload["state"]["policy"][first].fill_(float("nan"))
    torch.save(payload, tmp_path / f"{name}.pt")
    record = json.loads((tmp_path / f"{name}.json").read_text())
    record["sha256"] = weight_files.sha256(tmp_path / f"{name}.pt")
    (tmp_path / f"{name}.json").write_text(json.dumps(record))
    weight_files.load_weights(tmp_path / f"{name}.pt")  # the record checks pass: only the self-check refuses it
    return tmp_path


@pytest.mark.parametrize("name", ["armor", "baseline-rl", "hrp"])
def test_nan_weights_are_refused_at_load(tmp_path, name):
    wdir = _nan_copy(tmp_path, name)
    with pytest.raises(ValueError, match="non-finite outputs") as e:
        load_controller(name, wdir)
    assert f"{name}.pt" in str(e.value) and "\n" not in str(e.value)


def test_shipped_weights_pass_the_self_check_quickly():
    for name in ("armor", "baseline-rl", "rarl", "hrp", "armor-zs-gps", "armor-zs-gyro", "armor-teacher"):
        t = time.perf_counter()
        load_controller(name)
        assert time.perf_counter() - t < 2.0


def test_evaluate_and_connect_refuse_nan_weights(tmp_path):
    wdir = _nan_copy(tmp_path, "armor")
    for args in (["evaluate", "--controller", "armor", "--attack", "none", "--missions", "1",
                  "--weights-dir", str(wdir)],
                 ["connect", "--controller", "armor", "--weights-dir", str(wdir), "--log-dir", ""]):
        p = subprocess.run([sys.executable, "-m", "armor_mav.cli", *args], capture_output=True, text=True,
                           cwd=REPO, timeout=120)
        assert p.returncode == 2, p.stderr
        assert p.stderr.startswith("armor-mav: error: weight file") and "non-finite" in p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


def test_connect_log_max_mb_rotates_during_a_flight(tmp_path):
    sitl = Sitl(tmp_path / "sitl.log", "--lockstep", "--seed", "4")
    log_dir = tmp_path / "logs"
    cmd = [sys.executable, "-m", "armor_mav.cli", "connect", sitl.connect_url, "--controller", "pid",
           "--takeoff", "3", "--goal=4,0,-4", "--fly-for", "8", "--log-dir", str(log_dir), "--log-max-mb", "0.05",
           "--quiet"]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=120)
    finally:
        sitl.stop()
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads(p.stdout.strip().splitlines()[-1])
    parts = [Path(f) for f in summary["log_parts"]]
    assert len(parts) >= 3 and sorted(log_dir.glob("*.mcap")) == sorted(parts)
    ticks = 0
    for path in parts:
        with open(path, "rb") as f:
            assert sum(1 for _ in make_reader(f).iter_messages()) > 0
        fd = read_flight(path)
        assert fd.complete and fd.metadata["flight"]["controller"] == "pid"
        ticks += len(fd.on("/armor/tick"))
    assert ticks == summary["ticks"]  # every tick in exactly one part
    assert read_flight(parts[-1]).metadata["result"]["exit_code"] == 0
