"""Pipeline: errors recorded, resume after crashes, refusal to mix configs, determinism across -j."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
import pytest

from cgtp_data import pipeline
from cgtp_data.config import FeatureConfig
from cgtp_data.errors import ConfigMismatchError, StoreError
from cgtp_data.pipeline import (
    JoblibExecutor,
    PreprocessRequest,
    SerialExecutor,
    chunk_size_for,
    plan_chunks,
    process_source,
    run_preprocess,
)
from cgtp_data.scene import Scene
from cgtp_data.store.fs import StoreRoot
from cgtp_data.store.manifest import read_manifest
from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.schema import Sample
from tests.cgtp_data.store.fakes import FakeAdapter, small_config, write_sources


class Crash(BaseException):
    """Stands for the process dying: not an ``Exception``, so nothing records it."""


def _request(raw: Path, out: Path, **kw: object) -> PreprocessRequest:
    cfg = kw.pop("config", None) or small_config()
    return PreprocessRequest(config=cfg, raw_dir=raw, out=out, adapter_cls=FakeAdapter, **kw)  # type: ignore[arg-type]


def _ids(out: Path) -> list[str]:
    return FeatureStore(out).sample_ids()


@pytest.mark.unit
def test_chunks_do_not_depend_on_workers() -> None:
    assert chunk_size_for(10, 4096) == 64
    assert chunk_size_for(10_000, 4096) == 625
    assert chunk_size_for(1_000_000, 4096) == 4096
    srcs = [object()] * 130
    assert [len(c) for c in plan_chunks(srcs, 16)] == [64, 64, 2]  # type: ignore[arg-type]


@pytest.mark.unit
def test_process_source_records_each_failure_with_stage(tmp_path: Path) -> None:
    words = {0: "raw", 1: "scene", 2: "map", 3: "mapfmt", 4: "features", 5: "bug", 6: "ok"}
    write_sources(tmp_path, 7, words)
    cfg = small_config()
    adapter = FakeAdapter(pipeline.AdapterOptions(tmp_path, None, True, "train", 6, 8))
    from cgtp_data.features.sample import build_sample

    results = [process_source(adapter, s, cfg.features, build_sample) for s in adapter.list_sources()]
    stages = [(r.stage, r.error_type) for r in results[:6]]  # type: ignore[union-attr]
    assert stages == [("read", "RawDataError"), ("scene", "SceneError"), ("map", "MissingMapError"),
                      ("map", "MapFormatError"), ("features", "FeatureError"), ("read", "ZeroDivisionError")]
    assert all(r.source_file == f"s{i:05d}.scene" and r.source_file in r.reason  # type: ignore[union-attr]
               for i, r in enumerate(results[:6]))
    assert isinstance(results[6], Sample)


@pytest.mark.integration
def test_run_writes_samples_errors_and_manifest(tmp_path: Path) -> None:
    raw, out = tmp_path / "raw", tmp_path / "store"
    write_sources(raw, 70, {3: "raw", 10: "scene", 41: "map"})
    summary = run_preprocess(_request(raw, out))
    assert (summary.num_sources, summary.processed, summary.samples, summary.errors) == (70, 70, 67, 3)
    assert summary.failures == {"read: RawDataError": 1, "scene: SceneError": 1, "map: MissingMapError": 1}
    assert summary.complete and summary.bytes_per_sample > 0
    store = FeatureStore(out)
    assert store.verify() == []
    manifest = read_manifest(out)
    assert manifest.complete and manifest.source_count == 70 and manifest.num_samples == 67
    assert manifest.config["features"]["t_obs"] == 6 and manifest.dims.goals_per_lane == 20
    assert sorted(p.name for p in (out / "shards").iterdir()) == sorted(Path(s.path).name for s in manifest.shards)
    assert [s.path for s in manifest.shards][:2] == ["shards/train-c00000-0000.parquet",
                                                     "shards/train-c00000-0001.parquet"]
    errors = store.read_errors().to_pylist()
    assert sorted(e["source_file"] for e in errors) == ["s00003.scene", "s00010.scene", "s00041.scene"]
    assert {e["stage"] for e in errors} == {"read", "scene", "map"}
    ids = _ids(out)
    assert len(ids) == len(set(ids)) == 67


@pytest.mark.integration
def test_same_content_for_one_and_two_workers(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    write_sources(raw, 150, {7: "scene"})
    a = run_preprocess(_request(raw, tmp_path / "j1"), SerialExecutor())
    b = run_preprocess(_request(raw, tmp_path / "j2", num_workers=2), JoblibExecutor(2))
    assert a.samples == b.samples == 149
    ma, mb = read_manifest(tmp_path / "j1"), read_manifest(tmp_path / "j2")
    assert [(s.path, s.num_rows, s.sha256) for s in ma.shards] == [(s.path, s.num_rows, s.sha256) for s in mb.shards]
    assert FeatureStore(tmp_path / "j1").content_hash() == FeatureStore(tmp_path / "j2").content_hash()


def _crashing_featurize(limit: int):  # type: ignore[no-untyped-def]
    from cgtp_data.features.sample import build_sample

    calls = {"n": 0}

    def featurize(scene: Scene, cfg: FeatureConfig) -> Sample:
        calls["n"] += 1
        if calls["n"] > limit:
            raise Crash("killed")
        return build_sample(scene, cfg)

    return featurize


@pytest.mark.integration
def test_resume_after_crash_has_no_duplicates_or_gaps(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    write_sources(raw, 100, {5: "raw", 77: "scene"})
    reference = run_preprocess(_request(raw, tmp_path / "ref"))
    out = tmp_path / "store"
    with pytest.raises(Crash):
        run_preprocess(_request(raw, out, featurize=_crashing_featurize(45)))
    partial = read_manifest(out)
    assert not partial.complete and 0 < partial.num_samples < 45
    assert not list((out / "shards").glob("*.tmp"))
    assert FeatureStore(out).verify() == []
    summary = run_preprocess(_request(raw, out))
    assert summary.complete and summary.skipped > 0 and summary.skipped + summary.processed == 100
    assert summary.samples == reference.samples == 98 and summary.errors == 2
    ids = _ids(out)
    assert len(ids) == len(set(ids)) == 98
    assert FeatureStore(out).content_hash() == FeatureStore(tmp_path / "ref").content_hash()
    again = run_preprocess(_request(raw, out))
    assert again.processed == 0 and again.skipped == 100 and again.samples == 98


@pytest.mark.integration
def test_crash_between_shard_rename_and_journal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The window where a whole shard exists but its journal entry does not: rerun must not duplicate it."""
    raw, out = tmp_path / "raw", tmp_path / "store"
    write_sources(raw, 60)
    real_write = pipeline.journal._atomic_write_text
    state = {"journals": 0}

    def dying_write(root: StoreRoot, rel: str, text: str, fsync: bool = True) -> None:
        if rel.startswith("progress/") and rel.endswith(".json"):
            state["journals"] += 1
            if state["journals"] == 2:
                raise Crash("killed after the second shard's rename")
        real_write(root, rel, text, fsync)

    monkeypatch.setattr(pipeline.journal, "_atomic_write_text", dying_write)
    with pytest.raises(Crash):
        run_preprocess(_request(raw, out))
    monkeypatch.setattr(pipeline.journal, "_atomic_write_text", real_write)
    on_disk = sorted(p.name for p in (out / "shards").glob("*.parquet"))
    assert len(on_disk) == 2 and read_manifest(out).num_samples == 16  # the 2nd shard is not listed
    assert [s.path for s in FeatureStore(out).shards] == ["shards/train-c00000-0000.parquet"]
    summary = run_preprocess(_request(raw, out))
    ids = _ids(out)
    assert summary.samples == 60 and len(ids) == len(set(ids)) == 60
    assert FeatureStore(out).verify() == []


