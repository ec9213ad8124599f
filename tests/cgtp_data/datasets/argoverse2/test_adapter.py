"""The Argoverse 2 adapter on the four real scenarios, and on broken copies of them in ``tmp_path``."""

from __future__ import annotations

import logging
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from cgtp_data.datasets.argoverse2.adapter import AV_TRACK_ID, OBJECT_TYPES, Argoverse2Adapter
from cgtp_data.datasets.base import SceneSource, adapter_class
from cgtp_data.errors import MapFormatError, MissingMapError, RawDataError, SceneError
from cgtp_data.scene import DatasetName, ObjectType, Scene
from tests.cgtp_data.datasets.argoverse2.conftest import (
    SCENARIOS,
    TEST_SPLIT_SCENARIO,
    WIDE_LAYOUT_SCENARIO,
    map_path,
    options,
)


def _raw(av2_dir: Path, scenario_id: str) -> pa.Table:
    return pq.read_table(av2_dir / scenario_id / f"scenario_{scenario_id}.parquet")


@pytest.mark.unit
def test_registry_finds_the_adapter() -> None:
    assert adapter_class(DatasetName.ARGOVERSE2) is Argoverse2Adapter
    assert Argoverse2Adapter.dataset is DatasetName.ARGOVERSE2


@pytest.mark.unit
def test_list_sources_is_one_per_scenario_sorted_and_skips_the_map_only_folder(
    av2_adapter: Argoverse2Adapter, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO, logger="cgtp_data.datasets.argoverse2.adapter"):
        sources = av2_adapter.list_sources()
    assert [s.path.parent.name for s in sources] == list(SCENARIOS)
    assert [s.relative for s in sources] == [f"{sid}/scenario_{sid}.parquet" for sid in SCENARIOS]
    assert all(s.path.is_file() and s.record == 0 for s in sources)
    assert any("dummy_log_map_" in r.getMessage() and "skipped" in r.getMessage() for r in caplog.records)


@pytest.mark.unit
def test_list_sources_of_a_missing_dir_is_a_raw_data_error(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="nowhere"):
        Argoverse2Adapter(options(tmp_path / "nowhere")).list_sources()


@pytest.mark.unit
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_real_scene_matches_its_parquet(av2_dir: Path, av2_scenes: dict[str, Scene], scenario_id: str) -> None:
    scene = av2_scenes[scenario_id]
    raw = _raw(av2_dir, scenario_id).to_pandas()
    assert scene.dataset is DatasetName.ARGOVERSE2
    assert scene.scene_id == scenario_id
    assert scene.city == raw["city"].iloc[0]
    assert scene.source_file == f"{scenario_id}/scenario_{scenario_id}.parquet"
    assert (scene.t_obs, scene.num_steps, scene.t_fut) == (50, 110, 60)
    np.testing.assert_allclose(np.diff(scene.timestamps_s), 0.1, atol=1e-6)
    assert scene.timestamps_s[0] == pytest.approx(raw["start_timestamp"].iloc[0] * 1e-9)
    # Every track of the file, in file order; positions, heading and velocity on the grid.
    assert [t.track_id for t in scene.tracks] == list(dict.fromkeys(raw["track_id"]))
    for track in scene.tracks:
        rows = raw[raw["track_id"] == track.track_id]
        steps = rows["timestep"].to_numpy()
        assert track.xy.shape == (110, 2) and track.valid.shape == (110,)
        np.testing.assert_array_equal(np.flatnonzero(track.valid), np.sort(steps))
        np.testing.assert_array_equal(track.xy[steps], rows[["position_x", "position_y"]].to_numpy())
        assert track.heading_rad is not None and track.velocity_xy is not None
        np.testing.assert_array_equal(track.heading_rad[steps], rows["heading"].to_numpy())
        np.testing.assert_array_equal(track.velocity_xy[steps], rows[["velocity_x", "velocity_y"]].to_numpy())
        assert not track.xy[~track.valid].any()
        assert track.box_length_width_m is None
        assert track.dataset_type == rows["object_type"].iloc[0]
        assert track.object_type is OBJECT_TYPES.get(track.dataset_type, ObjectType.OTHER)
    # The pair: A = focal, B = AV, both observed at the current step.
    assert scene.track_a.track_id == raw["focal_track_id"].iloc[0]
    assert scene.track_b.track_id == AV_TRACK_ID
    assert scene.track_a.valid[49] and scene.track_b.valid[49]
    assert scene.sample_id == f"argoverse2/{scenario_id}/{scene.track_a.track_id}/AV"
    assert scene.lane_graph is not None and len(scene.lane_graph) > 10


