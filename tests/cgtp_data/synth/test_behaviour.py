"""The simulated traffic: vehicles keep to lanes, boxes never overlap, and the interaction happens."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from cgtp_data.synth.generator import SceneOutput
from cgtp_data.synth.road_network import LaneKind, SynthMap
from cgtp_data.synth.scenarios import InteractionKind

Cases = dict[tuple[InteractionKind, bool], list[SceneOutput]]
CASE_IDS = ["cut-in", "cut-in@junction", "yield", "yield@junction", "merge", "merge@junction", "left-turn@junction"]
CASES = [(InteractionKind.CUT_IN, False), (InteractionKind.CUT_IN, True), (InteractionKind.YIELD, False),
         (InteractionKind.YIELD, True), (InteractionKind.MERGE, False), (InteractionKind.MERGE, True),
         (InteractionKind.LEFT_TURN, True)]


def _nearest_lane_distance(smap: SynthMap, xy: np.ndarray) -> float:
    near = smap.graph.lanes_near(xy, 4.0)
    return near[0].distance_m if near else math.inf


@pytest.mark.unit
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_every_case_generates(scenes_by_case: Cases, case: tuple[InteractionKind, bool]) -> None:
    scenes = scenes_by_case[case]
    assert len(scenes) == 3
    for sc in scenes:
        assert sc.row["interaction"] == case[0].value and sc.row["is_junction"] == case[1]


@pytest.mark.unit
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_vehicles_stay_on_lanes(scenes_by_case: Cases, small_map: SynthMap, case: tuple[InteractionKind, bool]) -> None:
    for sc in scenes_by_case[case]:
        res = sc.result
        for i in range(res.xy.shape[0]):
            lc = int(res.lc_start_step[i])
            for t in range(0, res.xy.shape[1], 3):
                d = _nearest_lane_distance(small_map, res.xy[i, t])
                changing = lc >= 0 and t >= lc
                # on a centreline, or between two adjacent lanes while changing lanes
                assert d < (1.9 if changing else 0.15), (sc.scene_id, i, t, d)


@pytest.mark.unit
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_no_box_overlaps(scenes_by_case: Cases, case: tuple[InteractionKind, bool]) -> None:
    """Checked with shapely polygons, independent of the generator's own test."""
    for sc in scenes_by_case[case]:
        if sc.row["near_miss"]:
            continue
        res = sc.result
        length = np.array([s.length for s in sc.design.specs])
        width = np.array([s.width for s in sc.design.specs])
        n, steps = res.xy.shape[:2]
        for t in range(steps):
            polys = []
            for i in range(n):
                h = res.heading[i, t]
                u = np.array([math.cos(h), math.sin(h)]) * length[i] / 2
                v = np.array([-math.sin(h), math.cos(h)]) * width[i] / 2
                c = res.xy[i, t]
                polys.append(shapely.Polygon([c + u + v, c + u - v, c - u - v, c - u + v]))
            tree = shapely.STRtree(polys)
            pairs = tree.query(polys, predicate="intersects")
            real = [(a, b) for a, b in pairs.T if a < b and polys[a].intersection(polys[b]).area > 1e-6]
            assert not real, (sc.scene_id, t, real)


def _ahead(res: object, step: int) -> float:
    xy, heading = res.xy, res.heading  # type: ignore[attr-defined]
    h = heading[0, step]
    return float((xy[1, step] - xy[0, step]) @ np.array([math.cos(h), math.sin(h)]))


def _same_lane(smap: SynthMap, a: int, b: int) -> bool:
    ma, mb = smap.meta[a], smap.meta[b]
    return a == b or (ma.kind is mb.kind and ma.road == mb.road and ma.lane_index == mb.lane_index >= 0)


