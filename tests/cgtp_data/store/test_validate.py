"""`validate_store` on a tiny real store: clean, then each kind of corruption is caught with its shard and row."""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cgtp_data.config import FeatureConfig, StoreConfig
from cgtp_data.features.sample import build_sample
from cgtp_data.store.manifest import read_manifest, write_manifest
from cgtp_data.store.schema import SCHEMA_VERSION, StoreDims, sample_schema
from cgtp_data.store.validate import ValidationReport, load_schema_reference, validate_store
from cgtp_data.store.writer import ShardWriter
from tests.cgtp_data.store.shards_store import (
    CONFIG_HASH,
    DIMS,
    append_entry,
    build_store,
    entry_for,
    rewrite_with_version,
    samples,
    scenes,
)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_store(tmp_path_factory.mktemp("validate") / "store")


@pytest.fixture
def store(pristine: Path, tmp_path: Path) -> Path:
    """A fresh copy of the tiny store, free to corrupt."""
    return Path(shutil.copytree(pristine, tmp_path / "store"))


def _first_shard(store: Path) -> str:
    return sorted(read_manifest(store).shards, key=lambda s: s.path)[0].path


def _checks(report: ValidationReport) -> set[str]:
    return {p.check for p in report.problems}


@pytest.mark.unit
def test_clean_store_has_no_problem_and_uses_the_dataset_snapshot(store: Path) -> None:
    report = validate_store(store)
    assert report.ok, [str(p) for p in report.problems]
    assert report.rows_checked == 7 and report.shards_checked == 3 and report.row_groups_checked == 5
    assert report.schema_reference.endswith(f"sample_v{SCHEMA_VERSION}_synthetic.json")


@pytest.mark.unit
def test_without_snapshots_the_code_schema_is_the_reference(store: Path, tmp_path: Path) -> None:
    empty = tmp_path / "no_snapshots"
    empty.mkdir()
    report = validate_store(store, schema_dir=empty)
    assert report.ok and report.schema_reference.startswith("sample_schema(dims) in code")


@pytest.mark.unit
def test_snapshot_of_other_dims_still_checks_names_and_types(tmp_path: Path) -> None:
    ref = load_schema_reference(StoreDims(t_obs=7, t_fut=9), dataset="synthetic")
    assert "other dims" in ref.source


def _truncate(store: Path) -> str:
    rel = _first_shard(store)
    path = store / rel
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return rel


def _flip_byte(store: Path) -> str:
    rel = _first_shard(store)
    path = store / rel
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(data))
    return rel


def _unlisted(store: Path) -> str:
    rel = "shards/train-c00009-0000.parquet"
    shutil.copy(store / _first_shard(store), store / rel)
    return rel


def _missing(store: Path) -> str:
    rel = _first_shard(store)
    (store / rel).unlink()
    return rel


def _other_version_added(store: Path) -> str:
    rel = "shards/train-c00001-0000.parquet"
    rewrite_with_version(store / _first_shard(store), store / rel, SCHEMA_VERSION + 1)
    append_entry(store, read_manifest(store), entry_for(store, rel, 2))
    return rel


def _other_version_replaced(store: Path) -> str:
    """The shard itself was rewritten by another schema version, and the manifest updated to match."""
    rel = _first_shard(store)
    rewrite_with_version(store / rel, store / rel, 99)
    manifest = read_manifest(store)
    manifest.shards = [entry_for(store, rel, 2) if s.path == rel else s for s in manifest.shards]
    write_manifest(store, manifest)
    return rel


def _row_count_lie(store: Path) -> str:
    manifest = read_manifest(store)
    first = manifest.shards[0]
    manifest.shards[0] = dataclasses.replace(first, num_rows=first.num_rows + 1)
    write_manifest(store, manifest)
    return first.path


CORRUPTIONS: list[tuple[Callable[[Path], str], set[str]]] = [
    (_truncate, {"size", "checksum", "readable"}),
    (_flip_byte, {"checksum"}),
    (_unlisted, {"unlisted_file"}),
    (_missing, {"missing_file"}),
    (_other_version_added, {"schema_version"}),
    (_other_version_replaced, {"schema_version"}),
    (_row_count_lie, {"rows"}),
]


@pytest.mark.unit
@pytest.mark.parametrize(
    ("corrupt", "expected"),
    CORRUPTIONS,
    ids=["truncated", "flipped-byte", "file-not-in-manifest", "entry-without-file", "other-schema-version-added",
         "other-schema-version-rewritten", "row-count"],
)
def test_each_corruption_is_caught_with_its_shard(store: Path, corrupt: Callable[[Path], str],
                                                  expected: set[str]) -> None:
    rel = corrupt(store)
    report = validate_store(store)
    assert not report.ok
    assert expected <= _checks(report), [str(p) for p in report.problems]
    assert all(p.shard == rel for p in report.problems if p.check in expected)
    # The other shards are still read in full.
    assert report.rows_checked >= 4