@pytest.mark.integration
def test_other_config_refuses_unless_overwrite(tmp_path: Path) -> None:
    raw, out = tmp_path / "raw", tmp_path / "store"
    write_sources(raw, 20)
    run_preprocess(_request(raw, out))
    other = small_config(goals_per_lane=10)
    with pytest.raises(ConfigMismatchError, match="--overwrite"):
        run_preprocess(_request(raw, out, config=other))
    with pytest.raises(ConfigMismatchError, match="sources"):
        run_preprocess(_request(raw, out, limit=10))
    summary = run_preprocess(_request(raw, out, config=other, overwrite=True))
    assert summary.samples == 20 and FeatureStore(out).dims.goals_per_lane == 10


@pytest.mark.unit
def test_refuses_to_overwrite_a_folder_that_is_not_a_store(tmp_path: Path) -> None:
    raw, out = tmp_path / "raw", tmp_path / "precious"
    write_sources(raw, 3)
    out.mkdir()
    (out / "thesis.tex").write_text("x")
    with pytest.raises(StoreError, match="not a CGTP store"):
        run_preprocess(_request(raw, out, overwrite=True))
    assert (out / "thesis.tex").exists()


@pytest.mark.unit
def test_adapter_built_once_per_worker(tmp_path: Path) -> None:
    raw, out = tmp_path / "raw", tmp_path / "store"
    write_sources(raw, 130)
    pipeline._WORKER_ADAPTER.clear()
    run_preprocess(_request(raw, out))
    (adapter,) = pipeline._WORKER_ADAPTER.values()
    assert isinstance(adapter, FakeAdapter) and adapter.maps_built == 1
    assert len(read_manifest(out).shards) == 9  # 3 chunks (64, 64, 2) of 16-row shards: 4 + 4 + 1
    assert pq.ParquetFile(out / read_manifest(out).shards[0].path).metadata.num_row_groups == 2


