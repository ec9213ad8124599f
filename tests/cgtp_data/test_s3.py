"""Stores on S3: against moto's S3 server, started by the tests on 127.0.0.1 (no network beyond loopback).

- raw data and maps on S3, ``cgtp-preprocess --out s3://...`` (-j 2), ``cgtp-shards validate s3://...``,
  then ``cgtp-train --shards s3://... --max-steps``; the store equals one written to local disk;
- a driver killed mid-run and a rerun: nothing lost, nothing twice, the lock object taken over;
- credentials come from the environment and appear in no output, manifest or lock object.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from cgtp_data.config import load_preprocess_config
from cgtp_data.pipeline import PreprocessRequest, run_preprocess
from cgtp_data.pipeline.journal import WRITER_LOCK_NAME, read_journal
from cgtp_data.store.fs import open_root
from cgtp_data.store.manifest import read_manifest
from cgtp_data.store.reader import FeatureStore
from tests.cgtp_data.store.fakes import av1_rows, write_av1_csv, write_av1_map

pytest.importorskip("s3fs")
pytest.importorskip("moto.server")
pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO_ROOT = Path(__file__).resolve().parents[2]
SECRET = "cgtp-test-secret-7d41f0"  # moto accepts any key; this one must never show up anywhere


@dataclass(frozen=True)
class S3Server:
    endpoint: str
    env: dict[str, str]


@pytest.fixture(scope="module")
def s3() -> Iterator[S3Server]:
    """moto's S3 server on a free loopback port, and the environment that points s3fs at it."""
    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    env = {"AWS_ACCESS_KEY_ID": "cgtp-test-key", "AWS_SECRET_ACCESS_KEY": SECRET, "AWS_DEFAULT_REGION": "us-east-1",
           "AWS_ENDPOINT_URL": endpoint}
    with pytest.MonkeyPatch.context() as mp:
        for key, value in env.items():
            mp.setenv(key, value)
        yield S3Server(endpoint, env)
    server.stop()


def _bucket(name: str) -> str:
    import fsspec

    fs = fsspec.filesystem("s3", skip_instance_cache=True)
    fs.mkdir(name)
    return f"s3://{name}"


def _upload(local: Path, url: str) -> None:
    root = open_root(url)
    for path in sorted(local.rglob("*")):
        if path.is_file():
            root.write_bytes(path.relative_to(local).as_posix(), path.read_bytes())


def _raw(tmp_path: Path, n: int) -> tuple[Path, Path]:
    raw, maps = tmp_path / "data", tmp_path / "maps"
    write_av1_map(maps)
    for i in range(n):
        write_av1_csv(raw / f"s{i:03d}.csv", av1_rows(300 + i))
    return raw, maps


def _env(s3: S3Server, tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ, **s3.env, CGTP_CACHE_DIR=str(tmp_path / "cache"), CGTP_SPOOL_DIR=str(tmp_path / "spool"))
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")])
    return env


def _cli(module: str, args: list[str], env: dict[str, str], timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", module, *args], env=env, text=True, capture_output=True,
                          timeout=timeout)


def _toml(path: Path, rows_per_shard: int) -> Path:
    """An Argoverse preprocessing config with small shapes (fast training) and tiny shards."""
    path.write_text(f'dataset = "argoverse"\nsplit = "train"\n[features]\nnum_others = 3\nnum_lanes = 2\n'
                    f"goals_per_lane = 20\n[store]\nrows_per_shard = {rows_per_shard}\n"
                    f"rows_per_row_group = {rows_per_shard}\n")
    return path


TINY_MODEL = """model_name = "cgtp"
[model]
d_h = 4
num_graph_layers = 1
mlp_hidden = 16
gru_hidden = 16
gru_layers = 1
[train]
batch_size = 4
"""


def _reference(tmp_path: Path, raw: Path, maps: Path, toml: Path) -> Path:
    out = tmp_path / "local"
    run_preprocess(PreprocessRequest(config=load_preprocess_config(toml), raw_dir=raw, map_dir=maps, out=out))
    return out


def _shards(store: Path | str) -> list[tuple[str, int, str]]:
    m = read_manifest(store)
    return [(s.path, s.num_rows, s.sha256) for s in [*m.shards, *m.error_shards]]