def _write_store(root: Path, rows: list, dims: StoreDims = DIMS) -> Path:  # type: ignore[type-arg]
    """A one-shard store of exactly ``rows`` (samples), for content corruptions."""
    build_store(root, with_errors=False)
    manifest = read_manifest(root)
    for entry in manifest.shards:
        (root / entry.path).unlink()
    with ShardWriter(root, lambda seq: f"shards/train-c00000-{seq:04d}.parquet", sample_schema(dims, CONFIG_HASH),
                     StoreConfig(rows_per_shard=16, rows_per_row_group=2)) as writer:
        writer.write_samples(rows)
    manifest.shards = list(writer.entries)
    write_manifest(root, manifest)
    return root


@pytest.mark.unit
def test_nan_under_a_valid_mask_is_reported_with_row_and_sample_id(tmp_path: Path) -> None:
    rows = samples()
    bad = rows[3]
    history = bad.agent_a.history_xy.copy()
    history[5, 0] = np.nan
    vectors = bad.agent_b.agent_vectors.copy()
    invalid = np.argwhere(~bad.agent_b.agent_vectors_valid)[0]
    vectors[tuple(invalid)] = np.inf  # under a False mask: not a problem
    rows[3] = dataclasses.replace(bad, agent_a=dataclasses.replace(bad.agent_a, history_xy=history),
                                  agent_b=dataclasses.replace(bad.agent_b, agent_vectors=vectors))
    report = validate_store(_write_store(tmp_path / "s", rows))
    assert [(p.check, p.row, p.sample_id) for p in report.problems] == [("finite", 3, bad.sample_id)]
    assert "agent_a.history_xy" in report.problems[0].message


@pytest.mark.unit
def test_duplicate_sample_ids_are_reported_at_the_second_row(tmp_path: Path) -> None:
    rows = samples()
    rows.append(rows[1])
    report = validate_store(_write_store(tmp_path / "s", rows))
    assert [(p.check, p.row) for p in report.problems] == [("unique_id", len(rows) - 1)]
    assert report.problems[0].sample_id == rows[1].sample_id


@pytest.mark.unit
def test_unique_ids_are_checked_on_the_ids_when_hashes_collide(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """Ids are kept as 64-bit hashes; with every hash equal, only the true duplicates are reported, each later
    occurrence naming the first."""
    import cgtp_data.store.validate as validate_module

    monkeypatch.setattr(validate_module, "hash", lambda _: 7, raising=False)
    rows = samples()
    rows += [rows[2], rows[0], rows[2]]
    report = validate_store(_write_store(tmp_path / "s", rows))
    n = len(rows)
    assert [(p.check, p.row, p.sample_id) for p in report.problems] == [
        ("unique_id", n - 3, rows[2].sample_id), ("unique_id", n - 2, rows[0].sample_id),
        ("unique_id", n - 1, rows[2].sample_id)]
    assert report.problems[0].message.endswith("row 2") and report.problems[1].message.endswith("row 0")


@pytest.mark.unit
def test_target_pointing_to_an_invalid_candidate_is_a_label_problem(tmp_path: Path) -> None:
    rows = samples()
    dead = next(i for i, s in enumerate(rows) if s.scene_id == "deadend")
    s = rows[dead]
    invalid = int(np.flatnonzero(~s.agent_a.goal_valid)[0])
    rows[dead] = dataclasses.replace(s, agent_a=dataclasses.replace(s.agent_a, goal_target_index=invalid))
    report = validate_store(_write_store(tmp_path / "s", rows))
    assert [(p.check, p.row) for p in report.problems] == [("labels", dead)]


@pytest.mark.unit
def test_shard_of_other_dims_is_a_shape_problem(store: Path) -> None:
    cfg = FeatureConfig(num_lanes=5)
    dims5 = dataclasses.replace(DIMS, num_lanes=5)
    rel = "shards/train-c00007-0000.parquet"
    with ShardWriter(store, lambda seq: rel, sample_schema(dims5, CONFIG_HASH), StoreConfig(4, 2)) as writer:
        writer.write_samples([build_sample(scenes()[0], cfg)])
    append_entry(store, read_manifest(store), writer.entries[0])
    report = validate_store(store)
    shape = [p for p in report.problems if p.check == "shape"]
    assert shape and all(p.shard == rel for p in shape)
    assert any("goal_xy: shape [1000, 2], dims say [1200, 2]" in p.message for p in shape)


@pytest.mark.unit
def test_validate_streams_row_groups_and_never_reads_a_whole_file(store: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    original = pq.ParquetFile.read_row_group

    def counting(self: pq.ParquetFile, i: int, *args: object, **kwargs: object):  # type: ignore[no-untyped-def]
        calls.append(i)
        return original(self, i, *args, **kwargs)

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("validate read a whole file")

    monkeypatch.setattr(pq.ParquetFile, "read_row_group", counting)
    monkeypatch.setattr(pq.ParquetFile, "read", forbidden)
    monkeypatch.setattr(pq, "read_table", forbidden)
    assert validate_store(store).ok
    assert len(calls) == 5


@pytest.mark.unit
def test_missing_manifest_is_a_problem_not_a_crash(tmp_path: Path) -> None:
    report = validate_store(tmp_path)
    assert [p.check for p in report.problems] == ["manifest"]
