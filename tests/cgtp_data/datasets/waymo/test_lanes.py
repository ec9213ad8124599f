"""Waymo lane semantics on hand-built Scenario protos: bike lanes, junction and turn flags, fast point decoding."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from cgtp_data.config import FeatureConfig
from cgtp_data.datasets.waymo import proto, wire
from cgtp_data.datasets.waymo.adapter import build_lane_graph
from cgtp_data.datasets.waymo.states import state_array_lite, state_array_protobuf
from cgtp_data.features.sample import build_sample
from cgtp_data.maps.lane_graph import TurnDirection
from tests.cgtp_data.datasets.waymo.protos import (
    CYCLIST,
    NUM_STEPS,
    VEHICLE,
    LaneSpec,
    ScenarioSpec,
    build_scenario,
    load,
    piecewise_path,
)

BIKE, STREET = 3, 2
FEATURES = FeatureConfig(t_obs=11, t_fut=80, goals_per_lane=200, goal_spacing_m=1.0)


def _line(p: tuple[float, float], q: tuple[float, float], spacing: float = 0.5) -> list[tuple[float, float]]:
    n = max(2, int(math.hypot(q[0] - p[0], q[1] - p[1]) / spacing) + 1)
    return [tuple(v) for v in np.linspace(p, q, n).tolist()]  # type: ignore[misc]


def _arc(center: tuple[float, float], radius: float, a0: float, a1: float, n: int = 40) -> list[tuple[float, float]]:
    a = np.radians(np.linspace(a0, a1, n))
    return list(zip((center[0] + radius * np.cos(a)).tolist(), (center[1] + radius * np.sin(a)).tolist(), strict=True))


def _road_with_bike_lane(type_a: int) -> ScenarioSpec:
    """A rides on the bike lane (y = 0); the street lane is 2.5 m to its left (y = 2.5); B drives on the street."""
    speeds = [5.0] * NUM_STEPS
    a = piecewise_path((-50.0, 0.0), 0.0, speeds)
    b = piecewise_path((-70.0, 2.5), 0.0, speeds)
    lanes = [
        LaneSpec(100, _line((-100, 0), (400, 0)), lane_type=BIKE),
        LaneSpec(200, _line((-100, 2.5), (400, 2.5)), lane_type=STREET),
    ]
    return ScenarioSpec(tracks=[(1, type_a, a), (2, VEHICLE, b)], lanes=lanes, objects_of_interest=[1, 2],
                        tracks_to_predict=[0, 1])


def _goal_lanes(scene_spec: ScenarioSpec, split: str = "train") -> tuple[set[int], set[int]]:
    sample = build_sample(load(scene_spec, split), FEATURES)
    return ({int(i) for i in sample.agent_a.goal_lane_segment_id if i >= 0},
            {int(i) for i in sample.agent_b.goal_lane_segment_id if i >= 0})


@pytest.mark.unit
def test_bike_lanes_are_not_start_lanes_for_a_vehicle_pair() -> None:
    scene = load(_road_with_bike_lane(VEHICLE))
    assert scene.track_a.track_id == "1" and 100 in scene.lane_graph  # type: ignore[operator]
    assert [c.lane_id for c in scene.lane_graph.lanes_near(scene.track_a.xy[10], 5.0)] == [200]  # type: ignore[union-attr]
    goals_a, goals_b = _goal_lanes(_road_with_bike_lane(VEHICLE))
    assert goals_a == {200} and goals_b == {200}


@pytest.mark.unit
def test_bike_lanes_are_start_lanes_when_the_pair_has_a_cyclist() -> None:
    scene = load(_road_with_bike_lane(CYCLIST))
    assert scene.track_a.track_id == "1"
    assert [c.lane_id for c in scene.lane_graph.lanes_near(scene.track_a.xy[10], 5.0)] == [100, 200]  # type: ignore[union-attr]
    goals_a, _ = _goal_lanes(_road_with_bike_lane(CYCLIST))
    assert 100 in goals_a


def _junction_spec() -> ScenarioSpec:
    """A four-way junction (right-hand traffic, lanes 2 m off the axes); the eastbound approach is flagged
    ``interpolating`` (which is not an intersection flag)."""
    lanes = [
        LaneSpec(1, _line((-60, -2), (-10, -2)), exit=[10, 11, 12], interpolating=True),
        LaneSpec(10, _line((-10, -2), (10, -2)), entry=[1]),
        LaneSpec(11, _arc((-10, 10), 12.0, -90, 0), entry=[1]),
        LaneSpec(12, _arc((-10, -10), 8.0, 90, 0), entry=[1]),
        LaneSpec(2, _line((2, -60), (2, -10)), exit=[20]),
        LaneSpec(20, _line((2, -10), (2, 10)), entry=[2]),
        LaneSpec(30, _line((-2, 10), (-2, -10))),
    ]
    speeds = [8.0] * NUM_STEPS
    tracks = [(1, VEHICLE, piecewise_path((-60.0, -2.0), 0.0, speeds)),
              (2, VEHICLE, piecewise_path((2.0, -70.0), math.pi / 2, speeds))]
    return ScenarioSpec(tracks=tracks, lanes=lanes, objects_of_interest=[1, 2], tracks_to_predict=[0, 1])


@pytest.mark.unit
def test_junction_and_turn_flags_come_from_the_geometry_not_interpolating() -> None:
    graph = load(_junction_spec()).lane_graph
    assert graph is not None
    flags = {i: (graph.lane(i).is_intersection, graph.lane(i).turn_direction) for i in graph.lane_ids}
    assert flags == {
        1: (False, TurnDirection.NONE),    # interpolating, but an approach: not in the junction
        2: (False, TurnDirection.NONE),
        10: (True, TurnDirection.NONE),
        11: (True, TurnDirection.LEFT),
        12: (True, TurnDirection.RIGHT),
        20: (True, TurnDirection.NONE),
        30: (True, TurnDirection.NONE),
    }


@pytest.mark.unit
def test_lane_points_read_from_the_bytes_equal_protobuf() -> None:
    spec = _junction_spec()
    spec.lanes.append(LaneSpec(99, [(5.0, 5.0)]))  # one point: dropped on both paths
    scenario = build_scenario(spec)
    # A point without z (another layout) in one lane: found by sampling that lane's first point.
    scenario.map_features[0].lane.polyline[0].ClearField("z")
    data = bytes(scenario.SerializeToString())
    fast = build_lane_graph(proto.ScenarioLite.FromString(data), 10, "m", data)
    slow = build_lane_graph(proto.Scenario.FromString(data), 10, "m")
    assert fast.lane_ids == slow.lane_ids == [1, 2, 10, 11, 12, 20, 30]
    for lane_id in fast.lane_ids:
        np.testing.assert_array_equal(fast.lane(lane_id).centerline, slow.lane(lane_id).centerline)
    # A layout that no sampled point has (z missing in the middle of a lane) is not found by the byte
    # scan: the count check catches it and protobuf decodes that map instead (same result).
    scenario.map_features[2].lane.polyline[5].ClearField("z")
    data = bytes(scenario.SerializeToString())
    fallback = build_lane_graph(proto.ScenarioLite.FromString(data), 10, "m", data)
    for lane_id in fast.lane_ids:
        np.testing.assert_array_equal(fallback.lane(lane_id).centerline, slow.lane(lane_id).centerline)


@pytest.mark.unit
def test_states_read_from_the_bytes_equal_protobuf_or_decline() -> None:
    scenario = build_scenario(_junction_spec())
    data = bytes(scenario.SerializeToString())
    lite = proto.ScenarioLite.FromString(data)
    np.testing.assert_array_equal(state_array_lite(data, lite.tracks, NUM_STEPS),
                                  state_array_protobuf(proto.Scenario.FromString(data).tracks, NUM_STEPS))
    # A state in the middle of a track with a field less (a layout not sampled): the scan declines.
    scenario.tracks[1].states[40].ClearField("velocity_x")
    data = bytes(scenario.SerializeToString())
    assert state_array_lite(data, proto.ScenarioLite.FromString(data).tracks, NUM_STEPS) is None
    scene = load(data)  # the adapter still reads it, through the fallbacks, and gets the same states
    expected = state_array_protobuf(proto.Scenario.FromString(data).tracks, NUM_STEPS)
    np.testing.assert_array_equal(scene.tracks[1].velocity_xy, expected[1, :, 3:5])
    assert scene.tracks[1].velocity_xy[40, 0] == 0.0 and scene.tracks[1].velocity_xy[41, 0] != 0.0


@pytest.mark.unit
def test_lane_points_found_when_the_map_precedes_the_tracks(monkeypatch: pytest.MonkeyPatch) -> None:
    # The lane-point search starts after the last state (writers put the map, field 8, after the tracks, field
    # 2). A record with the map first must still read the same points: that search declines, the next one
    # starts from byte 0.
    scenario = build_scenario(_junction_spec())
    map_first = proto.Scenario()
    map_first.map_features.extend(scenario.map_features)
    rest = proto.Scenario()
    rest.CopyFrom(scenario)
    rest.ClearField("map_features")
    data = bytes(map_first.SerializeToString()) + bytes(rest.SerializeToString())  # merges into one Scenario
    assert proto.Scenario.FromString(data) == scenario
    searches: list[tuple[str, int, bool]] = []  # (reader, search_from, found)
    read_repeated, read_fixed_runs = wire.read_repeated, wire.read_fixed_runs

    def spy_repeated(*args, search_from: int = 0, **kwargs):  # type: ignore[no-untyped-def]
        found = read_repeated(*args, search_from=search_from, **kwargs)
        if args[1] == 0x42:  # the polyline tag
            searches.append(("repeated", search_from, found is not None))
        return found

    def spy_fixed(*args: Any) -> Any:
        found = read_fixed_runs(*args)
        searches.append(("fixed", args[-1], found is not None))
        return found

    monkeypatch.setattr(wire, "read_repeated", spy_repeated)
    monkeypatch.setattr(wire, "read_fixed_runs", spy_fixed)
    fast = load(data).lane_graph
    slow = build_lane_graph(proto.Scenario.FromString(data), 10, "m")
    assert fast is not None and fast.lane_ids == slow.lane_ids
    for lane_id in fast.lane_ids:
        np.testing.assert_array_equal(fast.lane(lane_id).centerline, slow.lane(lane_id).centerline)
    # From the hint both readers decline (the lanes lie before it); from byte 0 the one-layout reader finds them.
    hint = searches[0][1]
    assert hint > 0 and searches == [("fixed", hint, False), ("repeated", hint, False), ("fixed", 0, True)]
