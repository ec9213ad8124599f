"""The vectorised ObjectState decoder on hand-built records, against the protobuf path."""

from __future__ import annotations

import numpy as np
import pytest

from cgtp_data.datasets.waymo import proto
from cgtp_data.datasets.waymo.states import state_array, state_array_protobuf


def _scenario(states_per_track: list[list[dict[str, float]]]) -> bytes:
    scenario = proto.Scenario(scenario_id="s")
    for k, states in enumerate(states_per_track):
        track = scenario.tracks.add(id=k, object_type=1)
        for fields in states:
            track.states.add(**fields)
    return bytes(scenario.SerializeToString())


OBSERVED = {
    "center_x": 1.5,
    "center_y": -2.25,
    "center_z": 0.1,
    "length": 4.5,
    "width": 2.0,
    "height": 1.5,
    "heading": 0.5,
    "velocity_x": 3.0,
    "velocity_y": -1.0,
    "valid": True,
}
ABSENT = {"center_z": -1.0, "valid": False}


@pytest.mark.unit
def test_fixed_layouts_decode_like_protobuf() -> None:
    data = _scenario([[OBSERVED, ABSENT, OBSERVED], [ABSENT, ABSENT, {**OBSERVED, "center_x": 7.0}]])
    fast = state_array(data, 2, 3)
    assert fast is not None
    expected = state_array_protobuf(proto.Scenario.FromString(data).tracks, 3)
    np.testing.assert_array_equal(fast, expected)
    assert fast[1, 2, 0] == 7.0 and fast[0, 1, 7] == 0.0 and fast[0, 0, 7] == 1.0


@pytest.mark.unit
def test_a_layout_that_differs_within_a_length_group_falls_back() -> None:
    # Same length (one float field swapped for another): the tags differ, so the fast path declines.
    first = {"center_x": 1.0, "length": 2.0, "valid": True}
    second = {"center_x": 1.0, "width": 2.0, "valid": True}
    assert state_array(_scenario([[first, second]]), 1, 2) is None


@pytest.mark.unit
def test_wrong_track_count_falls_back() -> None:
    assert state_array(_scenario([[OBSERVED]]), 2, 1) is None
