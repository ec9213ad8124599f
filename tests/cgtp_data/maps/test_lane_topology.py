"""Junction and turn flags from lane geometry and links, on hand-built maps with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgtp_data.maps.lane_graph import TurnDirection
from cgtp_data.maps.lane_topology import crossing_pairs, heading_change_rad, lane_flags


def _arc(center: tuple[float, float], radius: float, start_deg: float, end_deg: float, n: int = 40) -> np.ndarray:
    a = np.radians(np.linspace(start_deg, end_deg, n))
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], axis=1)


def _line(p: tuple[float, float], q: tuple[float, float], spacing: float = 0.5) -> np.ndarray:
    n = max(2, int(math.hypot(q[0] - p[0], q[1] - p[1]) / spacing) + 1)
    return np.linspace(p, q, n)


def _stack(lanes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate(lanes), np.array([len(lane) for lane in lanes])


def _intersection() -> tuple[list[str], list[np.ndarray], list[list[int]], list[list[int]]]:
    """A four-way junction of two-lane roads (right-hand traffic, lanes 2 m off the road axes) plus, far
    away, a highway fork and a long bend. Returns names, centerlines, predecessors, successors (indices)."""
    lanes = {
        "east_in": _line((-60, -2), (-10, -2)),                  # 0 approach, ends at the junction
        "east_straight": _line((-10, -2), (10, -2)),              # 1 crosses north_straight and south_straight
        "east_left": _arc((-10, 10), 12.0, -90, 0),               # 2 (-10,-2) -> (2,10), crosses south_straight
        "east_right": _arc((-10, -10), 8.0, 90, 0),               # 3 (-10,-2) -> (-2,-10): crosses nothing
        "north_in": _line((2, -60), (2, -10)),                    # 4
        "north_straight": _line((2, -10), (2, 10)),               # 5
        "south_straight": _line((-2, 10), (-2, -10)),             # 6
        "fork_in": _line((1000, 0), (1100, 0)),                   # 7 highway, far away
        "fork_main": _line((1100, 0), (1300, 0)),                 # 8
        "fork_ramp": _arc((1100, 300), 300.0, -90, -70, n=200),   # 9 leaves to the left, 20 degrees over 105 m
        "bend": _arc((0, 2000), 60.0, -90, 0, n=200),             # 10 a 90-degree bend of a road, R = 60 m
    }
    names = list(lanes)
    idx = {name: k for k, name in enumerate(names)}
    succ = {"east_in": ["east_straight", "east_left", "east_right"], "north_in": ["north_straight"],
            "fork_in": ["fork_main", "fork_ramp"]}
    successors = [[idx[s] for s in succ.get(name, [])] for name in names]
    predecessors = [[k for k, s in enumerate(successors) if idx[name] in s] for name in names]
    return names, list(lanes.values()), predecessors, successors


@pytest.mark.unit
def test_intersection_lanes_and_turns_from_crossings_siblings_and_corners() -> None:
    names, lanes, predecessors, successors = _intersection()
    points, counts = _stack(lanes)
    junction, turns, heading = lane_flags(points, counts, predecessors, successors)
    got = {name: (bool(j), t) for name, j, t in zip(names, junction, turns, strict=True)}
    assert got == {
        "east_in": (False, TurnDirection.NONE),
        "east_straight": (True, TurnDirection.NONE),
        "east_left": (True, TurnDirection.LEFT),       # counter-clockwise: left
        "east_right": (True, TurnDirection.RIGHT),     # crosses nothing: a sibling of crossing lanes, and a corner
        "north_in": (False, TurnDirection.NONE),
        "north_straight": (True, TurnDirection.NONE),
        "south_straight": (True, TurnDirection.NONE),
        "fork_in": (False, TurnDirection.NONE),
        "fork_main": (False, TurnDirection.NONE),      # a highway fork crosses nothing
        "fork_ramp": (False, TurnDirection.NONE),
        "bend": (False, TurnDirection.NONE),           # turns 90 degrees, but on a 60 m radius and crossing nothing
    }
    assert math.degrees(heading[names.index("east_left")]) == pytest.approx(90.0, abs=3.0)
    assert math.degrees(heading[names.index("east_right")]) == pytest.approx(-90.0, abs=3.0)


@pytest.mark.unit
def test_a_corner_alone_is_a_junction_lane_but_a_gentle_bend_is_not() -> None:
    # A dedicated right-turn lane with no siblings and no crossing: 90 degrees on a 7 m radius.
    corner = _arc((0, 0), 7.0, 90, 0)
    bend = _arc((500, 0), 40.0, 90, 0, n=100)
    points, counts = _stack([corner, bend])
    junction, turns, _ = lane_flags(points, counts, [[], []], [[], []])
    assert junction.tolist() == [True, False]
    assert turns == [TurnDirection.RIGHT, TurnDirection.NONE]


@pytest.mark.unit
def test_crossing_needs_a_proper_crossing_away_from_the_joints() -> None:
    a = _line((-10, 0), (10, 0))
    b = _line((0, -10), (0, 10))          # crosses a in the middle of both
    c = _line((10, 0), (10, 20))          # starts where a ends: a joint, not a crossing
    d = _line((-10, 0.5), (10, 0.9))      # near-parallel to a (1 degree), would cross at a shallow angle
    e = _line((-9.5, -10), (-9.5, 10))    # crosses a 0.5 m from a's start: inside the joint margin
    points, counts = _stack([a, b, c, d, e])
    pairs = crossing_pairs(points, counts)
    assert sorted(map(tuple, pairs.tolist())) == [(0, 1), (1, 3)]
    # A link (predecessor / successor) never counts, even across a proper crossing.
    assert sorted(map(tuple, crossing_pairs(points, counts, [(1, 0)]).tolist())) == [(1, 3)]


@pytest.mark.unit
def test_heading_change_is_the_unwrapped_turn_counter_clockwise_positive() -> None:
    left = _arc((0, 0), 10.0, -90, 90)         # a U-turn to the left: +180
    right = _arc((100, 0), 10.0, 90, -45)      # 135 degrees clockwise: -135
    noisy = _line((0, 100), (50, 100)) + np.random.default_rng(0).normal(0, 0.05, (101, 2))
    points, counts = _stack([left, right, noisy])
    change = np.degrees(heading_change_rad(points, counts))
    assert change[0] == pytest.approx(180.0, abs=3.0)
    assert change[1] == pytest.approx(-135.0, abs=3.0)
    assert abs(change[2]) < 10.0  # 5 cm noise on a 0.5 m sampling does not add up to a turn


@pytest.mark.unit
def test_siblings_of_a_crossing_lane_are_junction_lanes() -> None:
    # in -> {a, b}: a crosses c; b bends 30 degrees away on a 40 m radius and crosses nothing (no corner).
    lanes = [
        _line((-50, 0), (0, 0)),                     # 0 in
        _line((0, 0), (30, 0)),                      # 1 a
        _arc((0, -40), 40.0, 90, 60, n=60),          # 2 b, from (0, 0) bending right: y = -2.9 at x = 15
        _line((15, 20), (15, -1.5)),                 # 3 c crosses a at (15, 0) and stops short of b
        _line((-50, 100), (0, 100)),                 # 4 in2 -> {5, 6}: the same fork, but nothing crosses
        _line((0, 100), (30, 100)),                  # 5
        _arc((0, 60), 40.0, 90, 60, n=60),           # 6
    ]
    points, counts = _stack(lanes)
    successors = [[1, 2], [], [], [], [5, 6], [], []]
    predecessors = [[], [0], [0], [], [], [4], [4]]
    junction, _, _ = lane_flags(points, counts, predecessors, successors)
    assert junction.tolist() == [False, True, True, True, False, False, False]
