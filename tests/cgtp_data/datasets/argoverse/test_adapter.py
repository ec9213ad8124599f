"""Argoverse 1 adapter: layout, scene fields, time windows, pair history, maps, and the 69 real CSVs."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cgtp_data.datasets.argoverse import adapter as adapter_module
from cgtp_data.datasets.argoverse.adapter import ArgoverseAdapter
from cgtp_data.datasets.base import AdapterOptions, adapter_class
from cgtp_data.errors import ConfigError, MapFormatError, MissingMapError, RawDataError, SceneError
from cgtp_data.maps.cache import ParsedMap
from cgtp_data.scene import DatasetName, ObjectType, Scene
from tests.cgtp_data.datasets.argoverse.av1_files import sequence_rows, write_csv, write_fork_map

Rows = list[list[str]]


def _options(raw_dir: Path, **kw: object) -> AdapterOptions:
    base: dict[str, object] = dict(raw_dir=raw_dir, map_dir=None, use_map=False, split="train", t_obs=20, t_fut=30)
    base.update(kw)
    return AdapterOptions(**base)  # type: ignore[arg-type]


def _load(raw_dir: Path, name: str, rows: Rows, **kw: object) -> Scene:
    write_csv(raw_dir / "train" / "data" / name, rows)
    adapter = ArgoverseAdapter(_options(raw_dir, **kw))
    (source,) = [s for s in adapter.list_sources() if s.path.name == name]
    return adapter.load_scene(source)


@pytest.mark.unit
def test_registry_gives_the_argoverse_adapter() -> None:
    assert adapter_class(DatasetName.ARGOVERSE) is ArgoverseAdapter
    assert ArgoverseAdapter.dataset is DatasetName.ARGOVERSE


@pytest.mark.unit
def test_list_sources_is_recursive_and_sorted(tmp_path: Path) -> None:
    for name in ["10.csv", "2.csv", "1.csv"]:
        write_csv(tmp_path / "train" / "data" / name, sequence_rows(num_steps=2))
    (tmp_path / "train" / "notes.txt").write_text("not a csv")
    sources = ArgoverseAdapter(_options(tmp_path)).list_sources()
    assert [s.relative for s in sources] == ["train/data/1.csv", "train/data/10.csv", "train/data/2.csv"]
    assert all(s.path.is_absolute() and s.path.is_file() for s in sources)


@pytest.mark.unit
def test_list_sources_paths_are_resolved_like_path_resolve(tmp_path: Path) -> None:
    """Through a linked root, a linked file and a linked folder: every path as ``Path.resolve`` gives it."""
    real = tmp_path / "real"
    write_csv(real / "data" / "1.csv", sequence_rows(num_steps=2))
    write_csv(tmp_path / "elsewhere" / "7.csv", sequence_rows(num_steps=2))
    write_csv(tmp_path / "other" / "8.csv", sequence_rows(num_steps=2))
    (real / "data" / "2.csv").symlink_to(tmp_path / "elsewhere" / "7.csv")  # a linked file
    (real / "linked").symlink_to(tmp_path / "other", target_is_directory=True)  # rglob does not enter it
    (tmp_path / "root").symlink_to(real, target_is_directory=True)  # a linked root
    for raw_dir in (real, tmp_path / "root", tmp_path / "root" / ".." / "root"):
        sources = ArgoverseAdapter(_options(raw_dir)).list_sources()
        assert [s.relative for s in sources] == ["data/1.csv", "data/2.csv"]
        assert [s.path for s in sources] == [(raw_dir / s.relative).resolve() for s in sources]
        assert sources[1].path == (tmp_path / "elsewhere" / "7.csv").resolve()
        assert sources[0].path == (real / "data" / "1.csv").resolve()


@pytest.mark.unit
def test_list_sources_lists_what_rglob_lists(tmp_path: Path) -> None:
    """The scandir listing against ``Path.rglob("*.csv")`` on an odd tree: nested folders, a folder named
    ``x.csv``, a dotfile, an upper-case suffix, a broken link, a linked folder (not entered), other files."""
    from cgtp_data.datasets.argoverse.adapter import _csv_files

    for rel in ("a/1.csv", "a/b/c/2.csv", "a/.3.csv", "a/4.CSV", "a/5.csv.txt", "6.csv", "d.csv/7.csv"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x")
    (tmp_path / "a" / "broken.csv").symlink_to(tmp_path / "nowhere.csv")
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "8.csv").write_text("x")
    (tmp_path / "a" / "linked").symlink_to(tmp_path / "outside", target_is_directory=True)
    (tmp_path / "a" / "9.csv").symlink_to(tmp_path / "outside" / "8.csv")
    for top in (tmp_path, tmp_path / "a"):
        rel_top = top.relative_to(tmp_path).as_posix()
        expected = sorted((p.relative_to(tmp_path).as_posix(), p.is_symlink()) for p in top.rglob("*.csv"))
        assert sorted(_csv_files(str(top), rel_top)) == expected
        assert ("a/broken.csv", True) in expected and ("a/9.csv", True) in expected
        assert ("d.csv", False) in expected or top != tmp_path


@pytest.mark.unit
def test_list_sources_refuses_duplicate_ids_and_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="no such folder"):
        ArgoverseAdapter(_options(tmp_path / "absent")).list_sources()
    write_csv(tmp_path / "train" / "data" / "1.csv", sequence_rows(num_steps=2))
    write_csv(tmp_path / "val" / "data" / "1.csv", sequence_rows(num_steps=2))
    with pytest.raises(ConfigError, match="one split"):
        ArgoverseAdapter(_options(tmp_path)).list_sources()


@pytest.mark.unit
def test_scene_fields(tmp_path: Path) -> None:
    scene = _load(tmp_path, "42.csv", sequence_rows(gaps={"other0": [5, 6]}))
    assert scene.dataset is DatasetName.ARGOVERSE
    assert (scene.scene_id, scene.city, scene.split, scene.source_file) == ("42", "PIT", "train", "train/data/42.csv")
    assert scene.num_steps == 50 and scene.t_obs == 20 and scene.t_fut == 30
    assert scene.has_future and scene.lane_graph is None
    assert scene.track_a.dataset_type == "AGENT" and scene.track_b.dataset_type == "AV"
    assert scene.sample_id == "argoverse/42/agent/av"
    assert all(t.object_type is ObjectType.VEHICLE and t.box_length_width_m is None for t in scene.tracks)
    assert [t.dataset_type for t in scene.tracks] == ["AGENT", "AV", "OTHERS", "OTHERS"]
    other0 = scene.tracks[2]
    assert not other0.valid[[5, 6]].any() and other0.valid.sum() == 48
    np.testing.assert_array_equal(other0.xy[[5, 6]], 0.0)


@pytest.mark.unit
def test_test_split_pads_an_observed_only_file(tmp_path: Path) -> None:
    scene = _load(tmp_path, "3.csv", sequence_rows(num_steps=20), split="test")
    assert not scene.has_future and scene.num_steps == 50
    assert all(t.valid[:20].all() and not t.valid[20:].any() for t in scene.tracks)
    assert np.all(np.diff(scene.timestamps_s) > 0)
    np.testing.assert_allclose(np.diff(scene.timestamps_s)[20:], 0.1, atol=1e-6)
    full = _load(tmp_path, "4.csv", sequence_rows(num_steps=50), split="test")
    assert not full.has_future and full.num_steps == 50


def _drop(track: str, steps: list[int]) -> Callable[[Rows], Rows]:
    bad = {round(315971499.0250085 + 0.1 * k, 7) for k in steps}
    return lambda rows: [r for r in rows if not (r[1] == track and float(r[0]) in bad)]


SCENE_ERRORS: list[tuple[str, int, str, dict[str, object], Callable[[Rows], Rows] | None, type[Exception], str]] = [
    ("too-many-timestamps", 51, "train", {}, None, RawDataError, "more than the 50"),
    ("missing-future-train", 49, "train", {}, None, SceneError, "the future is missing"),
    ("missing-future-val", 20, "val", {}, None, SceneError, "the future is missing"),
    ("too-few-observed-test", 10, "test", {}, None, SceneError, "fewer than the 20 observed"),
    (
        "agent-absent-at-current-step",
        50,
        "train",
        {},
        _drop("agent", [19]),
        SceneError,
        "A (AGENT track agent) is not observed at the current step 19",
    ),
    ("av-absent-at-current-step", 50, "train", {}, _drop("av", [19]), SceneError, "B (AV track av) is not observed"),
    (
        "av-single-point",
        50,
        "train",
        {},
        _drop("av", list(range(19))),
        SceneError,
        "has 1 observed point(s), fewer than the 2 needed",
    ),
    (
        "agent-below-min-history",
        50,
        "train",
        {"min_history_points": 5},
        _drop("agent", list(range(16))),
        SceneError,
        "has 4 observed point(s), fewer than the 5 needed",
    ),
]


@pytest.mark.unit
@pytest.mark.parametrize(
    ("num_steps", "split", "extra", "edit", "error", "words"),
    [c[1:] for c in SCENE_ERRORS],
    ids=[c[0] for c in SCENE_ERRORS],
)
def test_scene_errors(
    tmp_path: Path,
    num_steps: int,
    split: str,
    extra: dict[str, object],
    edit: Callable[[Rows], Rows] | None,
    error: type[Exception],
    words: str,
) -> None:
    rows = sequence_rows(num_steps=num_steps)
    with pytest.raises(error) as info:
        _load(tmp_path, "9.csv", edit(rows) if edit else rows, split=split, **extra)
    assert "9.csv" in str(info.value) and words in str(info.value)


@pytest.mark.unit
def test_history_of_exactly_min_points_is_accepted(tmp_path: Path) -> None:
    scene = _load(tmp_path, "5.csv", _drop("av", list(range(18)))(sequence_rows()))
    assert scene.track_b.valid[:20].sum() == 2


@pytest.mark.unit
def test_city_map_is_parsed_once_and_shared(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    map_dir = tmp_path / "maps"
    write_fork_map(map_dir, "PIT", "10314")
    calls: list[Path] = []
    real = adapter_module.load_vector_map

    def counting(path: Path) -> ParsedMap:
        calls.append(path)
        return real(path)

    monkeypatch.setattr(adapter_module, "load_vector_map", counting)
    for name in ["1.csv", "2.csv"]:
        write_csv(tmp_path / "train" / "data" / name, sequence_rows())
    adapter = ArgoverseAdapter(_options(tmp_path, map_dir=map_dir, use_map=True))
    scenes = [adapter.load_scene(s) for s in adapter.list_sources()]
    assert len(calls) == 1
    graph = scenes[0].lane_graph
    assert graph is not None and scenes[1].lane_graph is graph
    assert graph.successors(100) == (101, 102)


@pytest.mark.unit
def test_missing_city_map_error_is_clear_and_cached(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_fork_map(tmp_path / "maps", "PIT", "10314")
    rows = [[*r[:5], "MIA"] for r in sequence_rows()]
    for name in ["1.csv", "2.csv"]:
        write_csv(tmp_path / "train" / "data" / name, rows)
    calls: list[str] = []
    real = adapter_module.find_city_map

    def counting(map_dir: Path, city: str, known: Mapping[str, str]) -> Path:
        calls.append(city)
        return real(map_dir, city, known)

    monkeypatch.setattr(adapter_module, "find_city_map", counting)
    adapter = ArgoverseAdapter(_options(tmp_path, map_dir=tmp_path / "maps", use_map=True))
    for source in adapter.list_sources():
        with pytest.raises(MissingMapError) as info:
            adapter.load_scene(source)
        assert "pruned_argoverse_MIA_10316_vector_map.xml" in str(info.value) and "--no-map" in str(info.value)
    assert calls == ["MIA"]


@pytest.mark.unit
def test_corrupt_map_is_map_format_error(tmp_path: Path) -> None:
    map_dir = tmp_path / "maps"
    map_dir.mkdir()
    (map_dir / "pruned_argoverse_PIT_10314_vector_map.xml").write_text("<ArgoverseVectorMap><node id='1'")
    write_csv(tmp_path / "train" / "data" / "1.csv", sequence_rows())
    adapter = ArgoverseAdapter(_options(tmp_path, map_dir=map_dir, use_map=True))
    with pytest.raises(MapFormatError, match="truncated"):
        adapter.load_scene(adapter.list_sources()[0])


@pytest.mark.integration
def test_all_real_csvs_load_with_masks_matching_the_file(shared_data: Path) -> None:
    raw_dir = shared_data / "argoverse1" / "forecasting_sample"
    adapter = ArgoverseAdapter(_options(raw_dir, use_map=False))
    sources = adapter.list_sources()
    assert len(sources) == 69
    interior_gaps = 0
    for source in sources:
        scene = adapter.load_scene(source)
        assert scene.num_steps == 50 and scene.lane_graph is None and scene.city in ("PIT", "MIA")
        assert scene.track_a.dataset_type == "AGENT" and scene.track_b.dataset_type == "AV"
        assert scene.track_a.valid[19] and scene.track_b.valid[19]
        frame = pd.read_csv(source.path, dtype=str)  # exact text; float() is the correctly rounded value
        grid = np.sort(frame["TIMESTAMP"].map(float).unique())
        np.testing.assert_array_equal(scene.timestamps_s, grid)
        by_id = {t.track_id: t for t in scene.tracks}
        assert set(by_id) == set(frame["TRACK_ID"])
        for track_id, rows in frame.groupby("TRACK_ID"):
            track = by_id[str(track_id)]
            steps = np.searchsorted(grid, rows["TIMESTAMP"].map(float).to_numpy())
            expected_valid = np.zeros(50, dtype=bool)
            expected_valid[steps] = True
            np.testing.assert_array_equal(track.valid, expected_valid, err_msg=f"{source.relative} {track_id}")
            np.testing.assert_array_equal(track.xy[steps, 0], rows["X"].map(float).to_numpy())
            np.testing.assert_array_equal(track.xy[steps, 1], rows["Y"].map(float).to_numpy())
            np.testing.assert_array_equal(track.xy[~expected_valid], 0.0)
            assert track.dataset_type == rows["OBJECT_TYPE"].iloc[0]
            observed = np.flatnonzero(track.valid)
            interior_gaps += int(observed[-1] - observed[0] + 1 != observed.size)
    assert interior_gaps > 0  # the sample has tracks with holes: they must stay holes
