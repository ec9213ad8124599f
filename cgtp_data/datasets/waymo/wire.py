"""Vectorised reading of fixed-layout repeated messages straight from a record's bytes.

A ``Scenario`` holds ~23k ``ObjectState`` and ~10k lane ``MapPoint`` messages. Decoding them
through protobuf costs a Python object per message and field; but a writer emits each of them in
one of a few *fixed layouts*: the same fields, in the same order, all fixed-width (doubles, floats,
a one-byte ``valid`` varint), so the same byte length. Each such message sits in the record as
``[entry tag][length][payload]`` (one-byte length below 128).

:func:`read_repeated` finds every entry of the given layouts in the record with numpy (the entry tag,
the length byte and every field tag at its offset must match), then proves the result is exactly the
repeated field: the number found per parent (a track, a lane) must equal the parent's count from
the "lite" parse (``proto.ScenarioLite``, which leaves each message as bytes), the entries of a parent
must be back to back, and each parent's first entry must be byte-identical to its first element from
the lite parse. Anything else (a layout not sampled, a multi-byte length, a stray match inside a
double) fails one of those checks and returns None; callers then take the protobuf path.
The entries of a layout are gathered as whole byte rows in one fancy index and read through a
structured dtype (no copies per message or per field).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from cgtp_data.types import NDArrayF64, NDArrayI64

WIRE_VARINT: Final = 0
WIRE_FIXED64: Final = 1
WIRE_FIXED32: Final = 5
_WIDTH: Final = {WIRE_FIXED64: 8, WIRE_FIXED32: 4, WIRE_VARINT: 1}

FieldSpec = Mapping[int, tuple[str, int, str]]
"""Field number -> (name, wire type, numpy format) of the fields a layout may hold."""


@dataclass(frozen=True)
class Layout:
    """One fixed byte layout of a message.

    Attributes:
        length: payload bytes. fields: name -> (offset of its tag byte in the payload, tag byte, numpy format).
    """

    length: int
    fields: Mapping[str, tuple[int, int, str]]


def layout_of(payload: bytes, spec: FieldSpec) -> Layout | None:
    """The layout of one serialized message, or None if some field is not a known fixed-width field
    (or repeats, or is a varint other than a one-byte 0 or 1)."""
    fields: dict[str, tuple[int, int, str]] = {}
    pos = 0
    while pos < len(payload):
        tag = payload[pos]
        entry = spec.get(tag >> 3)
        if tag >= 0x80 or entry is None or entry[1] != tag & 7 or entry[0] in fields:
            return None
        name, wire, fmt = entry
        if wire == WIRE_VARINT and (pos + 1 >= len(payload) or payload[pos + 1] > 1):
            return None
        fields[name] = (pos, tag, fmt)
        pos += 1 + _WIDTH[wire]
    if pos != len(payload) or not 0 < len(payload) < 0x80:
        return None
    return Layout(len(payload), fields)


def sample_layouts(samples: Sequence[bytes], spec: FieldSpec, max_layouts: int = 8) -> list[Layout] | None:
    """The layouts of some sampled messages, one per distinct length (the first sample of each length), or
    None if one is not a fixed layout or there are more than ``max_layouts``. Another message of a sampled
    length but another layout is caught by :func:`read_repeated` (it does not match, so the count is off)."""
    lengths = list(map(len, samples))
    distinct = list(dict.fromkeys(lengths))  # in order of first appearance (no Python loop over the samples)
    if len(distinct) > max_layouts:
        return None
    layouts: list[Layout] = []
    for length in distinct:
        layout = layout_of(samples[lengths.index(length)], spec)  # the first sample of that length
        if layout is None:
            return None
        layouts.append(layout)
    return layouts


def read_repeated(
    data: bytes,
    entry_tag: int,
    layouts: Sequence[Layout],
    counts: Sequence[int],
    firsts: Sequence[bytes],
    last: bytes | None,
    columns: Sequence[str],
    search_from: int = 0,
    end: int | None = None,
) -> NDArrayF64 | None:
    """The fields ``columns`` of every entry of a repeated field, read straight from the record's bytes.

    Args:
        data: the record. entry_tag: the tag byte of the repeated field (e.g. 0x1a for ``Track.states``).
        layouts: the layouts the entries may have. counts: entries per parent, in record order.
        firsts: each parent's first entry (payload bytes), for the parents with a non-zero count.
        last: the last parent's last entry, if known: only the bytes from the first occurrence of
            ``firsts[0]`` to the last occurrence of ``last`` are searched (they hold every entry).
        columns: field names of the layouts, in output order.
        search_from: where the search for ``firsts[0]`` starts (a hint: entries before it are not found, and
            then the count check returns None).
        end: :func:`end_of_last` of ``last``, if the caller has it already (the search is not repeated).

    Returns:
        (len(columns), M) float64, one row per column (contiguous), ``M = sum(counts)`` entries in record
        order, 0.0 where an entry's layout lacks a field (the proto2 default); or None when the entries
        found are not exactly the repeated field (see the module docstring).
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    total = int(sum(counts))
    if total == 0:
        return np.zeros((len(columns), 0), dtype=np.float64)
    if not layouts or not firsts:
        return None
    # The first occurrence of the first entry is at or before it, the last occurrence of the last entry at or
    # after it: every entry lies in between (a wrong guess only makes the range longer).
    lo = data.find(firsts[0], search_from) - 2
    if lo < -2:
        return None
    lo = max(lo, 0)
    if end is not None:
        hi = end
    else:
        hi = end_of_last(data, last) if last is not None else len(data)
    if hi < lo:
        return None
    cand = np.flatnonzero(buf[lo : hi - 1] == entry_tag) + lo
    length = buf[cand + 1]
    # Which candidates are entries (of some layout) and, per layout, the indices of its entries among them. The
    # layouts have distinct lengths, so a candidate is an entry of at most one; the entries in record order are
    # then the marked candidates in order (no sort), and an entry's rank among them is its output row.
    is_entry = np.zeros(len(cand), dtype=bool)
    found: list[tuple[NDArrayI64, np.ndarray]] = []  # (indices into cand, records) per layout
    for layout in layouts:
        # Whole entries ([entry tag][length][payload]) gathered in one fancy index per layout; an entry is one
        # of this layout when its length byte and every field tag match.
        size = layout.length + 2
        if len(buf) < size:
            return None
        which = np.flatnonzero((length == layout.length) & (cand <= len(buf) - size))
        # (A void dtype gathers by memcpy; a 2-D uint8 view or the structured dtype itself are several times slower.)
        entries = np.ndarray((len(buf) - size + 1,), dtype=f"V{size}", buffer=data, strides=(1,))[cand[which]]
        tag_at = [offset + 2 for offset, _, _ in layout.fields.values()]
        tags = np.asarray([tag for _, tag, _ in layout.fields.values()], dtype=np.uint8)
        match = (entries.view(np.uint8).reshape(-1, size)[:, tag_at] == tags).all(axis=1)
        if not match.all():  # (usually every candidate matches: no second copy of the entries then)
            which, entries = which[match], entries[match]
        is_entry[which] = True
        found.append((which, entries.view(_entry_dtype(layout))))
    if sum(len(which) for which, _ in found) != total:
        return None
    pos = cand[is_entry] + 2  # payload offsets, in record order
    lengths = length[is_entry].astype(np.int64)  # payload lengths (each entry's length byte is its layout's)
    # Back to back within each parent: the next entry starts right after this one's payload.
    ends = np.cumsum(np.asarray(counts, dtype=np.int64))
    last_of_parent = np.zeros(total, dtype=bool)
    last_of_parent[ends[ends > 0] - 1] = True
    follows = pos[1:] == pos[:-1] + lengths[:-1] + 2
    if not (follows | last_of_parent[:-1]).all():
        return None
    starts = (ends - np.asarray(counts, dtype=np.int64))[np.asarray(counts) > 0]
    if len(starts) != len(firsts):
        return None
    # Each parent's first entry is byte-identical to the lite parse's first element (one vectorised compare).
    first_len = np.fromiter(map(len, firsts), dtype=np.int64, count=len(firsts))
    if not np.array_equal(first_len, lengths[starts]):
        return None
    within = np.arange(int(first_len.sum()), dtype=np.int64) - np.repeat(np.cumsum(first_len) - first_len, first_len)
    if not np.array_equal(buf[np.repeat(pos[starts], first_len) + within], np.frombuffer(b"".join(firsts), np.uint8)):
        return None
    out = np.zeros((len(columns), total), dtype=np.float64)  # one contiguous row per column
    if len(layouts) == 1:
        _fill(out, found[0][1], columns, slice(None))
        return out
    row = np.cumsum(is_entry) - 1  # at each entry's candidate: its rank among the entries
    for which, records in found:
        _fill(out, records, columns, row[which])
    return out