@pytest.mark.unit
def test_object_types_are_kept(av2_scenes: dict[str, Scene]) -> None:
    raw_types = {t.dataset_type for s in av2_scenes.values() for t in s.tracks}
    # The samples hold vehicles, pedestrians, cyclists, motorcyclists and several "other" kinds.
    assert {"vehicle", "pedestrian", "cyclist", "motorcyclist", "static", "background"} <= raw_types
    ours = {(t.dataset_type, t.object_type) for s in av2_scenes.values() for t in s.tracks}
    assert ("motorcyclist", ObjectType.CYCLIST) in ours
    assert ("riderless_bicycle", ObjectType.OTHER) in ours
    assert av2_scenes[SCENARIOS[1]].track_a.object_type is ObjectType.CYCLIST  # a cyclist is focal there


@pytest.mark.unit
def test_both_column_layouts_load(av2_dir: Path, av2_scenes: dict[str, Scene]) -> None:
    widths = {sid: _raw(av2_dir, sid).num_columns for sid in SCENARIOS}
    assert widths[WIDE_LAYOUT_SCENARIO] == 18
    assert sorted(widths.values()) == [16, 16, 16, 18]
    assert all(av2_scenes[sid].tracks for sid in SCENARIOS)


@pytest.mark.unit
def test_test_split_scenario_is_padded_and_has_no_future(av2_scenes: dict[str, Scene]) -> None:
    scene = av2_scenes[TEST_SPLIT_SCENARIO]
    assert not scene.has_future and scene.split == "test"
    assert scene.num_steps == 110 and scene.t_obs == 50
    assert all(not t.valid[50:].any() for t in scene.tracks)
    assert scene.track_a.valid[:50].all()
    others = [s for sid, s in av2_scenes.items() if sid != TEST_SPLIT_SCENARIO]
    assert all(s.has_future and s.split == "val" and s.track_a.valid[50:].any() for s in others)


@pytest.mark.unit
def test_test_split_option_drops_the_future(av2_dir: Path) -> None:
    adapter = Argoverse2Adapter(options(av2_dir, split="test"))
    scene = adapter.load_scene(adapter.list_sources()[0])
    assert not scene.has_future and scene.split == "test"
    assert all(not t.valid[50:].any() for t in scene.tracks)


@pytest.mark.unit
def test_shorter_windows_cut_the_grid(av2_dir: Path) -> None:
    adapter = Argoverse2Adapter(options(av2_dir, t_obs=20, t_fut=30))
    scene = adapter.load_scene(adapter.list_sources()[0])
    assert (scene.t_obs, scene.num_steps) == (20, 50)
    assert all(t.xy.shape == (50, 2) for t in scene.tracks)


@pytest.mark.unit
def test_no_map_option_gives_scenes_without_a_lane_graph(av2_dir: Path) -> None:
    adapter = Argoverse2Adapter(options(av2_dir, use_map=False))
    assert all(adapter.load_scene(s).lane_graph is None for s in adapter.list_sources())


@pytest.mark.unit
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_lanes_near_finds_the_focal_agents_lane(av2_scenes: dict[str, Scene], scenario_id: str) -> None:
    scene = av2_scenes[scenario_id]
    assert scene.lane_graph is not None
    track = scene.track_a
    xy = track.xy[scene.t_obs - 1]
    near = scene.lane_graph.lanes_near(xy, 3.0)
    assert near, f"no lane within 3 m of the focal agent at {xy}"
    if track.object_type is ObjectType.VEHICLE or track.object_type is ObjectType.CYCLIST:
        # One of the close lanes runs along the agent's heading (within 30 degrees).
        heading = float(track.heading_rad[scene.t_obs - 1]) if track.heading_rad is not None else 0.0
        diffs = [abs(math.remainder(c.direction_rad - heading, 2 * math.pi)) for c in near]
        assert min(diffs) < math.radians(30.0)


# ------------------------------------------------------------------------------ broken copies
def _write_copy(
    tmp_path: Path, av2_dir: Path, edit: Callable[[pa.Table], pa.Table], scenario_id: str = SCENARIOS[0]
) -> tuple[Argoverse2Adapter, SceneSource]:
    """A copy of one real scenario (edited) and its map under ``tmp_path``; the adapter and its source."""
    folder = tmp_path / "raw" / scenario_id
    folder.mkdir(parents=True)
    pq.write_table(edit(_raw(av2_dir, scenario_id)), folder / f"scenario_{scenario_id}.parquet")
    shutil.copyfile(map_path(av2_dir, scenario_id), folder / f"log_map_archive_{scenario_id}.json")
    adapter = Argoverse2Adapter(options(tmp_path / "raw"))
    (source,) = adapter.list_sources()
    return adapter, source


def _set_column(table: pa.Table, name: str, values: object) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, pa.array(values))


def _nan_position(t: pa.Table) -> pa.Table:
    x = t.column("position_x").to_numpy().copy()
    x[5] = np.nan
    return _set_column(t, "position_x", x)


