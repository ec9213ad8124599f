"""The vectorised lane flag bits equal the per-lane ones, for every flag combination."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from cgtp_data.features.goals import lane_flag_bits, lane_flag_bits_array
from cgtp_data.maps.lane_graph import LaneGraph, LaneSegment, TurnDirection
from tests.builders import polyline

pytestmark = pytest.mark.unit


def test_flag_bits_array_equals_per_lane_bits() -> None:
    combos = list(itertools.product([False, True], [False, True], list(TurnDirection)))
    lanes = [
        LaneSegment(100 - k, polyline((10.0 * k, 0.0), (10.0 * k + 8.0, 1.0)), is_intersection=inter,
                    has_traffic_control=control, turn_direction=turn)
        for k, (inter, control, turn) in enumerate(combos)
    ]
    graph = LaneGraph(lanes, "flags")
    ids = [100 - k for k in (3, 0, 11, 5, 5, 7)] + [lane.lane_id for lane in lanes]
    got = lane_flag_bits_array(graph, ids)
    assert got.dtype == np.uint8
    assert got.tolist() == [lane_flag_bits(graph, i) for i in ids]
    assert len(set(got.tolist())) == len(combos)  # every combination has its own bits