@pytest.mark.integration
def test_pair_type_filter_counts_filtered_pairs_and_resume_keeps_the_count(tmp_path: Path) -> None:
    """Pairs of other types are counted as filtered (never errors or samples), in the summary, the manifest
    and the journals, so that a resumed run reports the same count as one uninterrupted run."""
    import dataclasses

    from cgtp_data.config import PairConfig

    raw = tmp_path / "raw"
    peds = {i: "ped" for i in (2, 9, 30, 31, 60, 88)}
    write_sources(raw, 100, {**peds, 40: "scene"})
    cfg = dataclasses.replace(small_config(), pairs=PairConfig(types=("vehicle",)))
    reference = run_preprocess(_request(raw, tmp_path / "ref", config=cfg))
    assert (reference.samples, reference.errors, reference.filtered) == (93, 1, 6)
    assert read_manifest(tmp_path / "ref").num_filtered == 6
    assert "6 pairs left out" in reference.format()
    ids = _ids(tmp_path / "ref")
    assert not {f"s{i:05d}" for i in peds} & {i.split("#")[0] for i in ids}
    # Crash after 45 featurized scenes (the filtered ones are never featurized), then resume.
    out = tmp_path / "store"
    with pytest.raises(Crash):
        run_preprocess(_request(raw, out, config=cfg, featurize=_crashing_featurize(45)))
    resumed = run_preprocess(_request(raw, out, config=cfg))
    assert resumed.skipped > 0 and (resumed.samples, resumed.errors, resumed.filtered) == (93, 1, 6)
    assert FeatureStore(out).content_hash() == FeatureStore(tmp_path / "ref").content_hash()
    again = run_preprocess(_request(raw, out, config=cfg))
    assert again.processed == 0 and again.filtered == 6 and read_manifest(out).num_filtered == 6
    # No filter: the pedestrian pairs are samples.
    everything = run_preprocess(_request(raw, tmp_path / "all"))
    assert (everything.samples, everything.errors, everything.filtered) == (99, 1, 0)