def test_preprocess_validate_and_train_on_s3(s3: S3Server, tmp_path: Path) -> None:
    bucket = _bucket("cgtp-full")
    raw, maps = _raw(tmp_path, 10)
    _upload(raw, f"{bucket}/raw/data")
    _upload(maps, f"{bucket}/raw/maps")
    toml = _toml(tmp_path / "cfg.toml", rows_per_shard=4)
    store = f"{bucket}/stores/av1"
    env = _env(s3, tmp_path)
    pre = _cli("cgtp_data.cli.preprocess", ["--dataset", "argoverse", "--config", str(toml),
                                            "--raw-dir", f"{bucket}/raw/data", "--map-dir", f"{bucket}/raw/maps",
                                            "--out", store, "-j", "2", "--no-progress"], env)
    assert pre.returncode == 0, pre.stderr
    assert f"-> {store}" in pre.stdout and f"manifest    {store}/manifest.json" in pre.stdout
    assert not (Path.cwd() / "s3:").exists()
    assert _shards(store) == _shards(_reference(tmp_path, raw, maps, toml))  # same files, same bytes
    assert read_manifest(store).complete and read_manifest(store).num_samples == 10
    assert FeatureStore(store).content_hash() == FeatureStore(tmp_path / "local").content_hash()
    assert WRITER_LOCK_NAME not in open_root(store).list_files()

    val = _cli("cgtp_data.cli.shards", ["validate", store], env)
    assert val.returncode == 0, val.stdout + val.stderr
    assert "checked 3 of 3 shard(s)" in val.stdout and "10 of 10 row(s)" in val.stdout
    assert "OK: no problems" in val.stdout

    run = tmp_path / "run"
    (tmp_path / "train.toml").write_text(TINY_MODEL)
    tr = _cli("cgtp_model.cli.train", ["--shards", store, "--config", str(tmp_path / "train.toml"), "--max-steps", "2",
                                       "--out", str(run), "--no-progress"], env, timeout=400)
    assert tr.returncode == 0, tr.stderr
    assert (run / "checkpoints" / "last.pt").is_file()
    assert json.loads((run / "config.json").read_text())["store"]["path"] == store

    outputs = [pre.stdout, pre.stderr, val.stdout, val.stderr, tr.stdout, tr.stderr,
               open_root(store).read_text("manifest.json"), (run / "config.json").read_text()]
    assert not [text for text in outputs if SECRET in text]


_GATED_CLI = """
import sys, time
from cgtp_data.pipeline import chunks
real = chunks.process_source
calls = {"n": 0}
def gated(*args, **kwargs):
    calls["n"] += 1
    while calls["n"] > int(sys.argv[1]):
        time.sleep(0.05)  # parked: the test kills this process here
    return real(*args, **kwargs)
chunks.process_source = gated
from cgtp_data.cli.preprocess import main
sys.exit(main(sys.argv[2:]))
"""


def test_kill_mid_run_and_resume_on_s3(s3: S3Server, tmp_path: Path) -> None:
    bucket = _bucket("cgtp-resume")
    raw, maps = _raw(tmp_path, 9)
    toml = _toml(tmp_path / "cfg.toml", rows_per_shard=2)
    store = f"{bucket}/st"
    env = _env(s3, tmp_path)
    args = ["--dataset", "argoverse", "--config", str(toml), "--raw-dir", str(raw), "--map-dir", str(maps),
            "--out", store, "--no-progress"]
    holder = subprocess.Popen([sys.executable, "-c", _GATED_CLI, "5", *args], env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while True:
            assert holder.poll() is None, holder.communicate()
            assert time.monotonic() < deadline, "the first run committed nothing"
            try:
                journal = read_journal(store, 0)
            except Exception:  # noqa: BLE001 - not written yet
                journal = None
            if journal is not None and len(journal.shards) == 2:
                break
            time.sleep(0.1)
        holder.send_signal(signal.SIGKILL)
    finally:
        holder.communicate(timeout=60)
    root = open_root(store)
    assert root.is_file(WRITER_LOCK_NAME)  # left behind by the killed driver
    partial = FeatureStore(store)
    assert not partial.manifest.complete and partial.verify() == []  # whatever it lists is there and whole

    rerun = _cli("cgtp_data.cli.preprocess", args, env)
    assert rerun.returncode == 0, rerun.stderr
    assert f"taking over the writer lock left by pid {holder.pid}" in rerun.stderr
    assert "4 already done (resumed)" in rerun.stdout
    assert _shards(store) == _shards(_reference(tmp_path, raw, maps, toml))
    ids = FeatureStore(store).sample_ids()
    assert len(ids) == len(set(ids)) == 9
    assert not root.is_file(WRITER_LOCK_NAME)
    assert SECRET not in rerun.stdout + rerun.stderr
