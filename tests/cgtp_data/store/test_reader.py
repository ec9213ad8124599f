"""Reader: manifest and version checks, row-group streaming, lookups; the store read by plain Arrow tools."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cgtp_data.errors import SchemaMismatchError, StoreError
from cgtp_data.pipeline import PreprocessRequest, run_preprocess
from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.schema import F_A, SCHEMA_VERSION, field_shape
from tests.cgtp_data.store.fakes import FakeAdapter, small_config, write_sources

N = 40  # 1 error -> 39 samples in shards of 16 rows, row groups of 8


@pytest.fixture(scope="module")
def store_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("reader")
    write_sources(root / "raw", N, {13: "scene"})
    run_preprocess(PreprocessRequest(config=small_config(), raw_dir=root / "raw", out=root / "store",
                                     adapter_cls=FakeAdapter))
    return root / "store"


@pytest.mark.unit
def test_lists_shards_and_streams_row_groups(store_dir: Path) -> None:
    store = FeatureStore(store_dir)
    assert len(store) == N - 1 and [s.num_rows for s in store.shards] == [16, 16, 7]
    refs = store.row_groups()
    assert [r.num_rows for r in refs] == [8, 8, 8, 8, 7]
    assert [r.first_row for r in refs] == [0, 8, 16, 24, 32]
    batches = list(store.iter_batches(columns=["sample_id", "agent_a"]))
    assert [b.num_rows for b in batches] == [8, 8, 8, 8, 7]
    assert batches[0].schema.names == ["sample_id", "agent_a"]
    decoded = next(store.iter_decoded(refs=refs[1:2]))
    d = store.dims
    assert decoded["agent_a.goal_xy"].shape == (8, d.num_goals, 2)
    assert decoded["agent_b.agent_vectors"].shape == (8, d.num_agents, d.t_obs - 1, 7)
    assert decoded["agent_a.goal_xy"].dtype == np.float32


@pytest.mark.unit
def test_keeps_a_few_shards_open_and_reopens_the_others(store_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A reader of a many-shard store must not hold every shard open (each holds what it read: memory that grew
    with the store); a shard closed on the way is opened again, with the same rows."""
    import cgtp_data.store.reader as reader_module

    monkeypatch.setattr(reader_module, "MAX_OPEN_SHARDS", 1)
    store = FeatureStore(store_dir)
    first = [sid for b in store.iter_batches(columns=["sample_id"]) for sid in b.column(0).to_pylist()]
    assert len(store._files) == 1  # of 3 shards
    again = [sid for b in store.iter_batches(columns=["sample_id"]) for sid in b.column(0).to_pylist()]
    assert first == again == store.sample_ids() and len(first) == N - 1
    assert store.read_index(0)["sample_id"][0] == first[0] and len(store._files) == 1


@pytest.mark.unit
def test_read_by_index_and_id(store_dir: Path) -> None:
    store = FeatureStore(store_dir)
    ids = store.sample_ids()
    assert len(ids) == len(set(ids)) == N - 1
    row = store.read_index(20)
    assert row["sample_id"][0] == ids[20] and row["agent_a.history_xy"].shape == (1, store.dims.t_obs, 2)
    by_id = store.read_id(ids[33])
    np.testing.assert_array_equal(by_id["agent_b.goal_xy"], store.read_index(33)["agent_b.goal_xy"])
    assert store.read_index(-1)["sample_id"][0] == ids[-1]
    with pytest.raises(KeyError):
        store.read_id("nope")
    with pytest.raises(IndexError):
        store.read_index(N)


@pytest.mark.unit
def test_reader_never_lists_tmp_or_unlisted_files(store_dir: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(store_dir, copy)
    (copy / "shards" / "train-c00000-0003.parquet.tmp").write_bytes(b"PAR1 half a shard")
    shutil.copy(copy / "shards" / "train-c00000-0000.parquet", copy / "shards" / "train-c00000-0009.parquet")
    store = FeatureStore(copy)
    assert [Path(s.path).name for s in store.shards] == [
        "train-c00000-0000.parquet", "train-c00000-0001.parquet", "train-c00000-0002.parquet"]
    assert len(store.sample_ids()) == N - 1 and store.verify() == []


@pytest.mark.unit
def test_unknown_schema_version_is_refused(store_dir: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(store_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["schema_version"] = 99
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(SchemaMismatchError, match="schema version 99"):
        FeatureStore(copy)
    with pytest.raises(StoreError, match="no manifest"):
        FeatureStore(tmp_path / "nothing")


@pytest.mark.unit
def test_verify_reports_a_corrupted_shard(store_dir: Path, tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(store_dir, copy)
    path = copy / "shards" / "train-c00000-0001.parquet"
    data = bytearray(path.read_bytes())
    data[100] ^= 0xFF
    path.write_bytes(bytes(data))
    problems = FeatureStore(copy).verify()
    assert problems == ["shards/train-c00000-0001.parquet: sha256 differs from the manifest"]


@pytest.mark.integration
def test_plain_pyarrow_duckdb_polars_read_the_store(store_dir: Path) -> None:
    import duckdb
    import polars as pl
    import pyarrow.dataset as ds

    d = FeatureStore(store_dir).dims
    k = d.num_goals
    table = ds.dataset(store_dir / "shards", format="parquet").to_table()
    assert table.num_rows == N - 1
    goal_field = table.schema.field("agent_a").type.field("goal_xy")
    # Schema v3: one flat row-major list per field, the shape in the field's metadata.
    assert goal_field.type.list_size == 2 * k and not pa.types.is_list(goal_field.type.value_type)
    assert field_shape(goal_field) == (k, 2)
    assert json.loads(goal_field.metadata[b"cgtp.shape"]) == [k, 2]
    assert pq.ParquetFile(next((store_dir / "shards").glob("*.parquet"))).schema_arrow.metadata[
        b"cgtp.schema_version"] == str(SCHEMA_VERSION).encode()

    glob = str(store_dir / "shards" / "*.parquet")
    con = duckdb.connect()
    n, goals, hist, vec = con.execute(
        f"SELECT count(*), min(len(agent_a.goal_xy)), min(len(agent_b.history_xy)),"
        f" min(len(agent_a.agent_vectors)) FROM read_parquet('{glob}')"
    ).fetchone()
    assert (n, goals, hist, vec) == (N - 1, 2 * k, 2 * d.t_obs, d.num_agents * (d.t_obs - 1) * F_A)
    # Row-major: the last observed point (1-based list indices 2 t_obs - 1, 2 t_obs) is the frame's origin.
    xy = con.execute(f"SELECT agent_a.history_xy[{2 * d.t_obs - 1}], agent_a.history_xy[{2 * d.t_obs}]"
                     f" FROM read_parquet('{glob}') LIMIT 1").fetchone()
    assert xy == (0.0, 0.0)
    cities = con.execute(f"SELECT DISTINCT city FROM read_parquet('{glob}')").fetchall()
    assert cities == [("TOY",)]

    frame = pl.read_parquet(glob)
    assert frame.height == N - 1
    goals_col = frame["agent_a"].struct.field("goal_xy")
    first = goals_col.to_list()[0]
    assert len(first) == 2 * k
    decoded = FeatureStore(store_dir).read_id(frame["sample_id"][0])["agent_a.goal_xy"][0]
    np.testing.assert_array_equal(np.asarray(first, dtype=np.float32).reshape(k, 2), decoded)
    lazy = pl.scan_parquet(glob).select(pl.col("sample_id")).collect()
    assert lazy.height == N - 1
