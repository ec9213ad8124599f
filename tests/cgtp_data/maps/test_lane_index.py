"""The two spatial indexes of ``LaneGraph`` (a scan of segment boxes for small maps, a grid for large ones)
answer every query alike, and each finds exactly the lanes within the radius."""

from __future__ import annotations

import math

import numpy as np
import pytest

import cgtp_data.maps.lane_graph as lane_graph
from cgtp_data.maps.lane_graph import LaneGraph, LaneSegment
from tests.builders import arc, polyline

pytestmark = pytest.mark.unit


def _segments() -> list[LaneSegment]:
    """Curves, a diagonal spanning many grid cells, a lane far away, a short one: ids out of order."""
    return [
        LaneSegment(17, arc((0.0, 0.0), 40.0, 0.0, math.pi, 30)),
        LaneSegment(4, polyline((-60.0, -60.0), (90.0, 85.0), 9)),
        LaneSegment(23, polyline((500.0, 500.0), (540.0, 500.0), 5)),
        LaneSegment(8, polyline((10.0, -5.0), (12.0, -5.0), 2)),
        LaneSegment(2, arc((20.0, 10.0), 7.0, -math.pi / 2, math.pi / 3, 12)),
    ]


def _graph(monkeypatch: pytest.MonkeyPatch, scan: bool, unindexed: tuple[int, ...] = ()) -> LaneGraph:
    monkeypatch.setattr(lane_graph, "SCAN_MAX_SEGMENTS", 10**9 if scan else 0)
    graph = LaneGraph(_segments(), "m", unindexed_lane_ids=unindexed)
    assert (graph._scan_box is not None) == scan
    return graph


def _brute_force(segments: list[LaneSegment], xy: np.ndarray, radius: float, skip: tuple[int, ...]) -> set[int]:
    """Lanes with a centerline point-to-segment distance within ``radius``, by a loop over every segment."""
    near = set()
    for seg in segments:
        if seg.lane_id in skip:
            continue
        for a, b in zip(seg.centerline[:-1], seg.centerline[1:], strict=True):
            ab = b - a
            t = min(max(float(np.dot(xy - a, ab) / max(float(np.dot(ab, ab)), 1e-12)), 0.0), 1.0)
            if float(np.hypot(*(a + t * ab - xy))) <= radius:
                near.add(seg.lane_id)
    return near


@pytest.mark.parametrize("unindexed", [(), (4, 2)], ids=["all-indexed", "two-unindexed"])
def test_scan_and_grid_agree_and_find_exactly_the_lanes_within_the_radius(
    monkeypatch: pytest.MonkeyPatch, unindexed: tuple[int, ...]
) -> None:
    scan, grid = _graph(monkeypatch, True, unindexed), _graph(monkeypatch, False, unindexed)
    rng = np.random.default_rng(3)
    queries = [*rng.uniform(-80.0, 100.0, size=(300, 2)), np.array([520.0, 503.0]), np.array([11.0, -5.0])]
    found_any = 0
    for xy in queries:
        for radius in (0.5, 3.0, 12.0, 60.0):
            a, b = scan.lanes_near_arrays(xy, radius), grid.lanes_near_arrays(xy, radius)
            order_a, order_b = np.argsort(a[0]), np.argsort(b[0])
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x[order_a], y[order_b])
            assert set(a[0].tolist()) == _brute_force(_segments(), xy, radius, unindexed)
            found_any += len(a[0])
    assert found_any > 300  # the queries do hit lanes


def test_scan_box_edges(monkeypatch: pytest.MonkeyPatch) -> None:
    """A lane exactly at the radius is found; just beyond it, not; an unindexed lane never."""
    graph = _graph(monkeypatch, True, unindexed=(23,))
    ids, dist, arc_m, _ = graph.lanes_near_arrays(np.array([11.0, -2.0]), 3.0)
    assert 8 in ids.tolist()
    k = ids.tolist().index(8)
    assert dist[k] == pytest.approx(3.0) and arc_m[k] == pytest.approx(1.0)
    assert 8 not in graph.lanes_near_arrays(np.array([11.0, -2.0]), 2.999)[0].tolist()
    assert graph.lanes_near_arrays(np.array([520.0, 500.0]), 5.0)[0].size == 0