@pytest.mark.integration
@pytest.mark.parametrize("jobs", [1, 2])
def test_a_degenerate_way_skips_one_lane_not_the_city(tmp_path: Path, jobs: int) -> None:
    """One way with a single node in the city map: every scene still makes a sample, and the skipped lane
    is counted once in the summary and the manifest, however many workers read the map."""
    from cgtp_data.config import default_config_path, load_preprocess_config
    from tests.cgtp_data.store.fakes import av1_rows, write_av1_csv, write_av1_map

    map_dir = tmp_path / "maps"
    path = write_av1_map(map_dir)
    text = path.read_text().replace("</ArgoverseVectorMap>", '<way lane_id="4242"><nd ref="0"/></way>\n'
                                    "</ArgoverseVectorMap>")
    path.write_text(text)
    for i in range(130):  # 3 chunks of 64, 64, 2 sources
        write_av1_csv(tmp_path / "data" / f"{i}.csv", av1_rows(i))
    cfg = load_preprocess_config(default_config_path("argoverse"))
    request = PreprocessRequest(config=cfg, raw_dir=tmp_path / "data", map_dir=map_dir, out=tmp_path / "store",
                                num_workers=jobs)
    summary = run_preprocess(request, JoblibExecutor(2) if jobs == 2 else SerialExecutor())
    assert summary.errors == 0 and summary.samples == 130
    assert summary.map_warnings == {str(path): 1}
    assert "map warnings 1 degenerate lane(s) skipped in 1 map file(s)" in summary.format()
    assert read_manifest(tmp_path / "store").map_warnings == summary.map_warnings


def test_fewer_gc_passes_raises_thresholds_and_restores_them() -> None:
    import gc

    from cgtp_data.pipeline.chunks import CHUNK_GC_THRESHOLDS, fewer_gc_passes

    old = gc.get_threshold()
    try:
        gc.set_threshold(700, 80, 10)  # generation 1 above the chunk's: kept, never lowered
        with fewer_gc_passes():
            assert gc.get_threshold() == (CHUNK_GC_THRESHOLDS[0], 80, CHUNK_GC_THRESHOLDS[2])
        assert gc.get_threshold() == (700, 80, 10)
        with pytest.raises(RuntimeError), fewer_gc_passes():
            raise RuntimeError("a failing chunk")
        assert gc.get_threshold() == (700, 80, 10)
    finally:
        gc.set_threshold(*old)


@pytest.mark.integration
def test_chunks_allocate_from_the_system_arrow_pool_and_the_caller_keeps_its_own(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pyarrow as pa

    from cgtp_data.features.sample import build_sample

    monkeypatch.delenv("ARROW_DEFAULT_MEMORY_POOL", raising=False)
    seen: list[str] = []

    def featurize(scene: Scene, cfg: FeatureConfig) -> Sample:
        seen.append(pa.default_memory_pool().backend_name)
        return build_sample(scene, cfg)

    raw = tmp_path / "raw"
    write_sources(raw, 20)
    caller = pa.default_memory_pool()
    try:
        pa.set_memory_pool(pa.mimalloc_memory_pool())  # pyarrow's Linux default, the pool the chunks avoid
    except NotImplementedError:
        pytest.skip("this pyarrow build has no mimalloc")
    try:
        mine = pa.default_memory_pool().backend_name
        assert run_preprocess(_request(raw, tmp_path / "store", featurize=featurize)).samples == 20
        assert set(seen) == {"system"} and len(seen) == 20
        assert pa.default_memory_pool().backend_name == mine  # restored for the caller
        monkeypatch.setenv("ARROW_DEFAULT_MEMORY_POOL", mine)  # the user's own choice is left alone
        seen.clear()
        assert run_preprocess(_request(raw, tmp_path / "store2", featurize=featurize)).samples == 20
        assert set(seen) == {mine}
    finally:
        pa.set_memory_pool(caller)


_SPAWNER = """
import subprocess, sys
big = bytearray(500 << 20)
big[::4096] = b"\\1" * len(big[::4096])  # resident
child = "from cgtp_data.pipeline.chunks import _peak_rss_bytes; print(_peak_rss_bytes())"
print(subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, check=True).stdout)
"""


@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="Linux: ru_maxrss survives exec there")
def test_a_worker_reports_its_own_peak_memory_not_that_of_the_process_that_spawned_it() -> None:
    """A process started (fork and exec, as loky starts workers) by one holding 500 MiB reports its own peak."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SPAWNER], capture_output=True, text=True, check=True, timeout=120)
    peak_mib = int(out.stdout.strip()) / 2**20
    assert 10 < peak_mib < 400, peak_mib
