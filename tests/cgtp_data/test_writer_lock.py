"""One writer per store: a second run is refused with the holder's name; a killed run's lock is taken over.

Both tests use real processes: the holder is ``cgtp-preprocess`` with its per-scene function held at a
gate file, so it owns the store for as long as the test needs, whatever the machine's speed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cgtp_data.pipeline.journal import WRITER_LOCK_NAME
from cgtp_data.store.manifest import read_manifest
from cgtp_data.store.validate import validate_store
from tests.cgtp_data.store.fakes import av1_rows, write_av1_csv, write_av1_map

REPO_ROOT = Path(__file__).resolve().parents[2]

_GATED_CLI = """
import pathlib, sys, time
from cgtp_data.pipeline import chunks
gate = pathlib.Path(sys.argv[1])
real = chunks.process_source
def gated(*args, **kwargs):
    while not gate.exists():
        time.sleep(0.02)
    return real(*args, **kwargs)
chunks.process_source = gated
from cgtp_data.cli.preprocess import main
sys.exit(main(sys.argv[2:]))
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")])
    return env


def _raw(tmp_path: Path, n: int = 6) -> tuple[Path, Path]:
    raw, maps = tmp_path / "data", tmp_path / "maps"
    write_av1_map(maps)
    for i in range(n):
        write_av1_csv(raw / f"s{i:03d}.csv", av1_rows(200 + i))
    return raw, maps


def _args(raw: Path, maps: Path, out: Path) -> list[str]:
    return ["--dataset", "argoverse", "--raw-dir", str(raw), "--map-dir", str(maps), "--out", str(out),
            "--no-progress"]


def _start_holder(gate: Path, args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", _GATED_CLI, str(gate), *args], env=_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_holder(out: Path, proc: subprocess.Popen[str]) -> dict[str, object]:
    """The lock file's JSON once it names ``proc`` (the holder is then inside its run)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"holder exited early ({proc.returncode}): {proc.communicate()}")
        try:
            data = json.loads((out / WRITER_LOCK_NAME).read_text() or "{}")
        except (FileNotFoundError, ValueError):
            data = {}
        if data.get("pid") == proc.pid:
            return data
        time.sleep(0.05)
    raise AssertionError("the holder never took the writer lock")


@pytest.mark.integration
def test_second_writer_is_refused_and_names_the_holder(tmp_path: Path) -> None:
    raw, maps = _raw(tmp_path)
    out, gate = tmp_path / "store", tmp_path / "gate"
    holder = _start_holder(gate, _args(raw, maps, out))
    try:
        held = _wait_for_holder(out, holder)
        second = subprocess.run([sys.executable, "-m", "cgtp_data.cli.preprocess", *_args(raw, maps, out)],
                                env=_env(), text=True, capture_output=True, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"pid {holder.pid}" in second.stderr and str(held["host"]) in second.stderr
        assert str(held["started_utc"]) in second.stderr
        assert "Traceback" not in second.stderr
        reader = subprocess.run([sys.executable, "-m", "cgtp_data.cli.shards", "info", str(out)], env=_env(),
                                text=True, capture_output=True, timeout=120)
        assert reader.returncode == 0, reader.stderr  # readers never need the writer lock
    finally:
        gate.touch()
        stdout, stderr = holder.communicate(timeout=120)
    assert holder.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert read_manifest(out).complete and read_manifest(out).num_samples == 6
    assert validate_store(out).ok
    assert not list(out.rglob("*.tmp"))


@pytest.mark.integration
def test_lock_left_by_a_killed_run_is_taken_over(tmp_path: Path) -> None:
    raw, maps = _raw(tmp_path)
    out, gate = tmp_path / "store", tmp_path / "gate"
    holder = _start_holder(gate, _args(raw, maps, out))
    dead = _wait_for_holder(out, holder)
    holder.send_signal(signal.SIGKILL)
    holder.communicate(timeout=60)
    assert json.loads((out / WRITER_LOCK_NAME).read_text())["pid"] == dead["pid"]  # the stale record is there
    rerun = subprocess.run([sys.executable, "-m", "cgtp_data.cli.preprocess", *_args(raw, maps, out)],
                           env=_env(), text=True, capture_output=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert f"taking over the writer lock left by pid {dead['pid']}" in rerun.stderr
    assert read_manifest(out).complete and read_manifest(out).num_samples == 6
    assert (out / WRITER_LOCK_NAME).read_text() == ""  # released on exit


@pytest.mark.unit
def test_out_naming_a_file_is_refused_without_writing(tmp_path: Path) -> None:
    from cgtp_data.errors import StoreError
    from cgtp_data.pipeline import StoreWriterLock

    target = tmp_path / "notes.txt"
    target.write_text("x")
    with pytest.raises(StoreError, match="existing file"), StoreWriterLock(target):
        pass
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_text("x")
    with pytest.raises(StoreError, match="not a CGTP store"), StoreWriterLock(foreign):
        pass
    assert sorted(p.name for p in foreign.iterdir()) == ["cat.jpg"]