def _focal_missing_now(t: pa.Table) -> pa.Table:
    focal = t.column("focal_track_id")[0].as_py()
    drop = pc.and_(pc.equal(t.column("track_id"), focal), pc.equal(t.column("timestep"), 49))
    return t.filter(pc.invert(drop))


@pytest.mark.unit
@pytest.mark.parametrize(
    ("edit", "error", "message"),
    [
        (lambda t: t.drop_columns(["position_y"]), RawDataError, "missing column.*position_y"),
        (lambda t: t.drop_columns(["focal_track_id", "city"]), RawDataError, "missing column.*focal_track_id"),
        (lambda t: t.filter(pc.not_equal(t.column("track_id"), "AV")), SceneError, "no AV track"),
        (lambda t: _set_column(t, "focal_track_id", ["nobody"] * t.num_rows), SceneError, "no focal track"),
        (_focal_missing_now, SceneError, "focal track .* not observed at the current step 49"),
        (_nan_position, RawDataError, "NaN/inf position"),
        (lambda t: pa.concat_tables([t, t.slice(0, 1)]), RawDataError, "duplicate"),
        (lambda t: _set_column(t, "timestep", np.full(t.num_rows, -1)), RawDataError, "negative timestep"),
        (lambda t: t.slice(0, 0), RawDataError, "no rows"),
        (lambda t: _set_column(t, "city", ["a", "b"] * (t.num_rows // 2)), RawDataError, "one value per scenario"),
        (lambda t: _set_column(t, "focal_track_id", ["AV"] * t.num_rows), SceneError, "focal track is the AV"),
    ],
    ids=[
        "no-position-y",
        "no-focal-column",
        "no-av",
        "unknown-focal",
        "focal-not-current",
        "nan-position",
        "duplicate-row",
        "negative-timestep",
        "empty",
        "two-cities",
        "focal-is-av",
    ],
)
def test_broken_scenario_raises_naming_the_file(
    tmp_path: Path,
    av2_dir: Path,
    edit: Callable[[pa.Table], pa.Table],
    error: type[Exception],
    message: str,
) -> None:
    adapter, source = _write_copy(tmp_path, av2_dir, edit)
    with pytest.raises(error, match=message) as info:
        adapter.load_scene(source)
    assert source.relative in str(info.value)


@pytest.mark.unit
def test_unreadable_parquet_is_a_raw_data_error(tmp_path: Path) -> None:
    folder = tmp_path / "abc"
    folder.mkdir()
    (folder / "scenario_abc.parquet").write_bytes(b"PAR1 this is not parquet")
    adapter = Argoverse2Adapter(options(tmp_path))
    (source,) = adapter.list_sources()
    with pytest.raises(RawDataError, match="abc/scenario_abc.parquet"):
        adapter.load_scene(source)
    source.path.unlink()
    with pytest.raises(RawDataError, match="not found"):
        adapter.load_scene(source)


@pytest.mark.unit
def test_missing_map_is_a_missing_map_error(tmp_path: Path, av2_dir: Path) -> None:
    adapter, source = _write_copy(tmp_path, av2_dir, lambda t: t)
    next(source.path.parent.glob("log_map_archive_*.json")).unlink()
    with pytest.raises(MissingMapError, match=source.relative):
        adapter.load_scene(source)
    no_map = Argoverse2Adapter(options(tmp_path / "raw", use_map=False))
    assert no_map.load_scene(source).lane_graph is None


@pytest.mark.unit
def test_corrupt_map_is_a_map_format_error_naming_the_map(tmp_path: Path, av2_dir: Path) -> None:
    adapter, source = _write_copy(tmp_path, av2_dir, lambda t: t)
    map_file = next(source.path.parent.glob("log_map_archive_*.json"))
    map_file.write_bytes(map_file.read_bytes()[:1000])
    with pytest.raises(MapFormatError, match=map_file.name):
        adapter.load_scene(source)


@pytest.mark.unit
def test_rows_past_the_grid_and_a_renamed_map_are_handled(tmp_path: Path, av2_dir: Path) -> None:
    # A longer scenario than the window (extra rows are dropped), and a map archive under another name.
    def longer(t: pa.Table) -> pa.Table:
        extra = t.filter(pc.equal(t.column("timestep"), 109))
        return pa.concat_tables([t, _set_column(extra, "timestep", np.full(extra.num_rows, 110))])

    adapter, source = _write_copy(tmp_path, av2_dir, longer)
    map_file = next(source.path.parent.glob("log_map_archive_*.json"))
    map_file.rename(map_file.with_name("log_map_archive_other_name.json"))
    scene = adapter.load_scene(source)
    assert scene.num_steps == 110 and scene.lane_graph is not None
