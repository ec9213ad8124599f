"""Argoverse 2 map archive (``log_map_archive_<id>.json``) to a :class:`LaneGraph`.

Every Argoverse 2 scenario ships its own small map, so this parser runs once per scene and must
cost a small fraction of the per-scene budget. Decoding goes through the fastest library present:

1. ``msgspec`` with typed structs (skips boundaries, crossings and drivable areas unparsed);
2. ``orjson``;
3. the standard library ``json``.

All three give the same graph (a test checks it). Centerline points of every lane are gathered in
one flat list and turned into one ``(P, 2)`` array, then split into per-lane views.

What is read from each lane segment: ``id``, ``centerline`` (``[{x, y, z}]``, ``z`` dropped),
``successors``, ``predecessors``, ``left_neighbor_id``, ``right_neighbor_id``, ``is_intersection``.
An archive without centerlines (the devkit's dummy map) gets them from the lane boundaries, as the
devkit does: both boundaries resampled to ``CENTERLINE_FALLBACK_POINTS`` points evenly by arc length
and averaged.

Argoverse 2 has no turn-direction or traffic-control flags. ``has_traffic_control`` is False.
``turn_direction`` is derived: an intersection lane whose centerline turns by at least
``TURN_MIN_HEADING_CHANGE_RAD`` (the sum of the wrapped heading changes between consecutive
segments, counter-clockwise positive) is LEFT or RIGHT; every other lane is NONE, as in
Argoverse 1, where only lanes inside intersections carry a turn.
"""

from __future__ import annotations

import importlib
import itertools
import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from operator import attrgetter, itemgetter
from pathlib import Path
from types import ModuleType
from typing import Any, Final

import numpy as np

from cgtp_data.errors import MapFormatError, MissingMapError
from cgtp_data.maps.lane_graph import LaneColumns, LaneGraph, TurnDirection
from cgtp_data.types import NDArrayBool, NDArrayF64, NDArrayI64

logger = logging.getLogger(__name__)


def _optional_module(name: str) -> ModuleType | None:
    """The module, or None when it (or a package it needs) is not installed."""
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


_msgspec_map = _optional_module("cgtp_data.datasets.argoverse2._map_msgspec")  # needs msgspec
_orjson = _optional_module("orjson")

TURN_MIN_HEADING_CHANGE_RAD: Final = math.radians(30.0)
"""An intersection lane turning by at least this much (radians) is LEFT / RIGHT."""

CENTERLINE_FALLBACK_POINTS: Final = 10
"""Points of a centerline rebuilt from lane boundaries (the devkit's ``NUM_CENTERLINE_INTERP_PTS``)."""

_MIN_SEGMENT_M: Final = 1e-6
"""Segments shorter than this (duplicate points) have no direction and are skipped for turns."""

_XY_ITEMS: Final = itemgetter("x", "y")
_XY_ATTRS: Final = attrgetter("x", "y")

_LANE_KEYS: Final = (
    "id",
    "is_intersection",
    "successors",
    "predecessors",
    "left_neighbor_id",
    "right_neighbor_id",
)


def available_backends() -> list[str]:
    """JSON decoders usable here, fastest first: a subset of ``msgspec``, ``orjson``, ``json``."""
    names = []
    if _msgspec_map is not None:
        names.append("msgspec")
    if _orjson is not None:
        names.append("orjson")
    names.append("json")
    return names


@dataclass
class _LaneColumns:
    """Lane fields gathered column-wise while decoding (one entry per lane, in file order)."""

    ids: list[int] = field(default_factory=list)
    is_intersection: list[bool] = field(default_factory=list)
    successors: list[tuple[int, ...]] = field(default_factory=list)
    predecessors: list[tuple[int, ...]] = field(default_factory=list)
    left: list[int | None] = field(default_factory=list)
    right: list[int | None] = field(default_factory=list)
    num_points: list[int] = field(default_factory=list)
    xy_flat: list[float] = field(default_factory=list)  # x0, y0, x1, y1, ... of all centerlines


