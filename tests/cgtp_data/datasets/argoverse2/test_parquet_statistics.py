"""Per-scenario strings from the Parquet statistics: the same scene as a full read, whatever the statistics say."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cgtp_data.datasets.argoverse2 import adapter as av2
from cgtp_data.datasets.argoverse2.adapter import Argoverse2Adapter, _constant_strings_from_statistics
from cgtp_data.errors import RawDataError
from cgtp_data.scene import Scene
from tests.cgtp_data.datasets.argoverse2.conftest import SCENARIOS, map_path, options

pytestmark = pytest.mark.unit


def _copy(tmp_path: Path, av2_dir: Path, table: pa.Table | None = None, **write: Any) -> tuple[Argoverse2Adapter, Path]:
    """A copy of the first real scenario written with ``pq.write_table(**write)``, and its map."""
    sid = SCENARIOS[0]
    folder = tmp_path / "raw" / sid
    folder.mkdir(parents=True)
    source = av2_dir / sid / f"scenario_{sid}.parquet"
    path = folder / source.name
    pq.write_table(pq.read_table(source) if table is None else table, path, **write)
    shutil.copyfile(map_path(av2_dir, sid), folder / f"log_map_archive_{sid}.json")
    return Argoverse2Adapter(options(tmp_path / "raw")), path


def _same_scene(a: Scene, b: Scene) -> None:
    assert (a.scene_id, a.city, a.agent_a, a.agent_b, a.split) == (b.scene_id, b.city, b.agent_a, b.agent_b, b.split)
    assert a.track_a.track_id == b.track_a.track_id
    np.testing.assert_array_equal(a.timestamps_s, b.timestamps_s)
    for x, y in zip(a.tracks, b.tracks, strict=True):
        assert x.track_id == y.track_id
        np.testing.assert_array_equal(x.xy, y.xy)


def test_statistics_give_the_values_and_the_full_read_agrees(tmp_path: Path, av2_dir: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    adapter, path = _copy(tmp_path, av2_dir, row_group_size=1000)  # several row groups, statistics on
    parquet = pq.ParquetFile(path)
    assert parquet.metadata.num_row_groups > 1
    table = parquet.read()
    found = _constant_strings_from_statistics(parquet, ("scenario_id", "focal_track_id", "city", "track_id"))
    assert found == {c: table.column(c)[0].as_py() for c in ("scenario_id", "focal_track_id", "city")}
    (source,) = adapter.list_sources()
    scene = adapter.load_scene(source)
    assert scene.scene_id == SCENARIOS[0]
    # The same scene when nothing comes from the statistics (every column read and checked).
    monkeypatch.setattr(av2, "_constant_strings_from_statistics", lambda parquet, columns: {})
    _same_scene(adapter.load_scene(source), scene)


def test_without_statistics_the_columns_are_read(tmp_path: Path, av2_dir: Path) -> None:
    adapter, path = _copy(tmp_path, av2_dir, write_statistics=False)
    assert _constant_strings_from_statistics(pq.ParquetFile(path), ("scenario_id", "city")) == {}
    (source,) = adapter.list_sources()
    assert adapter.load_scene(source).scene_id == SCENARIOS[0]


def test_row_groups_that_disagree_are_read_and_refused(tmp_path: Path, av2_dir: Path) -> None:
    raw = pq.read_table(av2_dir / SCENARIOS[0] / f"scenario_{SCENARIOS[0]}.parquet")
    half = raw.num_rows // 2
    city = pa.array(["washington-dc"] * half + ["pittsburgh"] * (raw.num_rows - half))
    table = raw.set_column(raw.schema.get_field_index("city"), "city", city)
    adapter, path = _copy(tmp_path, av2_dir, table, row_group_size=half)
    # Each row group is constant, but not the file: no value from the statistics.
    assert "city" not in _constant_strings_from_statistics(pq.ParquetFile(path), ("city",))
    (source,) = adapter.list_sources()
    with pytest.raises(RawDataError, match="'city' must hold one value per scenario"):
        adapter.load_scene(source)


def test_binary_and_null_columns_are_not_taken_from_statistics(tmp_path: Path) -> None:
    path = tmp_path / "t.parquet"
    pq.write_table(pa.table({"b": pa.array([b"x", b"x"]), "n": pa.array(["x", None]), "s": ["x", "x"]}), path)
    assert _constant_strings_from_statistics(pq.ParquetFile(path), ("b", "n", "s", "absent")) == {"s": "x"}
