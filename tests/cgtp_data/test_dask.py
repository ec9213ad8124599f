"""The Dask executor on a 2-worker LocalCluster on loopback (real worker processes).

- the store is byte-identical to a serial one, and each worker process builds its adapter (parses
  its maps) once, however many chunks it runs;
- a worker killed (SIGKILL) in the middle of a chunk: the chunk is rerun on another worker, resumes
  from the journal the dead one left, and no row is written twice;
- a driver killed (SIGKILL) mid-run: the rerun resumes the store.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from cgtp_data.config import FeatureConfig, PreprocessConfig, load_preprocess_config
from cgtp_data.datasets.base import AdapterOptions
from cgtp_data.pipeline import DaskExecutor, PreprocessRequest, SerialExecutor, run_preprocess
from cgtp_data.pipeline.journal import read_journal, read_journals
from cgtp_data.scene import Scene
from cgtp_data.store.manifest import Manifest, read_manifest
from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.schema import Sample
from tests.cgtp_data.store.fakes import FakeAdapter, small_config, write_sources

pytest.importorskip("distributed")

REPO_ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.integration, pytest.mark.slow]


class CountingAdapter(FakeAdapter):
    """FakeAdapter that appends its process id to ``<raw_dir>/../builds.txt`` whenever one is built."""

    def __init__(self, options: AdapterOptions) -> None:
        super().__init__(options)
        with open(Path(options.raw_dir).parent / "builds.txt", "a") as fh:
            fh.write(f"{os.getpid()}\n")


@dataclass(frozen=True)
class BlockOnce:
    """Featurize that parks the first process reaching ``scene_id`` (until killed); later attempts pass.

    The parked process writes its pid to ``<gate>/blocked`` (an exclusive create, so only the first
    attempt parks). Picklable: it travels to the Dask workers inside the chunk task.
    """

    gate: str
    scene_id: str

    def __call__(self, scene: Scene, cfg: FeatureConfig) -> Sample:
        from cgtp_data.features.sample import build_sample

        if scene.scene_id == self.scene_id:
            try:
                fd = os.open(Path(self.gate) / "blocked", os.O_WRONLY | os.O_CREAT | os.O_EXCL)
            except FileExistsError:
                pass  # the retry
            else:
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                deadline = time.monotonic() + 120
                while time.monotonic() < deadline:
                    time.sleep(0.05)
                (Path(self.gate) / "survived").touch()
                raise RuntimeError("the parked worker was never killed")
        return build_sample(scene, cfg)


def _shards(m: Manifest) -> list[tuple[str, int, str]]:
    return [(s.path, s.num_rows, s.sha256) for s in [*m.shards, *m.error_shards]]


def _same_files(a: Path, b: Path) -> None:
    ma, mb = read_manifest(a), read_manifest(b)
    assert _shards(ma) == _shards(mb)
    for entry in [*ma.shards, *ma.error_shards]:
        assert (a / entry.path).read_bytes() == (b / entry.path).read_bytes(), entry.path
    assert sorted(p.relative_to(b).as_posix() for p in (b / "shards").iterdir()) == \
        sorted(s.path for s in mb.shards)  # no stray or duplicate file either
    ids = FeatureStore(b).sample_ids()
    assert len(ids) == len(set(ids)) == mb.num_samples


def _request(raw: Path, out: Path, cls: type = FakeAdapter, **kw: object) -> PreprocessRequest:
    return PreprocessRequest(config=small_config(), raw_dir=raw, out=out, adapter_cls=cls, **kw)  # type: ignore[arg-type]


def test_local_cluster_store_is_byte_identical_and_workers_keep_their_maps(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    write_sources(raw, 330, {7: "scene", 200: "map"})  # 6 chunks (64 sources, the last 10) for 2 workers
    serial = run_preprocess(_request(raw, tmp_path / "serial", CountingAdapter), SerialExecutor())
    (tmp_path / "builds.txt").unlink()
    dask = run_preprocess(_request(raw, tmp_path / "dask", CountingAdapter), DaskExecutor(n_workers=2))
    assert dask.complete and dask.num_workers == 2 and (dask.samples, dask.errors) == (serial.samples, 2) == (328, 2)
    _same_files(tmp_path / "serial", tmp_path / "dask")
    assert FeatureStore(tmp_path / "dask").content_hash() == FeatureStore(tmp_path / "serial").content_hash()
    builds = (tmp_path / "builds.txt").read_text().split()
    workers = [pid for pid in builds if int(pid) != os.getpid()]  # the driver builds one to list the sources
    assert len(read_journals(tmp_path / "dask")) == 6
    assert 1 <= len(workers) <= 2 and len(set(workers)) == len(workers)  # one build per worker process


def test_killed_worker_chunk_is_rerun_elsewhere_without_duplicates(tmp_path: Path) -> None:
    raw, gate = tmp_path / "raw", tmp_path / "gate"
    gate.mkdir()
    write_sources(raw, 200, {3: "raw"})  # chunks of 64: chunk 1 holds s00064 .. s00127
    reference = run_preprocess(_request(raw, tmp_path / "ref"))
    out = tmp_path / "store"
    featurize = BlockOnce(str(gate), "s00104")  # 40 sources into chunk 1: two 16-row shards committed before
    results: list[object] = []

    def drive() -> None:
        try:
            results.append(run_preprocess(_request(raw, out, featurize=featurize), DaskExecutor(n_workers=2)))
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            results.append(exc)

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    deadline = time.monotonic() + 120
    while not (gate / "blocked").is_file() or not (gate / "blocked").read_text():
        assert time.monotonic() < deadline and driver.is_alive(), results
        time.sleep(0.05)
    pid = int((gate / "blocked").read_text())
    assert pid != os.getpid()
    journal = read_journal(out, 1)
    assert journal is not None and len(journal.shards) == 2 and not journal.complete  # mid-chunk
    os.kill(pid, signal.SIGKILL)
    driver.join(timeout=180)
    assert not driver.is_alive(), "the run did not finish after the worker was killed"
    (summary,) = results
    assert not isinstance(summary, BaseException), summary
    assert not (gate / "survived").exists()
    after = read_journal(out, 1)
    assert after is not None and after.complete
    assert summary.complete and summary.samples == reference.samples == 199  # type: ignore[attr-defined]
    assert summary.skipped == len(journal.done_keys) == 32  # type: ignore[attr-defined]  # the rerun resumed
    _same_files(tmp_path / "ref", out)


_DRIVER = """
import sys
from cgtp_data.pipeline import run
from tests.cgtp_data.store.fakes import FakeAdapter
run.adapter_class = lambda name: FakeAdapter
from cgtp_data.cli.preprocess import main
sys.exit(main(sys.argv[1:]))
"""


def _small_toml(path: Path) -> Path:
    cfg: PreprocessConfig = small_config()
    f = cfg.features
    path.write_text(f"""dataset = "synthetic"
