"""``LaneGraph.from_columns`` builds the same graph as ``LaneGraph(segments)``, lazily, and refuses bad columns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgtp_data.errors import MapFormatError
from cgtp_data.maps.lane_graph import LaneColumns, LaneGraph, LaneSegment, TurnDirection
from tests.builders import arc, polyline

pytestmark = pytest.mark.unit


def _segments() -> list[LaneSegment]:
    """An asymmetric map in file order that is not id order: a curve, a fork, a dangling link, mixed flags."""
    return [
        LaneSegment(42, arc((30.0, 20.0), 20.0, -math.pi / 2, 0.0, 12), successors=(7, 999), predecessors=(3,),
                    left_neighbor=5, is_intersection=True, turn_direction=TurnDirection.LEFT),
        LaneSegment(3, polyline((-40.0, 0.0), (30.0, 0.0), 15), successors=(42, 11), right_neighbor=11,
                    has_traffic_control=True),
        LaneSegment(11, polyline((30.0, 0.0), (95.0, -3.0), 4), predecessors=(3,)),
        LaneSegment(7, polyline((50.0, 20.0), (50.0, 120.0), 2), predecessors=(42,),
                    turn_direction=TurnDirection.RIGHT),
        LaneSegment(5, polyline((0.0, 3.5), (30.0, 3.5), 3)),
    ]


def _columns(segments: list[LaneSegment]) -> LaneColumns:
    return LaneColumns.of_segments(segments)


def test_same_graph_as_from_segments() -> None:
    segments = _segments()
    ref = LaneGraph(segments, "m", unindexed_lane_ids=[5])
    got = LaneGraph.from_columns(_columns(segments), "m", unindexed_lane_ids=[5])
    assert got.lane_ids == ref.lane_ids == [3, 5, 7, 11, 42]
    assert len(got) == 5 and 42 in got and 999 not in got
    for lane_id in ref.lane_ids:
        a, b = ref.lane(lane_id), got.lane(lane_id)
        np.testing.assert_array_equal(b.centerline, a.centerline)
        assert (b.lane_id, b.successors, b.predecessors, b.left_neighbor, b.right_neighbor, b.is_intersection,
                b.has_traffic_control, b.turn_direction) == (
            a.lane_id, a.successors, a.predecessors, a.left_neighbor, a.right_neighbor, a.is_intersection,
            a.has_traffic_control, a.turn_direction)
        assert got.lane_length_m(lane_id) == ref.lane_length_m(lane_id)
        np.testing.assert_array_equal(got.arc_lengths_m(lane_id), ref.arc_lengths_m(lane_id))
        assert got.successors(lane_id) == ref.successors(lane_id)
    assert got.successors(42) == (7,)  # the dangling 999 is dropped
    ids = np.array([42, 3, 7, 11])
    for x, y in zip(got.flags(ids), ref.flags(ids), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(got.flags(ids)[1], [1, 0, -1, 0])
    for xy in ([31.0, 1.0], [49.0, 19.0], [10.0, 3.0], [60.0, -2.0]):
        for x, y in zip(got.lanes_near_arrays(np.array(xy), 6.0), ref.lanes_near_arrays(np.array(xy), 6.0),
                        strict=True):
            np.testing.assert_array_equal(x, y)
    assert 5 not in got.lanes_near_arrays(np.array([10.0, 3.5]), 2.0)[0]  # unindexed
    points, arc_m, entry = got.gather_centerlines([42, 3, 42])
    np.testing.assert_array_equal(points, np.concatenate([ref.lane(42).centerline, ref.lane(3).centerline,
                                                          ref.lane(42).centerline]))
    np.testing.assert_array_equal(arc_m[entry == 1], ref.arc_lengths_m(3))
    assert got.lane(42) is got.lane(42)  # built once, then kept


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s[:2] + [LaneSegment(3, polyline((0.0, 9.0), (5.0, 9.0)))], "duplicate lane id 3"),
        (lambda s: s + [LaneSegment(8, np.array([[1.0, 1.0]]))], "lane 8 has a degenerate centerline"),
        (lambda s: s + [LaneSegment(9, np.array([[1.0, 1.0], [np.nan, 2.0]]))], "lane 9 has a degenerate"),
    ],
    ids=["duplicate", "one-point", "nan"],
)
def test_bad_lanes_same_error_as_from_segments(edit, message: str) -> None:  # type: ignore[no-untyped-def]
    segments = edit(_segments())
    with pytest.raises(MapFormatError, match=message):
        LaneGraph(segments, "m")
    with pytest.raises(MapFormatError, match=message):
        LaneGraph.from_columns(_columns(segments), "m")


def test_inconsistent_columns_refused() -> None:
    cols = _columns(_segments())
    with pytest.raises(MapFormatError, match="inconsistent lengths"):
        LaneGraph.from_columns(LaneColumns(**{**cols.__dict__, "successors": cols.successors[:-1]}), "m")
    with pytest.raises(MapFormatError, match="inconsistent lengths"):
        LaneGraph.from_columns(LaneColumns(**{**cols.__dict__, "points": cols.points[:-1]}), "m")


def test_empty_map() -> None:
    graph = LaneGraph.from_columns(LaneColumns([], np.zeros((0, 2)), np.zeros(0, dtype=np.int64),
                                               [], [], [], [], [], [], []))
    assert len(graph) == 0 and graph.lane_ids == []
    assert graph.lanes_near_arrays(np.zeros(2), 10.0)[0].size == 0
