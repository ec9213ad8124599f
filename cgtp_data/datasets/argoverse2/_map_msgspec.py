"""Typed ``msgspec`` decoding of an Argoverse 2 map archive (the fast path of :mod:`.map_json`).

Imported only when ``msgspec`` is installed. The structs name just the fields the lane graph
needs, so the decoder skips lane boundaries, crossings and drivable areas without building
Python objects for them (two thirds of a file). Unknown fields are ignored; missing or
mistyped required fields raise ``msgspec.ValidationError`` with a JSON path. ``gc=False``: the
structs hold no references that could form cycles, so the collector need not track the thousands
of them a map decodes into.
"""

from __future__ import annotations

import msgspec


class Point(msgspec.Struct, gc=False):
    """One polyline vertex; ``z`` is ignored. Metres, world frame."""

    x: float
    y: float


class Lane(msgspec.Struct, gc=False):
    """One entry of ``lane_segments``; ``centerline`` is absent in some older archives."""

    id: int
    is_intersection: bool
    successors: list[int]
    predecessors: list[int]
    left_neighbor_id: int | None
    right_neighbor_id: int | None
    centerline: list[Point] | None = None


class LaneWithBoundaries(Lane):
    """A lane segment with its boundaries, decoded only for archives that lack centerlines."""

    left_lane_boundary: list[Point] | None = None
    right_lane_boundary: list[Point] | None = None


class MapArchive(msgspec.Struct, gc=False):
    lane_segments: dict[str, Lane]


class MapArchiveWithBoundaries(msgspec.Struct, gc=False):
    lane_segments: dict[str, LaneWithBoundaries]


DECODER = msgspec.json.Decoder(MapArchive)
DECODER_WITH_BOUNDARIES = msgspec.json.Decoder(MapArchiveWithBoundaries)
ERRORS = (msgspec.DecodeError, msgspec.ValidationError)
