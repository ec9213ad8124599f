"""Track states of a ``Scenario`` as one numpy array: a vectorised fast path and the plain protobuf path.

Reading ``tracks[i].states[j].center_x`` through protobuf costs a Python object per state and
per field (about 15 ms for the 257 x 91 states of an interactive scenario). But a writer emits
every ``ObjectState`` of a file with the same few byte layouts: the same fields in the same
order, all fixed-width (doubles, floats, and the one-byte ``valid`` varint). In the samples, an
observed state is 59 bytes (all ten fields) and an absent one 11 bytes (``center_z`` and
``valid``); the two sample files order the fields differently.

:func:`state_array` takes the states as raw bytes (``proto.ScenarioStateBytes``), groups them by
length, reads the layout (tag sequence) of the first state of each group, checks that every
state of the group has exactly those tags at those positions, and decodes the group with one
numpy structured dtype. Anything else (a multi-byte varint, an unknown or repeated field, too
many layouts, a tag that differs) returns None, and the caller uses
:func:`state_array_protobuf`, which reads the same values through protobuf. Both give
identical arrays (tested on the real samples).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Final

import numpy as np

from cgtp_data.datasets.waymo import proto, wire
from cgtp_data.types import NDArrayF64

STATE_COLUMNS: Final = ("center_x", "center_y", "heading", "velocity_x", "velocity_y", "length", "width", "valid")
"""Columns of the (N, S, 8) state array, in order."""
_VALID_COLUMN: Final = STATE_COLUMNS.index("valid")

MAX_LAYOUTS: Final = 8
"""More distinct state lengths than this in one record: take the protobuf path."""

_WIRE_FIXED64, _WIRE_FIXED32, _WIRE_VARINT = 1, 5, 0
# ObjectState field number -> (name, wire type, numpy format).
_FIELDS: Final = {
    2: ("center_x", _WIRE_FIXED64, "<f8"),
    3: ("center_y", _WIRE_FIXED64, "<f8"),
    4: ("center_z", _WIRE_FIXED64, "<f8"),
    5: ("length", _WIRE_FIXED32, "<f4"),
    6: ("width", _WIRE_FIXED32, "<f4"),
    7: ("height", _WIRE_FIXED32, "<f4"),
    8: ("heading", _WIRE_FIXED32, "<f4"),
    9: ("velocity_x", _WIRE_FIXED32, "<f4"),
    10: ("velocity_y", _WIRE_FIXED32, "<f4"),
    11: ("valid", _WIRE_VARINT, "u1"),
}
_WIDTH: Final = {_WIRE_FIXED64: 8, _WIRE_FIXED32: 4, _WIRE_VARINT: 1}
_STATES_TAG: Final = 0x1A
"""Tag byte of ``Track.states`` (field 3, length-delimited)."""


def _layout_of(state: bytes) -> tuple[np.dtype[Any], dict[str, int]] | None:
    """The structured dtype of one serialized state and its expected tag per field, or None."""
    items: list[tuple[str, str]] = []
    tags: dict[str, int] = {}
    pos = 0
    while pos < len(state):
        tag = state[pos]
        spec = _FIELDS.get(tag >> 3)
        if tag >= 0x80 or spec is None or spec[1] != tag & 7 or spec[0] in tags:
            return None
        name, wire, fmt = spec
        if wire == _WIRE_VARINT and (pos + 1 >= len(state) or state[pos + 1] > 1):
            return None  # valid must be a one-byte 0 or 1
        items += [(f"tag_{name}", "u1"), (name, fmt)]
        tags[name] = tag
        pos += 1 + _WIDTH[wire]
    if pos != len(state):
        return None
    return np.dtype(items), tags


def _decode(joined: np.ndarray, starts: np.ndarray, dtype: np.dtype[Any], tags: dict[str, int]) -> np.ndarray | None:
    """Records of ``dtype`` at byte offsets ``starts`` of ``joined``, or None if a tag or a bool differs."""
    rows = joined[starts[:, None] + np.arange(dtype.itemsize)]
    records = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    for name, tag in tags.items():
        if not (records[f"tag_{name}"] == tag).all():
            return None
    if "valid" in tags and not (records["valid"] <= 1).all():
        return None
    return records


def state_array(data: bytes, num_tracks: int, num_steps: int) -> NDArrayF64 | None:
    """(N, S, 8) float64 states of the record ``data`` (columns :data:`STATE_COLUMNS`), or None.

    None means some state is not in a fixed layout shared by its group: use :func:`state_array_protobuf`.
    """
    tracks = proto.ScenarioStateBytes.FromString(data).tracks
    flat = [state for track in tracks for state in track.states]
    if len(tracks) != num_tracks or len(flat) != num_tracks * num_steps:
        return None
    out = np.zeros((len(flat), len(STATE_COLUMNS)), dtype=np.float64)
    if not flat:
        return out.reshape(num_tracks, num_steps, len(STATE_COLUMNS))
    lengths = np.fromiter(map(len, flat), dtype=np.int64, count=len(flat))
    joined = np.frombuffer(b"".join(flat), dtype=np.uint8)
    starts = np.zeros(len(flat), dtype=np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    distinct = np.unique(lengths)
    if len(distinct) > MAX_LAYOUTS:
        return None
    for length in distinct:
        members = np.flatnonzero(lengths == length)
        layout = _layout_of(flat[int(members[0])])
        if layout is None:
            return None
        records = _decode(joined, starts[members], *layout)
        if records is None:
            return None
        for column, name in enumerate(STATE_COLUMNS):
            if name in layout[1]:
                out[members, column] = records[name]
    return out.reshape(num_tracks, num_steps, len(STATE_COLUMNS))


def state_array_lite(
    data: bytes,
    tracks_lite: Sequence[Any],
    num_steps: int,
    end: int | None = None,
    per_track: Sequence[Sequence[bytes]] | None = None,
) -> NDArrayF64 | None:
    """(N, S, 8) float64 states read straight from the record bytes, or None (then use :func:`state_array`).

    The array is a view of an (8, N, S) C-ordered block: ``out[:, :, c]`` is contiguous.

    ``tracks_lite`` are the record's ``proto.ScenarioLite`` tracks (their states left as bytes): they give the
    count of states per track and each track's first state, which :func:`wire.read_repeated` checks the
    entries it finds against. The layouts are sampled from every track's first and last state and all of
    the first track's. ``end``: ``wire.end_of_last(data, last state)``, if the caller has it already.
    ``per_track``: ``[track.states for track in tracks_lite]``, if the caller has it already.
    """
    if per_track is None:
        per_track = [track.states for track in tracks_lite]  # each container once (every access builds one)
    if any(len(states) != num_steps for states in per_track):
        return None
    if not per_track or num_steps == 0:
        return np.zeros((len(per_track), num_steps, len(STATE_COLUMNS)), dtype=np.float64)
    firsts = [states[0] for states in per_track]
    lasts = [states[-1] for states in per_track]
    layouts = wire.sample_layouts([*firsts, *lasts, *per_track[0]], _FIELDS, MAX_LAYOUTS)
    if layouts is None:
        return None
    counts = [num_steps] * len(per_track)
    values = wire.read_repeated(data, _STATES_TAG, layouts, counts, firsts, lasts[-1], STATE_COLUMNS, end=end)
    if values is None or not (values[_VALID_COLUMN] <= 1).all():
        return None
    # (8, N, S) in memory, so that each quantity of every track is one contiguous (N, S) block.
    return values.reshape(len(STATE_COLUMNS), len(per_track), num_steps).transpose(1, 2, 0)


def state_array_protobuf(tracks_pb: Sequence[Any], num_steps: int) -> NDArrayF64:
    """(N, S, 8) float64 states read field by field through protobuf (any valid encoding)."""
    flat = [
        (s.center_x, s.center_y, s.heading, s.velocity_x, s.velocity_y, s.length, s.width, s.valid)
        for track in tracks_pb
        for s in track.states
    ]
    if not flat:
        return np.zeros((len(tracks_pb), num_steps, len(STATE_COLUMNS)), dtype=np.float64)
    return np.asarray(flat, dtype=np.float64).reshape(len(tracks_pb), num_steps, len(STATE_COLUMNS))
