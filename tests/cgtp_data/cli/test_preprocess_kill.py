"""SIGKILL `cgtp-preprocess` mid-run, rerun the same command: no duplicated or missing samples."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cgtp_data.store.manifest import read_manifest
from cgtp_data.store.reader import FeatureStore
from tests.cgtp_data.store.fakes import av1_rows, write_av1_csv, write_av1_map

NUM_SCENES = 600
CONFIG = """
dataset = "argoverse"
split = "train"
[features]
t_obs = 20
t_fut = 30
[store]
rows_per_shard = 16
rows_per_row_group = 8
"""


def _command(raw: Path, maps: Path, out: Path, config: Path) -> list[str]:
    script = Path(sys.executable).with_name("cgtp-preprocess")
    head = [str(script)] if script.exists() else [sys.executable, "-m", "cgtp_data.cli.preprocess"]
    return [*head, "--dataset", "argoverse", "--raw-dir", str(raw), "--map-dir", str(maps), "--out", str(out),
            "--config", str(config), "-j", "1", "--no-progress"]


@pytest.mark.slow
@pytest.mark.integration
def test_sigkill_then_rerun_completes_the_store_exactly(tmp_path: Path) -> None:
    raw, maps, out = tmp_path / "data", tmp_path / "maps", tmp_path / "store"
    write_av1_map(maps)
    for i in range(NUM_SCENES):
        write_av1_csv(raw / f"{i:06d}.csv", av1_rows(i))
    config = tmp_path / "small_shards.toml"
    config.write_text(CONFIG)
    command = _command(raw, maps, out, config)

    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    trigger = out / "progress" / "c00002.json"  # chunks 0 and 1 done, chunk 2 has committed a shard
    deadline = time.monotonic() + 120
    while not trigger.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before the kill: {proc.stderr.read()!r}"

    killed = read_manifest(out)
    assert not killed.complete and 0 < killed.num_samples < NUM_SCENES
    assert FeatureStore(out).verify() == []  # the manifest lists only whole shards

    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert "already done (resumed)" in rerun.stdout

    store = FeatureStore(out)
    ids = store.sample_ids()
    assert len(ids) == len(set(ids)) == NUM_SCENES
    assert sorted(Path(i.split("/")[1]).name for i in ids) == [f"{i:06d}" for i in range(NUM_SCENES)]
    manifest = read_manifest(out)
    assert manifest.complete and manifest.num_samples == NUM_SCENES and manifest.num_errors == 0
    on_disk = sorted(p.relative_to(out).as_posix() for p in (out / "shards").iterdir())
    assert on_disk == sorted(s.path for s in manifest.shards)  # no orphan, no .tmp
    assert store.verify() == []


def _children_of(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (Linux ``/proc``)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # it ended while we looked
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")
def test_sigkill_of_the_driver_leaves_no_worker_behind(tmp_path: Path) -> None:
    """With -j 2 the workers (and loky's resource trackers) end once the driver is SIGKILLed."""
    raw, maps, out = tmp_path / "data", tmp_path / "maps", tmp_path / "store"
    write_av1_map(maps)
    for i in range(NUM_SCENES):
        write_av1_csv(raw / f"{i:06d}.csv", av1_rows(i))
    config = tmp_path / "small_shards.toml"
    config.write_text(CONFIG)
    command = [*_command(raw, maps, out, config)[:-3], "-j", "2", "--no-progress"]

    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    trigger = out / "progress" / "c00001.json"  # the workers have taken tasks
    deadline = time.monotonic() + 120
    while not trigger.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    children = _children_of(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before the kill: {proc.stderr.read()!r}"
    assert len(children) >= 2, children  # the two workers at least
    deadline = time.monotonic() + 20
    while any(_alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [c for c in children if _alive(c)]
    for c in left:  # do not leak them into the rest of the suite
        os.kill(c, signal.SIGKILL)
    assert not left, f"processes of the killed run still alive after 20 s: {left}"