def read_fixed_runs(
    data: bytes,
    entry_tag: int,
    layout: Layout,
    counts: Sequence[int],
    firsts: Sequence[bytes],
    lasts: Sequence[bytes],
    columns: Sequence[str],
    search_from: int = 0,
) -> NDArrayF64 | None:
    """The fields ``columns`` of every entry of a repeated field whose entries all have one ``layout``, or None.

    With one layout every entry is ``layout.length + 2`` bytes, so a parent's entries, back to back, sit at a fixed
    stride from its first one: only that first entry is searched for (one ``data.find`` per parent, from the end of
    the previous parent's entries), instead of :func:`read_repeated`'s scan of every byte for candidates (about
    half the time on the lane points of a real map). The entries are exactly the repeated field when every one
    carries the layout's entry tag, length byte and field tags and each parent's last entry is byte-identical to
    the lite parse's last element (its first one is, by the search); otherwise None.

    Args:
        data, entry_tag, counts, columns, search_from: as :func:`read_repeated`.
        layout: the one layout of every entry.
        firsts, lasts: each parent's first and last entry (payload bytes), for the parents with a non-zero count.

    Returns:
        (len(columns), M) float64 as :func:`read_repeated`, or None (then use :func:`read_repeated`).
    """
    size = layout.length + 2
    nonzero = [count for count in counts if count]
    if len(nonzero) != len(firsts) or len(lasts) != len(firsts) or len(data) < size:
        return None
    head = bytes((entry_tag, layout.length))
    starts: list[int] = []
    end = search_from
    for first, count in zip(firsts, nonzero, strict=True):
        at = data.find(head + first, end)
        if at < 0:
            return None
        starts.append(at)
        end = at + size * count
    if end > len(data):
        return None
    per_parent = np.asarray(nonzero, dtype=np.int64)
    last_of_parent = np.cumsum(per_parent) - 1
    rank = np.arange(int(per_parent.sum()), dtype=np.int64)
    rank -= np.repeat(last_of_parent + 1 - per_parent, per_parent)  # index of each entry within its parent
    at_all = np.repeat(np.asarray(starts, dtype=np.int64), per_parent) + size * rank
    entries = np.ndarray((len(data) - size + 1,), dtype=f"V{size}", buffer=data, strides=(1,))[at_all]
    rows = entries.view(np.uint8).reshape(-1, size)
    tag_at = [0, 1, *(offset + 2 for offset, _, _ in layout.fields.values())]
    tags = np.asarray([entry_tag, layout.length, *(tag for _, tag, _ in layout.fields.values())], dtype=np.uint8)
    if not (rows[:, tag_at] == tags).all():
        return None
    expected_lasts = np.frombuffer(b"".join(lasts), dtype=np.uint8)
    if len(expected_lasts) != len(lasts) * layout.length or not np.array_equal(
        rows[last_of_parent, 2:].reshape(-1), expected_lasts
    ):
        return None
    out = np.zeros((len(columns), len(at_all)), dtype=np.float64)
    _fill(out, entries.view(_entry_dtype(layout)), columns, slice(None))
    return out


def end_of_last(data: bytes, last: bytes) -> int:
    """Byte offset just past the last occurrence of ``last`` in ``data`` (``len(last) - 1`` if none)."""
    return data.rfind(last) + len(last)


def _entry_dtype(layout: Layout) -> np.dtype[np.void]:
    """Structured dtype of a whole entry of ``layout`` (entry tag, length byte, payload): its value fields."""
    names = list(layout.fields)
    return np.dtype(
        {
            "names": names,
            "formats": [layout.fields[name][2] for name in names],
            "offsets": [layout.fields[name][0] + 3 for name in names],  # after the entry tag, length, field tag
            "itemsize": layout.length + 2,
        }
    )


def _fill(out: NDArrayF64, records: np.ndarray, columns: Sequence[str], rows: NDArrayI64 | slice) -> None:
    """``out[c, rows] = records[columns[c]]`` for the columns the records have (the others stay 0)."""
    names = records.dtype.names or ()
    scatter = not isinstance(rows, slice)
    for column, name in enumerate(columns):
        if name in names:
            # A scatter from an unaligned field of another dtype takes numpy's slow casting path: convert first
            # (about twice as fast; f4 -> f8 is exact).
            out[column, rows] = records[name].astype(np.float64) if scatter else records[name]