def read_map_json(path: Path, backend: str | None = None) -> LaneGraph:
    """Parse one Argoverse 2 map archive.

    Args:
        path: the ``log_map_archive_*.json`` file.
        backend: ``msgspec``, ``orjson`` or ``json``; None picks the fastest available.

    Returns:
        The lane graph (world frame, metres), ``map_id`` = the file path.

    Raises:
        MissingMapError: the file does not exist or cannot be read (a folder, no permission).
        MapFormatError: not JSON, or a required key missing or mistyped (the message names the file
            and the lane), or a degenerate centerline.
    """
    try:
        raw = path.read_bytes()
    except FileNotFoundError as exc:
        raise MissingMapError(f"{path}: Argoverse 2 map archive not found") from exc
    except OSError as exc:
        raise MissingMapError(f"{path}: cannot read the Argoverse 2 map archive: {exc}") from exc
    return parse_map_json(raw, str(path), backend)


def parse_map_json(raw: bytes, source: str, backend: str | None = None) -> LaneGraph:
    """Parse the bytes of a map archive; ``source`` names it in messages and becomes ``map_id``."""
    name = backend or available_backends()[0]
    if name == "msgspec":
        columns = _decode_msgspec(raw, source)
    elif name in ("orjson", "json"):
        columns = _decode_dicts(raw, source, name)
    else:
        raise ValueError(f"unknown JSON backend {name!r}; available: {available_backends()}")
    return _build_graph(columns, source)


# ------------------------------------------------------------------------------------ decoders
def _decode_msgspec(raw: bytes, source: str) -> _LaneColumns:
    mod = _msgspec_map
    if mod is None:
        raise ValueError("the msgspec backend needs the msgspec package")
    try:
        archive = mod.DECODER.decode(raw)
        lanes: Sequence[Any] = list(archive.lane_segments.values())
        if any(lane.centerline is None for lane in lanes):
            lanes = list(mod.DECODER_WITH_BOUNDARIES.decode(raw).lane_segments.values())
    except mod.ERRORS as exc:
        raise MapFormatError(f"{source}: not a valid Argoverse 2 map archive: {exc}") from exc
    cols = _LaneColumns()
    runs: list[Any] = []  # per lane: its list of decoded points, or its (N, 2) centerline rebuilt from boundaries
    for lane in lanes:
        cols.ids.append(lane.id)
        cols.is_intersection.append(lane.is_intersection)
        cols.successors.append(tuple(lane.successors))
        cols.predecessors.append(tuple(lane.predecessors))
        cols.left.append(lane.left_neighbor_id)
        cols.right.append(lane.right_neighbor_id)
        if lane.centerline is not None:
            runs.append(lane.centerline)
        else:
            bounds = (lane.left_lane_boundary, lane.right_lane_boundary)
            if bounds[0] is None or bounds[1] is None:
                raise MapFormatError(
                    f"{source}: lane segment {lane.id} has neither a centerline nor both lane boundaries"
                )
            left, right = ([(p.x, p.y) for p in b] for b in bounds)
            runs.append(_centerline_from_boundaries(left, right, source, lane.id))
    cols.num_points = list(map(len, runs))
    if any(isinstance(run, np.ndarray) for run in runs):
        for run in runs:
            if isinstance(run, np.ndarray):
                cols.xy_flat.extend(run.ravel().tolist())
            else:
                cols.xy_flat.extend(itertools.chain.from_iterable(map(_XY_ATTRS, run)))
    else:
        # x0, y0, x1, y1, ...: two attribute passes and two slice assignments, a third of the cost of
        # one (x, y) tuple per point (a Python loop here was a tenth of an AV2 scene).
        points = list(itertools.chain.from_iterable(runs))
        flat = [0.0] * (2 * len(points))
        flat[0::2] = [p.x for p in points]
        flat[1::2] = [p.y for p in points]
        cols.xy_flat = flat
    return cols


