"""The parsed-map cache: round trip, reuse, content keys, corrupt entries, atomic writes, switches."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from cgtp_data.datasets.argoverse.map_xml import load_vector_map, read_vector_map
from cgtp_data.maps import cache
from cgtp_data.maps.cache import ParsedMap, cached_parse
from cgtp_data.maps.lane_graph import LaneGraph
from tests.cgtp_data.datasets.argoverse.av1_files import FORK_LANES, FORK_NODES, vector_map_xml, write_fork_map


def _same_graph(a: LaneGraph, b: LaneGraph) -> None:
    assert a.lane_ids == b.lane_ids and a.map_id == b.map_id
    for lane_id in a.lane_ids:
        x, y = a.lane(lane_id), b.lane(lane_id)
        np.testing.assert_array_equal(x.centerline, y.centerline)
        assert (x.successors, x.predecessors, x.left_neighbor, x.right_neighbor) == (
            y.successors, y.predecessors, y.left_neighbor, y.right_neighbor)
        assert (x.is_intersection, x.has_traffic_control, x.turn_direction) == (
            y.is_intersection, y.has_traffic_control, y.turn_direction)
    for point in ([5.0, 0.5], [20.0, 1.0], [29.0, -4.0]):
        near_a = [(c.lane_id, c.distance_m, c.arc_length_m) for c in a.lanes_near(np.array(point), 6.0)]
        near_b = [(c.lane_id, c.distance_m, c.arc_length_m) for c in b.lanes_near(np.array(point), 6.0)]
        assert near_a == near_b


class Counting:
    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, path: Path) -> ParsedMap:
        self.calls += 1
        return read_vector_map(path)


def _map_with_a_skipped_lane(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "pruned_argoverse_PIT_10314_vector_map.xml"
    path.write_text(vector_map_xml([*FORK_LANES, {"lane_id": 5, "refs": [1]}], FORK_NODES))
    return path


@pytest.mark.unit
def test_second_load_comes_from_the_cache_and_equals_the_parse(tmp_path: Path) -> None:
    path = _map_with_a_skipped_lane(tmp_path / "maps")
    parse = Counting()
    first = cached_parse(path, parse, "t", 1, tmp_path / "cache")
    second = cached_parse(path, parse, "t", 1, tmp_path / "cache")
    assert parse.calls == 1
    _same_graph(first.graph, second.graph)
    assert second.notes == first.notes and "lane 5 has 1 <nd> node(s)" in second.notes[0]
    assert len(list((tmp_path / "cache").glob("t-v1-*.npz"))) == 1
    assert not list((tmp_path / "cache").glob("*.tmp"))


@pytest.mark.unit
def test_the_key_is_the_content_and_the_parser_version(tmp_path: Path) -> None:
    path = write_fork_map(tmp_path / "maps")
    parse = Counting()
    cached_parse(path, parse, "t", 1, tmp_path / "cache")
    path.write_text(path.read_text().replace('x="30.0" y="5.0"', 'x="31.0" y="5.0"'))  # same size class, new bytes
    edited = cached_parse(path, parse, "t", 1, tmp_path / "cache")
    assert parse.calls == 2 and edited.graph.lane(101).centerline[-1, 0] == 31.0
    cached_parse(path, parse, "t", 2, tmp_path / "cache")  # a new parser version: parsed again
    assert parse.calls == 3
    # The same bytes under another path: the entry is shared, the graph is named after the path asked for.
    copy = tmp_path / "elsewhere.xml"
    copy.write_bytes(path.read_bytes())
    assert cached_parse(copy, parse, "t", 2, tmp_path / "cache").graph.map_id == str(copy) and parse.calls == 3


@pytest.mark.unit
@pytest.mark.parametrize("damage", ["truncate", "flip", "empty", "garbage", "format"])
def test_a_corrupt_entry_is_reported_parsed_again_and_rewritten(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, damage: str
) -> None:
    path = write_fork_map(tmp_path / "maps")
    parse = Counting()
    reference = cached_parse(path, parse, "t", 1, tmp_path / "cache")
    (entry,) = (tmp_path / "cache").glob("*.npz")
    data = entry.read_bytes()
    if damage == "truncate":
        entry.write_bytes(data[: len(data) // 2])
    elif damage == "flip":  # a byte inside the points array: the zip member's CRC no longer matches
        with np.load(entry) as npz:
            assert "points" in npz.files
        name = next(i for i in range(len(data)) if data.startswith(b"points.npy", i) and data[i - 4 : i] != b"num_")
        offset = name + 200
        entry.write_bytes(data[:offset] + bytes([data[offset] ^ 0xFF]) + data[offset + 1 :])
    elif damage == "empty":
        entry.write_bytes(b"")
    elif damage == "garbage":
        entry.write_bytes(b"not a zip file at all" * 10)
    else:
        arrays = cache.graph_to_arrays(reference)
        arrays["format"] = np.array([999])
        with open(entry, "wb") as handle:
            np.savez(handle, **arrays)
    with caplog.at_level(logging.WARNING):
        again = cached_parse(path, parse, "t", 1, tmp_path / "cache")
    assert parse.calls == 2
    _same_graph(again.graph, reference.graph)
    assert any(str(entry) in r.getMessage() and "unusable map cache entry" in r.getMessage() for r in caplog.records)
    caplog.clear()
    cached_parse(path, parse, "t", 1, tmp_path / "cache")  # rewritten: loads cleanly now
    assert parse.calls == 2 and not caplog.records


@pytest.mark.unit
def test_an_unwritable_cache_folder_and_the_off_switch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       caplog: pytest.LogCaptureFixture) -> None:
    path = write_fork_map(tmp_path / "maps")
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would be")
    parse = Counting()
    with caplog.at_level(logging.WARNING):
        graph = cached_parse(path, parse, "t", 1, blocker / "cache").graph
    assert graph.lane_ids == [100, 101, 102, 103]
    assert any("cannot write the map cache" in r.getMessage() for r in caplog.records)
    monkeypatch.setenv("CGTP_MAP_CACHE", "0")
    cached_parse(path, parse, "t", 1, tmp_path / "off")
    cached_parse(path, parse, "t", 1, tmp_path / "off")
    assert parse.calls == 3 and not (tmp_path / "off").exists()


@pytest.mark.unit
def test_load_vector_map_uses_the_folder_named_by_the_environment(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CGTP_MAP_CACHE", str(tmp_path / "named"))
    path = write_fork_map(tmp_path / "maps")
    first = load_vector_map(path)
    assert len(list((tmp_path / "named").glob("argoverse1-xml-v1-*.npz"))) == 1
    _same_graph(load_vector_map(path).graph, first.graph)
    monkeypatch.delenv("CGTP_MAP_CACHE")
    monkeypatch.setenv("CGTP_CACHE_DIR", str(tmp_path / "root"))
    load_vector_map(path)
    assert len(list((tmp_path / "root" / "maps").glob("*.npz"))) == 1