split = "train"
[features]
t_obs = {f.t_obs}
t_fut = {f.t_fut}
num_others = {f.num_others}
num_lanes = {f.num_lanes}
goals_per_lane = {f.goals_per_lane}
[store]
rows_per_shard = {cfg.store.rows_per_shard}
rows_per_row_group = {cfg.store.rows_per_row_group}
""")
    return path


def test_resume_after_a_killed_dask_driver(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    raw, out = tmp_path / "raw", tmp_path / "store"
    write_sources(raw, 300, word="slow")
    toml = _small_toml(tmp_path / "small.toml")
    cfg = load_preprocess_config(toml)
    monkeypatch.setenv("CGTP_FAKE_SLEEP_S", "0")
    reference = run_preprocess(PreprocessRequest(config=cfg, raw_dir=raw, out=tmp_path / "ref",
                                                 adapter_cls=FakeAdapter))
    env = dict(os.environ, CGTP_FAKE_SLEEP_S="0.05",
               PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    args = ["--dataset", "synthetic", "--config", str(toml), "--raw-dir", str(raw), "--out", str(out),
            "--executor", "dask", "-j", "2", "--no-progress"]
    driver = subprocess.Popen([sys.executable, "-c", _DRIVER, *args], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while sum(len(j.shards) for j in _journals(out)) < 3:
            assert driver.poll() is None, driver.communicate()
            assert time.monotonic() < deadline, "the driver committed nothing"
            time.sleep(0.05)
        driver.send_signal(signal.SIGKILL)
    finally:
        driver.communicate(timeout=60)
    partial = sum(len(j.done_keys) for j in _journals(out))
    assert 0 < partial < 300
    summary = run_preprocess(PreprocessRequest(config=cfg, raw_dir=raw, out=out, adapter_cls=FakeAdapter),
                             DaskExecutor(n_workers=2))
    assert summary.complete and summary.skipped >= partial and summary.skipped + summary.processed == 300
    assert summary.samples == reference.samples == 300
    _same_files(tmp_path / "ref", out)


def _journals(out: Path) -> list:  # type: ignore[type-arg]
    try:
        return read_journals(out)
    except (FileNotFoundError, OSError):
        return []


def _profiler_enabled() -> bool:
    import dask

    return bool(dask.config.get("distributed.worker.profile.enabled"))


def test_local_cluster_workers_run_without_the_statistical_profiler() -> None:
    # the profiler's 10 ms stack sampling cost a fifth of a worker's CPU on GIL-bound chunk tasks
    executor = DaskExecutor(n_workers=1)
    try:
        client = executor._connect()
        assert list(client.run(_profiler_enabled).values()) == [False]
    finally:
        executor.close()
    assert _profiler_enabled()  # the driver's own dask settings are left as they were
