"""Arrow arrays to and from numpy buffers, without ``pyarrow.array`` or ``Array.to_numpy``.

Why: ``pyarrow.array(...)`` on Python or numpy data and ``Array.to_numpy()`` import pandas the first
time they run (pyarrow's pandas shim), which costs 0.4-0.8 s of CPU in every worker process, for
every dataset (readers call ``to_numpy``, the shard conversion calls ``pa.array``). Building arrays
from buffers (``pa.Array.from_buffers``) and viewing buffers with ``np.frombuffer``
(:func:`numpy_view`) never touch pandas; building also skips pyarrow's type inference. The arrays
are the same as ``pa.array`` gives (same values, same validity, dictionaries in order of first
appearance); ``tests/cgtp_data/store/test_arrow_buffers.py`` checks that against ``pa.array`` for
every kind used by the schema.

Only what the shard schema needs is here: fixed-width numbers, booleans, strings, string
dictionaries, each optionally with nulls. Nested fixed-size lists are built by the schema module on
top of these leaves.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from cgtp_data.errors import SchemaMismatchError

_NUMPY_DTYPE: dict[pa.DataType, np.dtype] = {
    pa.float32(): np.dtype(np.float32),
    pa.float64(): np.dtype(np.float64),
    pa.int8(): np.dtype(np.int8),
    pa.int16(): np.dtype(np.int16),
    pa.int32(): np.dtype(np.int32),
    pa.int64(): np.dtype(np.int64),
    pa.uint8(): np.dtype(np.uint8),
    pa.uint16(): np.dtype(np.uint16),
    pa.uint32(): np.dtype(np.uint32),
    pa.uint64(): np.dtype(np.uint64),
}


def _validity(valid: np.ndarray | None) -> tuple[pa.Buffer | None, int]:
    """(bitmap buffer or None, null count) of a (n,) bool mask, True = present."""
    if valid is None:
        return None, 0
    nulls = int(valid.size - np.count_nonzero(valid))
    if nulls == 0:
        return None, 0
    return pa.py_buffer(np.packbits(valid, bitorder="little")), nulls


def numeric_array(values: np.ndarray, arrow_type: pa.DataType, valid: np.ndarray | None = None) -> pa.Array:
    """A flat numeric array of ``arrow_type`` from any-shaped numeric ``values`` (flattened, C order).

    Floats are converted as ``pa.array`` converts them (float64 to float32 rounds). Integers must
    fit the target type exactly; ``valid`` (same size, bool) marks nulls, whose values are ignored.

    Raises:
        SchemaMismatchError: not numeric, or an integer that does not fit ``arrow_type``.
    """
    dtype = _NUMPY_DTYPE.get(arrow_type)
    if dtype is None:
        raise TypeError(f"numeric_array: unsupported Arrow type {arrow_type}")
    src = np.asarray(values)
    if src.dtype.kind not in "biuf":
        raise SchemaMismatchError(f"values of dtype {src.dtype} are not numbers ({arrow_type} expected)")
    flat = np.ascontiguousarray(src.reshape(-1), dtype=dtype)
    if dtype.kind in "iu" and src.dtype != dtype:
        check = src.reshape(-1) if valid is None else src.reshape(-1)[valid.reshape(-1)]
        kept = flat if valid is None else flat[valid.reshape(-1)]
        if src.dtype.kind == "f" or not np.array_equal(kept.astype(src.dtype), check):
            raise SchemaMismatchError(f"integer values of dtype {src.dtype} do not fit {arrow_type}")
    bitmap, nulls = _validity(None if valid is None else np.asarray(valid, dtype=bool).reshape(-1))
    return pa.Array.from_buffers(arrow_type, flat.size, [bitmap, pa.py_buffer(flat)], null_count=nulls)


def bool_array(values: np.ndarray, valid: np.ndarray | None = None) -> pa.Array:
    """A flat boolean array from any-shaped ``values`` (flattened, C order); ``valid`` marks nulls."""
    flat = np.asarray(values).reshape(-1)
    if flat.dtype != np.bool_:
        if flat.dtype.kind not in "biu":
            raise SchemaMismatchError(f"values of dtype {flat.dtype} are not booleans")
        flat = flat != 0
    bitmap, nulls = _validity(None if valid is None else np.asarray(valid, dtype=bool).reshape(-1))
    data = pa.py_buffer(np.packbits(flat, bitorder="little"))
    return pa.Array.from_buffers(pa.bool_(), flat.size, [bitmap, data], null_count=nulls)


def string_array(values: Sequence[str | None]) -> pa.Array:
    """A ``pa.string()`` array; None entries are nulls.

    Raises:
        SchemaMismatchError: an entry that is neither a str nor None.
    """
    n = len(values)
    if n and set(map(type, values)) == {str}:
        joined = "".join(values)  # type: ignore[arg-type]  # every entry is a str
        if joined.isascii():  # one byte per character: the lengths are the strings' own
            offsets = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(np.fromiter(map(len, values), dtype=np.int64, count=n), out=offsets[1:])  # type: ignore[arg-type]
            if offsets[-1] > np.iinfo(np.int32).max:
                raise SchemaMismatchError("more than 2 GiB of string data in one batch")
            data = pa.py_buffer(joined.encode("ascii"))
            return pa.Array.from_buffers(pa.string(), n, [None, pa.py_buffer(offsets.astype(np.int32)), data])
    encoded = []
    valid = np.ones(n, dtype=bool)
    for i, v in enumerate(values):
        if v is None:
            valid[i] = False
            encoded.append(b"")
        elif isinstance(v, str):
            encoded.append(v.encode("utf-8"))
        else:
            raise SchemaMismatchError(f"string expected, got {type(v).__name__} {v!r}")
    offsets = np.zeros(n + 1, dtype=np.int32)
    if n:
        lengths = np.fromiter(map(len, encoded), dtype=np.int64, count=n)
        total = np.cumsum(lengths)
        if total[-1] > np.iinfo(np.int32).max:
            raise SchemaMismatchError("more than 2 GiB of string data in one batch")
        offsets[1:] = total
    bitmap, nulls = _validity(valid)
    buffers = [bitmap, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))]
    return pa.Array.from_buffers(pa.string(), n, buffers, null_count=nulls)


def dictionary_string_array(values: Sequence[str], arrow_type: pa.DictionaryType) -> pa.Array:
    """A dictionary-encoded string array of ``arrow_type``, dictionary in order of first appearance."""
    codes: dict[str, int] = {}
    indices = np.fromiter((codes.setdefault(v, len(codes)) for v in values), dtype=np.int64, count=len(values))
    for v in codes:
        if not isinstance(v, str):
            raise SchemaMismatchError(f"string expected, got {type(v).__name__} {v!r}")
    index_array = numeric_array(indices, arrow_type.index_type)
    return pa.DictionaryArray.from_arrays(index_array, string_array(list(codes)))


def leaf_array(values: np.ndarray | Sequence[object], arrow_type: pa.DataType,
               valid: np.ndarray | None = None) -> pa.Array:
    """A flat array of the leaf type ``arrow_type`` (numeric, bool, string or string dictionary).

    ``values`` is a numpy array (numbers, booleans, or an object array of strings) or a sequence;
    nulls only through ``valid`` for numbers and booleans, and as None entries for strings.
    """
    if pa.types.is_boolean(arrow_type):
        return bool_array(np.asarray(values), valid)
    if pa.types.is_string(arrow_type):
        flat = values.reshape(-1).tolist() if isinstance(values, np.ndarray) else list(values)
        return string_array(flat)  # type: ignore[arg-type]  # entries checked there
    if pa.types.is_dictionary(arrow_type):
        flat = values.reshape(-1).tolist() if isinstance(values, np.ndarray) else list(values)
        return dictionary_string_array(flat, arrow_type)  # type: ignore[arg-type]  # entries checked there
    return numeric_array(np.asarray(values), arrow_type, valid)


def numpy_view(array: pa.Array | pa.ChunkedArray) -> np.ndarray[Any, Any]:
    """(n,) numpy values of a primitive Arrow array without nulls: a zero-copy, read-only view where possible.

    Numbers are viewed in place; booleans are unpacked (a copy); a dictionary array gives its
    indices; a chunked array with more than one chunk is combined first (a copy). Anything else
    (strings, nested types, arrays with nulls) falls back to ``Array.to_numpy``, which may import
    pandas.
    """
    if isinstance(array, pa.ChunkedArray):
        array = array.chunk(0) if array.num_chunks == 1 else array.combine_chunks()
    if pa.types.is_dictionary(array.type):
        array = array.indices
    n = len(array)
    if array.null_count == 0:
        if pa.types.is_boolean(array.type):
            data = array.buffers()[1]
            bits = np.frombuffer(data, dtype=np.uint8) if data is not None else np.zeros(0, dtype=np.uint8)
            first = array.offset
            return np.unpackbits(bits, count=first + n, bitorder="little")[first:].astype(bool)
        dtype = _NUMPY_DTYPE.get(array.type)
        if dtype is not None:
            data = array.buffers()[1]
            if n == 0 or data is None:
                return np.zeros(0, dtype=dtype)
            return np.frombuffer(data, dtype=dtype, count=n, offset=array.offset * dtype.itemsize)
    return np.asarray(array.to_numpy(zero_copy_only=False))