def _decode_dicts(raw: bytes, source: str, backend: str) -> _LaneColumns:
    loads: Callable[[bytes], Any] = _orjson.loads if backend == "orjson" and _orjson is not None else json.loads
    try:
        doc = loads(raw)
    except ValueError as exc:  # json.JSONDecodeError and orjson.JSONDecodeError are ValueErrors
        raise MapFormatError(f"{source}: not valid JSON: {exc}") from exc
    if not isinstance(doc, dict) or "lane_segments" not in doc:
        raise MapFormatError(f"{source}: not an Argoverse 2 map archive (no top-level 'lane_segments' object)")
    segments = doc["lane_segments"]
    if isinstance(segments, Mapping):
        items = list(segments.items())
    elif isinstance(segments, list):
        items = [(str(k), v) for k, v in enumerate(segments)]
    else:
        raise MapFormatError(f"{source}: 'lane_segments' must be an object or a list")
    cols = _LaneColumns()
    for key, lane in items:
        try:
            _append_dict_lane(cols, lane, source)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, MapFormatError):
                raise
            raise MapFormatError(f"{source}: lane segment {key!r}: bad or missing field: {exc!r}") from exc
    return cols


def _append_dict_lane(cols: _LaneColumns, lane: Any, source: str) -> None:
    if not isinstance(lane, dict):
        raise TypeError("not an object")
    missing = [k for k in _LANE_KEYS if k not in lane]
    if missing:
        raise KeyError(f"missing {missing}")
    lane_id = _as_int(lane["id"])
    is_intersection = lane["is_intersection"]
    if not isinstance(is_intersection, bool):
        raise TypeError(f"is_intersection must be true/false, got {is_intersection!r}")
    successors = tuple(_as_int(v) for v in lane["successors"])
    predecessors = tuple(_as_int(v) for v in lane["predecessors"])
    left = None if lane["left_neighbor_id"] is None else _as_int(lane["left_neighbor_id"])
    right = None if lane["right_neighbor_id"] is None else _as_int(lane["right_neighbor_id"])
    centerline = lane.get("centerline")
    if centerline is not None:
        # Values are checked to be numbers when the flat list becomes an array (_build_graph).
        cols.xy_flat.extend(itertools.chain.from_iterable(map(_XY_ITEMS, centerline)))
        num_points = len(centerline)
    else:
        if lane.get("left_lane_boundary") is None or lane.get("right_lane_boundary") is None:
            raise MapFormatError(f"{source}: lane segment {lane_id} has neither a centerline nor both lane boundaries")
        left_b = [(float(p["x"]), float(p["y"])) for p in lane["left_lane_boundary"]]
        right_b = [(float(p["x"]), float(p["y"])) for p in lane["right_lane_boundary"]]
        xy = _centerline_from_boundaries(left_b, right_b, source, lane_id)
        cols.xy_flat.extend(xy.ravel().tolist())
        num_points = len(xy)
    cols.ids.append(lane_id)
    cols.is_intersection.append(is_intersection)
    cols.successors.append(successors)
    cols.predecessors.append(predecessors)
    cols.left.append(left)
    cols.right.append(right)
    cols.num_points.append(num_points)