@pytest.mark.unit
@pytest.mark.parametrize("junction", [False, True], ids=["road", "junction"])
def test_cut_in_b_ends_in_a_lane_ahead(scenes_by_case: Cases, small_map: SynthMap, junction: bool) -> None:
    for sc in scenes_by_case[(InteractionKind.CUT_IN, junction)]:
        res = sc.result
        start_a, start_b = int(res.lane[0, 0]), int(res.lane[1, 0])
        ma, mb = small_map.meta[start_a], small_map.meta[start_b]
        assert ma.road == mb.road and abs(ma.lane_index - mb.lane_index) == 1  # B starts in the lane beside A
        assert _same_lane(small_map, int(res.lane[0, -1]), int(res.lane[1, -1]))  # ... and ends in A's lane
        assert _ahead(res, -1) > 0  # ahead of A
        step = int(res.lc_start_step[1])
        assert step >= 0 and res.accel[0, step:].min() < -0.3  # A reacts: it brakes


@pytest.mark.unit
def test_merge_b_moves_from_ramp_to_main_road(scenes_by_case: Cases, small_map: SynthMap) -> None:
    for sc in scenes_by_case[(InteractionKind.MERGE, False)]:
        res = sc.result
        assert small_map.meta[int(res.lane[1, 0])].kind in (LaneKind.RAMP, LaneKind.AUX)
        assert small_map.meta[int(res.lane[1, -1])].kind is LaneKind.HIGHWAY
        assert _nearest_lane_distance(small_map, res.xy[1, -1]) < 1.5


@pytest.mark.unit
def test_junction_merge_b_turns_into_a_road(scenes_by_case: Cases, small_map: SynthMap) -> None:
    for sc in scenes_by_case[(InteractionKind.MERGE, True)]:
        res = sc.result
        conn = sc.design.b_connector
        assert small_map.lane(conn).turn_direction.value in ("LEFT", "RIGHT")
        assert (res.lane[1] == conn).any()
        # B's connector ends where A's straight connector ends: the same outgoing lane
        a_lanes = sc.design.specs[0].lanes
        assert set(small_map.lane(conn).successors) & set(a_lanes)


def _passes_first(res: object) -> tuple[int, float]:
    """(step A is at the paths' closest approach, step B first comes within 2 m of that point)."""
    xy = res.xy  # type: ignore[attr-defined]
    d = np.sqrt(((xy[0][:, None, :] - xy[1][None, :, :]) ** 2).sum(-1))
    ta, _ = np.unravel_index(np.argmin(d), d.shape)
    point = xy[0, ta]
    near_b = np.flatnonzero(np.hypot(*(xy[1] - point).T) < 2.0)
    return int(ta), float(near_b[0]) if near_b.size else math.inf


@pytest.mark.unit
@pytest.mark.parametrize("junction", [False, True], ids=["highway", "junction"])
def test_yield_b_waits_and_a_passes_first(scenes_by_case: Cases, junction: bool) -> None:
    for sc in scenes_by_case[(InteractionKind.YIELD, junction)]:
        res = sc.result
        ta, tb = _passes_first(res)
        assert ta < tb, sc.scene_id
        assert res.speed[1].min() < res.speed[1, 0] - 0.5  # the yielding agent slows down


@pytest.mark.unit
def test_left_turn_across_oncoming(scenes_by_case: Cases, small_map: SynthMap) -> None:
    for sc in scenes_by_case[(InteractionKind.LEFT_TURN, True)]:
        res = sc.result
        assert small_map.lane(sc.design.b_connector).turn_direction.value == "LEFT"
        assert (res.lane[1] == sc.design.b_connector).any()  # B turns left ...
        h_a, h_b = res.heading[0, 0], res.heading[1, 0]
        assert math.cos(h_a - h_b) < -0.9  # ... across A, who comes the other way
        a_conn = [lid for lid in sc.design.specs[0].lanes if small_map.lane(lid).is_intersection]
        assert small_map.relations(sc.design.b_connector)[a_conn[0]].kind == "cross"


@pytest.mark.unit
def test_csv_is_the_ground_truth_plus_small_noise(scenes_by_case: Cases) -> None:
    import io

    import pandas as pd

    sc = scenes_by_case[(InteractionKind.CUT_IN, False)][0]
    df = pd.read_csv(io.StringIO(sc.csv))
    for role, idx in (("AGENT", 0), ("AV", 1)):
        xy = df[df["OBJECT_TYPE"] == role][["X", "Y"]].to_numpy()
        err = np.hypot(*(xy - sc.result.xy[idx]).T)
        assert err.max() < 0.3 and err.mean() > 0.002
