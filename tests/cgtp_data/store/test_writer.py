"""Shard writer: round trip, rolling at the row bound, atomic commits, error table."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cgtp_data.config import StoreConfig
from cgtp_data.errors import SchemaMismatchError
from cgtp_data.features.sample import build_sample
from cgtp_data.store.errors_table import ERROR_SCHEMA
from cgtp_data.store.schema import (
    META_CONFIG_HASH,
    META_DIMS,
    META_SCHEMA_VERSION,
    SCHEMA_VERSION,
    Sample,
    StoreDims,
    decode_batch,
    sample_schema,
)
from cgtp_data.store.writer import TMP_SUFFIX, ErrorRecord, ErrorTableWriter, ShardWriter, file_sha256
from tests.cgtp_data.store.fakes import SMALL_FEATURES, make_scene, toy_lane_graph

DIMS = StoreDims(t_obs=6, t_fut=8, num_others=3, num_lanes=2, goals_per_lane=20)


def _samples(n: int) -> list[Sample]:
    graph = toy_lane_graph()
    return [build_sample(make_scene(f"sc{i}", i, f"sc{i}.csv", 6, 8, lane_graph=graph), SMALL_FEATURES)
            for i in range(n)]


def _name(seq: int) -> str:
    return f"shards/train-c00000-{seq:04d}.parquet"


@pytest.mark.unit
def test_round_trip_equals_input(tmp_path: Path) -> None:
    samples = _samples(5)
    schema = sample_schema(DIMS, "abc123")
    with ShardWriter(tmp_path, _name, schema, StoreConfig(rows_per_shard=10, rows_per_row_group=2)) as w:
        w.write_samples(samples[:3])
        w.write_samples(samples[3:])
    (entry,) = w.entries
    assert entry.num_rows == 5 and entry.num_row_groups == 3
    path = tmp_path / entry.path
    assert entry.num_bytes == path.stat().st_size and entry.sha256 == file_sha256(path)
    table = pq.read_table(path)
    assert table.schema.equals(schema, check_metadata=False)
    meta = pq.ParquetFile(path).schema_arrow.metadata
    assert meta[META_SCHEMA_VERSION] == str(SCHEMA_VERSION).encode() and meta[META_CONFIG_HASH] == b"abc123"
    assert StoreDims.from_json(meta[META_DIMS]) == DIMS
    arrays = decode_batch(table)
    for i, s in enumerate(samples):
        assert arrays["sample_id"][i] == s.sample_id
        for agent in ("agent_a", "agent_b"):
            block = getattr(s, agent)
            for name in ("world_to_agent", "history_xy", "history_valid", "agent_vectors", "goal_xy",
                         "goal_valid", "goal_lane_segment_id", "goal_lane_flags", "future_xy"):
                np.testing.assert_array_equal(arrays[f"{agent}.{name}"][i], getattr(block, name), err_msg=name)
            assert arrays[f"{agent}.goal_target_index"][i] == block.goal_target_index
            assert tuple(arrays[f"{agent}.agent_track_ids"][i]) == block.agent_track_ids
            assert arrays[f"{agent}.object_type"][i] == block.object_type


@pytest.mark.unit
def test_rolls_at_row_bound_with_deterministic_names(tmp_path: Path) -> None:
    samples = _samples(7)
    closed = []
    cfg = StoreConfig(rows_per_shard=3, rows_per_row_group=2)
    with ShardWriter(tmp_path, _name, sample_schema(DIMS), cfg, on_shard_closed=closed.append) as w:
        for s in samples:
            w.write_samples([s])
    assert [e.num_rows for e in closed] == [3, 3, 1]
    assert [e.num_row_groups for e in closed] == [2, 2, 1]
    assert [e.path for e in closed] == [_name(0), _name(1), _name(2)]
    ids = [i for e in closed for i in pq.read_table(tmp_path / e.path).column("sample_id").to_pylist()]
    assert ids == [s.sample_id for s in samples]


@pytest.mark.unit
def test_open_shard_is_only_a_tmp_file_and_abort_removes_it(tmp_path: Path) -> None:
    samples = _samples(3)
    cfg = StoreConfig(rows_per_shard=2, rows_per_row_group=1)
    with pytest.raises(RuntimeError, match="boom"), ShardWriter(tmp_path, _name, sample_schema(DIMS), cfg) as w:
        w.write_samples(samples)  # one full shard committed, one row open
        files = sorted(p.name for p in (tmp_path / "shards").iterdir())
        assert files == [Path(_name(0)).name, Path(_name(1)).name + TMP_SUFFIX]
        raise RuntimeError("boom")
    assert sorted(p.name for p in (tmp_path / "shards").iterdir()) == [Path(_name(0)).name]
    assert pq.read_table(tmp_path / _name(0)).num_rows == 2


@pytest.mark.unit
def test_wrong_shape_is_schema_mismatch(tmp_path: Path) -> None:
    other = StoreDims(t_obs=6, t_fut=8, num_others=3, num_lanes=2, goals_per_lane=10)
    with pytest.raises(SchemaMismatchError), ShardWriter(tmp_path, _name, sample_schema(other), StoreConfig()) as w:
        w.write_samples(_samples(1))
    assert not any((tmp_path / "shards").glob("*")) if (tmp_path / "shards").exists() else True


@pytest.mark.unit
def test_error_table_round_trip(tmp_path: Path) -> None:
    records = [ErrorRecord("a.csv", "a.csv", "read", "RawDataError", "a.csv: missing column X", None),
               ErrorRecord("b.csv", "b.csv", "scene", "SceneError", "b.csv: no AV", "b")]
    with ErrorTableWriter(tmp_path, lambda seq: f"errors/errors-c00000-{seq:04d}.parquet") as w:
        for r in records:
            w.write(r)
        assert w.flush() is not None
        assert w.flush() is None
    table = pq.read_table(tmp_path / w.entries[0].path)
    assert table.schema.equals(ERROR_SCHEMA)
    assert table.to_pylist()[1] == {"source_file": "b.csv", "source_key": "b.csv", "stage": "scene",
                                    "error_type": "SceneError", "reason": "b.csv: no AV", "scene_id": "b"}
    assert pa.types.is_string(table.schema.field("reason").type)
