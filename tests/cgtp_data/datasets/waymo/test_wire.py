"""The one-layout reader of repeated entries (``wire.read_fixed_runs``) on hand-built records with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from cgtp_data.datasets.waymo import proto, wire

_SPEC = {1: ("x", wire.WIRE_FIXED64, "<f8"), 2: ("y", wire.WIRE_FIXED64, "<f8"), 3: ("z", wire.WIRE_FIXED64, "<f8")}
_TAG = 0x42  # LaneCenter.polyline


def _point(x: float, y: float) -> bytes:
    return bytes(proto.MapPoint(x=x, y=y, z=0.5).SerializeToString())


def _lanes(lanes: list[list[tuple[float, float]]]) -> tuple[bytes, list[int], list[bytes], list[bytes]]:
    """A record of the lanes' point entries, each lane after some other bytes; (data, counts, firsts, lasts)."""
    data = b""
    for k, points in enumerate(lanes):
        data += bytes([0x08, k + 1, 0x1A, 0x7F])  # stand-ins for the fields between two lanes' points
        data += b"".join(bytes([_TAG, 27]) + _point(x, y) for x, y in points)
    with_points = [points for points in lanes if points]
    firsts = [_point(*points[0]) for points in with_points]
    lasts = [_point(*points[-1]) for points in with_points]
    return data, [len(points) for points in lanes], firsts, lasts


def _layout() -> wire.Layout:
    layout = wire.layout_of(_point(1.0, 2.0), _SPEC)
    assert layout is not None and layout.length == 27
    return layout


@pytest.mark.unit
def test_one_layout_runs_give_every_point_in_order() -> None:
    lanes = [[(1.0, 2.0), (3.0, 4.0), (5.0, 6.0)], [], [(-7.5, 8.25), (9.0, -10.0)]]
    data, counts, firsts, lasts = _lanes(lanes)
    xy = wire.read_fixed_runs(data, _TAG, _layout(), counts, firsts, lasts, ("x", "y"))
    expected = np.array([[1.0, 3.0, 5.0, -7.5, 9.0], [2.0, 4.0, 6.0, 8.25, -10.0]])
    assert xy is not None
    np.testing.assert_array_equal(xy, expected)
    # The same answer as the scanning reader.
    np.testing.assert_array_equal(
        xy, wire.read_repeated(data, _TAG, [_layout()], counts, firsts, lasts[-1], ("x", "y"))
    )


@pytest.mark.unit
def test_a_lane_sharing_its_first_point_with_the_previous_lane_is_found_after_it() -> None:
    # Successor lanes start where their predecessor ends: the search for a lane starts past the previous run.
    lanes = [[(1.0, 2.0), (3.0, 4.0)], [(3.0, 4.0), (5.0, 6.0)]]
    data, counts, firsts, lasts = _lanes(lanes)
    xy = wire.read_fixed_runs(data, _TAG, _layout(), counts, firsts, lasts, ("x", "y"))
    assert xy is not None
    np.testing.assert_array_equal(xy, [[1.0, 3.0, 3.0, 5.0], [2.0, 4.0, 4.0, 6.0]])


def _other_order(x: float, y: float) -> bytes:
    """A point of the same length but the fields in another order (another layout)."""
    return bytes(proto.MapPoint(y=y).SerializeToString() + proto.MapPoint(x=x, z=0.5).SerializeToString())


@pytest.mark.unit
@pytest.mark.parametrize(
    "case",
    ["middle point of another layout", "a point more than the parse counts", "first point not found"],
    ids=["layout", "count", "missing"],
)
def test_declines_what_is_not_exactly_the_repeated_field(case: str) -> None:
    lanes = [[(1.0, 2.0), (3.0, 4.0), (5.0, 6.0)], [(7.0, 8.0), (9.0, 10.0)]]
    data, counts, firsts, lasts = _lanes(lanes)
    if case == "middle point of another layout":
        data = data.replace(_point(3.0, 4.0), _other_order(3.0, 4.0))
        assert len(_other_order(3.0, 4.0)) == 27
    elif case == "a point more than the parse counts":
        counts = [2, 2]  # the runs found are then two points long: lane 0's last entry is not its last point
    else:
        firsts = [firsts[0], _point(70.0, 80.0)]
    assert wire.read_fixed_runs(data, _TAG, _layout(), counts, firsts, lasts, ("x", "y")) is None


@pytest.mark.unit
def test_sample_layouts_one_per_length_from_its_first_sample_in_order() -> None:
    full = _point(1.0, 2.0)  # x, y, z: 27 bytes
    flat = bytes(proto.MapPoint(x=1.0, y=2.0).SerializeToString())  # x, y: 18 bytes
    reordered = _other_order(1.0, 2.0)  # 27 bytes, y first: a layout not sampled (its length already is)
    layouts = wire.sample_layouts([full, reordered, flat, full, flat], _SPEC)
    assert layouts is not None
    assert [(layout.length, list(layout.fields)) for layout in layouts] == [(27, ["x", "y", "z"]), (18, ["x", "y"])]
    first_reordered = wire.sample_layouts([reordered, full], _SPEC)
    assert first_reordered is not None and first_reordered[0].fields["y"][0] == 0  # y's tag first
    assert wire.sample_layouts([full, flat], _SPEC, max_layouts=1) is None  # more lengths than allowed
    assert wire.sample_layouts([full, b"\x08\x01"], _SPEC) is None  # field 1 as a varint: not a fixed layout