def _as_int(value: Any) -> int:
    """A lane id: an integer (bools, floats and strings are rejected)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"lane id must be an integer, got {value!r}")
    return value


# ------------------------------------------------------------------------------------ geometry
def _resample_polyline(xy: NDArrayF64, num: int) -> NDArrayF64:
    """(num, 2) points evenly spaced by arc length along the polyline ``xy`` (M, 2), metres."""
    seg = np.sqrt((np.diff(xy, axis=0) ** 2).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0.0:
        return np.repeat(xy[:1], num, axis=0)
    targets = np.linspace(0.0, s[-1], num)
    return np.stack([np.interp(targets, s, xy[:, 0]), np.interp(targets, s, xy[:, 1])], axis=1)


def _centerline_from_boundaries(
    left: list[tuple[float, float]], right: list[tuple[float, float]], source: str, lane_id: int
) -> NDArrayF64:
    """(CENTERLINE_FALLBACK_POINTS, 2) midline of two boundaries (world frame, metres)."""
    if len(left) < 2 or len(right) < 2:
        raise MapFormatError(f"{source}: lane segment {lane_id} has a boundary with fewer than 2 points")
    lb = _resample_polyline(np.asarray(left, dtype=np.float64), CENTERLINE_FALLBACK_POINTS)
    rb = _resample_polyline(np.asarray(right, dtype=np.float64), CENTERLINE_FALLBACK_POINTS)
    return (lb + rb) / 2.0


def turn_heading_change_rad(points: NDArrayF64, num_points: NDArrayI64) -> NDArrayF64:
    """Total heading change of each polyline, radians, counter-clockwise positive.

    Args:
        points: (P, 2) float64, all polylines' points concatenated, metres.
        num_points: (L,) int64, points per polyline (each >= 1), summing to P.

    Returns:
        (L,) float64: the sum over consecutive non-degenerate segments of the wrapped change of
        direction (so a U-turn gives about +-pi, not 0).
    """
    num_lanes = len(num_points)
    if num_lanes == 0:
        return np.zeros(0, dtype=np.float64)
    lane_of_point = np.repeat(np.arange(num_lanes, dtype=np.int64), num_points)
    d = np.diff(points, axis=0)
    seg_lane = lane_of_point[:-1]
    keep = (lane_of_point[1:] == seg_lane) & (np.hypot(d[:, 0], d[:, 1]) > _MIN_SEGMENT_M)
    angle = np.arctan2(d[keep, 1], d[keep, 0])
    seg_lane = seg_lane[keep]
    change = np.remainder(np.diff(angle) + np.pi, 2.0 * np.pi) - np.pi
    same_lane = seg_lane[1:] == seg_lane[:-1]
    total = np.bincount(seg_lane[1:][same_lane], weights=change[same_lane], minlength=num_lanes)
    return np.asarray(total, dtype=np.float64)


def turn_directions(heading_change_rad: NDArrayF64, is_intersection: NDArrayBool) -> list[TurnDirection]:
    """LEFT / RIGHT for intersection lanes turning by at least the threshold, else NONE."""
    left = is_intersection & (heading_change_rad >= TURN_MIN_HEADING_CHANGE_RAD)
    right = is_intersection & (heading_change_rad <= -TURN_MIN_HEADING_CHANGE_RAD)
    codes = left.astype(np.int8) - right.astype(np.int8)
    table = {0: TurnDirection.NONE, 1: TurnDirection.LEFT, -1: TurnDirection.RIGHT}
    return [table[c] for c in codes.tolist()]


# ------------------------------------------------------------------------------------ assembly
def _build_graph(cols: _LaneColumns, source: str) -> LaneGraph:
    num_points = np.asarray(cols.num_points, dtype=np.int64)
    if num_points.size and int(num_points.min()) < 2:
        bad = cols.ids[int(np.argmin(num_points))]
        raise MapFormatError(f"{source}: lane segment {bad} has a centerline with fewer than 2 points")
    try:
        points = np.asarray(cols.xy_flat, dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError) as exc:
        raise MapFormatError(f"{source}: a centerline coordinate is not a number: {exc}") from exc
    turns = turn_directions(turn_heading_change_rad(points, num_points), np.asarray(cols.is_intersection, dtype=bool))
    lanes = LaneColumns(
        lane_ids=cols.ids,
        points=points,
        num_points=num_points,
        successors=cols.successors,
        predecessors=cols.predecessors,
        left_neighbor=cols.left,
        right_neighbor=cols.right,
        is_intersection=cols.is_intersection,
        has_traffic_control=[False] * len(cols.ids),
        turn_direction=turns,
    )
    graph = LaneGraph.from_columns(lanes, map_id=source)
    logger.debug("%s: %d lane segments, %d centerline points", source, len(graph), len(points))
    return graph
