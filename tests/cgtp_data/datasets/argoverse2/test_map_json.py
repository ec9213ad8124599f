"""Argoverse 2 map archives to lane graphs: the devkit's dummy map, the four real maps, bad files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cgtp_data.datasets.argoverse2.map_json import (
    CENTERLINE_FALLBACK_POINTS,
    available_backends,
    parse_map_json,
    read_map_json,
    turn_directions,
    turn_heading_change_rad,
)
from cgtp_data.errors import MapFormatError, MissingMapError
from cgtp_data.maps.lane_graph import TurnDirection
from tests.cgtp_data.datasets.argoverse2.conftest import SCENARIOS, dummy_map_path, map_path

BACKENDS = available_backends()


def _lane(lane_id: int, xy: list[tuple[float, float]], **fields: object) -> dict[str, object]:
    lane: dict[str, object] = {
        "id": lane_id,
        "centerline": [{"x": x, "y": y, "z": 0.0} for x, y in xy],
        "is_intersection": False,
        "lane_type": "VEHICLE",
        "left_neighbor_id": None,
        "right_neighbor_id": None,
        "predecessors": [],
        "successors": [],
    }
    lane.update(fields)
    return lane


def _archive(*lanes: dict[str, object]) -> bytes:
    doc = {
        "drivable_areas": {},
        "pedestrian_crossings": {},
        "lane_segments": {str(k): ln for k, ln in enumerate(lanes)},
    }
    return json.dumps(doc).encode()


@pytest.mark.unit
@pytest.mark.parametrize("backend", BACKENDS)
def test_dummy_map_has_three_lanes_with_links_and_centerlines_from_boundaries(av2_dir: Path, backend: str) -> None:
    graph = read_map_json(dummy_map_path(av2_dir), backend=backend)
    assert graph.lane_ids == [93269421, 93269500, 93269520]
    first = graph.lane(93269421)
    # No centerline in this archive: the midline of the two boundaries, resampled like the devkit.
    assert first.centerline.shape == (CENTERLINE_FALLBACK_POINTS, 2)
    np.testing.assert_allclose(first.centerline[0], [(873.97 + 874.01) / 2, (-101.75 - 105.15) / 2])
    np.testing.assert_allclose(first.centerline[-1], [(890.29 + 890.58) / 2, (-100.56 - 104.26) / 2])
    assert first.successors == (93269500,)
    assert first.right_neighbor == 93269520 and first.left_neighbor is None
    assert graph.lane(93269520).left_neighbor == 93269421
    assert graph.lane(93269500).is_intersection and not first.is_intersection
    # Successors outside the archive are dangling and dropped by the graph.
    assert graph.lane(93269520).successors == (93269526,)
    assert graph.successors(93269520) == ()
    assert graph.successors(93269421) == (93269500,)
    assert all(ln.turn_direction is TurnDirection.NONE and not ln.has_traffic_control for ln in graph.lanes())


@pytest.mark.unit
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_every_backend_gives_the_same_graph(av2_dir: Path, scenario_id: str) -> None:
    raw = map_path(av2_dir, scenario_id).read_bytes()
    graphs = [parse_map_json(raw, scenario_id, backend) for backend in BACKENDS]
    ref = graphs[-1]  # the standard library json, always available
    for graph in graphs[:-1]:
        assert graph.lane_ids == ref.lane_ids
        for lane in ref.lanes():
            other = graph.lane(lane.lane_id)
            np.testing.assert_array_equal(other.centerline, lane.centerline)
            assert (other.successors, other.predecessors) == (lane.successors, lane.predecessors)
            assert (other.left_neighbor, other.right_neighbor) == (lane.left_neighbor, lane.right_neighbor)
            assert (other.is_intersection, other.turn_direction) == (lane.is_intersection, lane.turn_direction)


@pytest.mark.unit
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_real_map_matches_the_raw_json(av2_dir: Path, scenario_id: str) -> None:
    path = map_path(av2_dir, scenario_id)
    doc = json.loads(path.read_text())["lane_segments"]
    graph = read_map_json(path)
    assert graph.map_id == str(path)
    assert len(graph) == len(doc) > 10
    for key, raw in doc.items():
        lane = graph.lane(int(key))
        np.testing.assert_array_equal(lane.centerline, [[p["x"], p["y"]] for p in raw["centerline"]])
        assert lane.successors == tuple(raw["successors"])
        assert lane.predecessors == tuple(raw["predecessors"])
        assert lane.left_neighbor == raw["left_neighbor_id"] and lane.right_neighbor == raw["right_neighbor_id"]
        assert lane.is_intersection == raw["is_intersection"]
    # Successor links: each one exists in the map, or is dangling and dropped by LaneGraph.successors.
    linked = 0
    for lane in graph.lanes():
        kept = graph.successors(lane.lane_id)
        assert kept == tuple(s for s in lane.successors if s in graph)
        for succ in kept:
            linked += 1
            # A successor starts where its predecessor ends (Argoverse 2 centerlines join exactly).
            gap = float(np.hypot(*(graph.lane(succ).centerline[0] - lane.centerline[-1])))
            assert gap < 0.5, f"lane {lane.lane_id} -> {succ}: gap {gap:.2f} m"
            assert lane.lane_id in graph.lane(succ).predecessors
    assert linked > 0.5 * len(graph)
    # Turns exist only inside intersections, and every real map here has some.
    turns = [ln for ln in graph.lanes() if ln.turn_direction is not TurnDirection.NONE]
    assert turns and all(ln.is_intersection for ln in turns)


def _arc(radius: float, start_deg: float, sweep_deg: float, n: int = 10) -> list[tuple[float, float]]:
    angles = np.radians(start_deg + np.linspace(0.0, sweep_deg, n))
    return [(radius * math.cos(a), radius * math.sin(a)) for a in angles]


def _chord_sweep_deg(sweep_deg: float, n: int) -> float:
    """Heading change between the first and last chords of an n-point arc: (n - 2) / (n - 1) of it."""
    return sweep_deg * (n - 2) / (n - 1)


@pytest.mark.unit
@pytest.mark.parametrize(
    ("xy", "expected_deg"),
    [
        ([(0.0, 0.0), (5.0, 0.0), (10.0, 0.0)], 0.0),
        (_arc(10.0, -90.0, 90.0), _chord_sweep_deg(90.0, 10)),  # counter-clockwise: a left turn
        (_arc(10.0, 90.0, -90.0), _chord_sweep_deg(-90.0, 10)),  # clockwise: a right turn
        (_arc(5.0, -90.0, 180.0, n=20), _chord_sweep_deg(180.0, 20)),  # U-turn: summed changes, not end - start
        (_arc(5.0, -90.0, 270.0, n=28), _chord_sweep_deg(270.0, 28)),  # beyond pi still counts as left
        ([(0.0, 0.0), (5.0, 0.0), (5.0, 0.0), (5.0, 5.0)], 90.0),  # a repeated point is skipped
    ],
    ids=["straight", "left", "right", "u-turn", "loop", "repeated-point"],
)
def test_turn_heading_change_of_known_polylines(xy: list[tuple[float, float]], expected_deg: float) -> None:
    change = turn_heading_change_rad(np.asarray(xy, dtype=np.float64), np.array([len(xy)]))
    assert math.degrees(float(change[0])) == pytest.approx(expected_deg, abs=1e-6)


@pytest.mark.unit
def test_turn_heading_change_keeps_lanes_apart() -> None:
    # Two straight lanes at right angles: the corner between them belongs to no lane.
    points = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 5.0], [10.0, 10.0]])
    np.testing.assert_allclose(turn_heading_change_rad(points, np.array([3, 3])), [0.0, 0.0], atol=1e-12)


@pytest.mark.unit
@pytest.mark.parametrize("backend", BACKENDS)
def test_turn_direction_needs_an_intersection_and_a_real_turn(backend: str) -> None:
    raw = _archive(
        _lane(1, _arc(10.0, -90.0, 90.0), is_intersection=True),
        _lane(2, _arc(10.0, 90.0, -90.0), is_intersection=True),
        _lane(3, _arc(10.0, -90.0, 90.0), is_intersection=False),  # a bend, not a turn
        _lane(4, _arc(100.0, -90.0, 10.0), is_intersection=True),  # a slight curve across a junction
    )
    graph = parse_map_json(raw, "synthetic.json", backend)
    got = [graph.lane(i).turn_direction for i in (1, 2, 3, 4)]
    assert got == [TurnDirection.LEFT, TurnDirection.RIGHT, TurnDirection.NONE, TurnDirection.NONE]
    assert turn_directions(np.array([0.6, -0.6]), np.array([True, True])) == [
        TurnDirection.LEFT,
        TurnDirection.RIGHT,
    ]


_GOOD = _lane(7, [(0.0, 0.0), (1.0, 0.0)])


@pytest.mark.unit
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "raw",
    [
        b"{not json",
        b"[]",
        json.dumps({"drivable_areas": {}}).encode(),
        _archive({k: v for k, v in _GOOD.items() if k != "id"}),
        _archive({k: v for k, v in _GOOD.items() if k != "successors"}),
        _archive({k: v for k, v in _GOOD.items() if k != "centerline"}),
        _archive({**_GOOD, "id": "seven"}),
        _archive({**_GOOD, "is_intersection": "yes"}),
        _archive({**_GOOD, "successors": [1.5]}),
        _archive({**_GOOD, "centerline": [{"x": 0.0, "y": 0.0}]}),
        _archive({**_GOOD, "centerline": [{"x": 0.0, "y": 0.0}, {"x": 1.0}]}),
        _archive({**_GOOD, "centerline": [{"x": 0.0, "y": 0.0}, {"x": "a", "y": 1.0}]}),
        _archive({**_GOOD, "centerline": [{"x": 0.0, "y": 0.0}, {"x": None, "y": 1.0}]}),
    ],
    ids=[
        "not-json",
        "not-an-object",
        "no-lane-segments",
        "lane-without-id",
        "lane-without-successors",
        "no-centerline-nor-boundaries",
        "string-id",
        "string-flag",
        "float-successor",
        "one-point-centerline",
        "point-without-y",
        "string-coordinate",
        "null-coordinate",
    ],
)
def test_malformed_archive_is_a_map_format_error_naming_the_file(raw: bytes, backend: str) -> None:
    with pytest.raises(MapFormatError, match="bad_map.json"):
        parse_map_json(raw, "/some/where/bad_map.json", backend)


@pytest.mark.unit
def test_missing_archive_is_a_missing_map_error(tmp_path: Path) -> None:
    path = tmp_path / "log_map_archive_nothing.json"
    with pytest.raises(MissingMapError, match="log_map_archive_nothing.json"):
        read_map_json(path)
    with pytest.raises(FileNotFoundError):  # MissingMapError is also the built-in
        read_map_json(path)


@pytest.mark.unit
def test_unknown_backend_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown JSON backend"):
        parse_map_json(_archive(_GOOD), "x.json", "simdjson")


@pytest.mark.unit
@pytest.mark.parametrize("backend", BACKENDS)
def test_lanes_with_and_without_centerlines_keep_their_own_points(backend: str) -> None:
    """A centerline lane, a boundary-only lane, then a centerline lane: each gets its own points, in place."""

    def lane(lane_id: int, **geometry: object) -> dict[str, object]:
        return {"id": lane_id, "is_intersection": False, "successors": [], "predecessors": [],
                "left_neighbor_id": None, "right_neighbor_id": None, **geometry}

    def pts(*xy: tuple[float, float]) -> list[dict[str, float]]:
        return [{"x": x, "y": y, "z": 7.0} for x, y in xy]

    raw = _archive(
        lane(30, centerline=pts((0.0, 1.0), (2.0, 3.0), (4.0, 5.5))),
        lane(10, left_lane_boundary=pts((0.0, 10.0), (9.0, 10.0)), right_lane_boundary=pts((0.0, 14.0), (9.0, 14.0))),
        lane(20, centerline=pts((-1.0, -2.0), (-3.0, -4.5))),
    )
    graph = parse_map_json(raw, "mixed", backend)
    np.testing.assert_array_equal(graph.lane(30).centerline, [[0.0, 1.0], [2.0, 3.0], [4.0, 5.5]])
    np.testing.assert_array_equal(graph.lane(20).centerline, [[-1.0, -2.0], [-3.0, -4.5]])
    rebuilt = graph.lane(10).centerline
    assert rebuilt.shape == (CENTERLINE_FALLBACK_POINTS, 2)
    np.testing.assert_allclose(rebuilt[:, 1], 12.0)
    np.testing.assert_allclose(rebuilt[[0, -1], 0], [0.0, 9.0])


@pytest.mark.unit
def test_a_folder_in_place_of_the_archive_is_a_missing_map(tmp_path: Path) -> None:
    folder = tmp_path / "log_map_archive_x.json"
    folder.mkdir()
    with pytest.raises(MissingMapError, match="log_map_archive_x.json: cannot read"):
        read_map_json(folder)
