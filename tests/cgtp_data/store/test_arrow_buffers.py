"""The buffer-built Arrow arrays equal what ``pa.array`` builds, and building them never imports pandas."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest

from cgtp_data.errors import SchemaMismatchError
from cgtp_data.store.arrow_buffers import (
    bool_array,
    dictionary_string_array,
    leaf_array,
    numeric_array,
    numpy_view,
    string_array,
)

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(
    ("values", "arrow_type"),
    [
        (np.array([[1.5, -2.25], [3.0, 1e-8]], dtype=np.float32), pa.float32()),
        (np.array([0.1, 2.0 / 3.0, -7.0]), pa.float32()),  # float64 rounded to float32
        (np.array([0.1, 2.0 / 3.0]), pa.float64()),
        (np.array([-1, 0, 2**40], dtype=np.int64), pa.int64()),
        (np.array([3, -4, 7], dtype=np.int64), pa.int32()),
        (np.array([0, 9, 255], dtype=np.int64), pa.uint8()),
    ],
    ids=["f32", "f64-to-f32", "f64", "i64", "i64-to-i32", "i64-to-u8"],
)
def test_numeric_equals_pa_array(values: np.ndarray, arrow_type: pa.DataType) -> None:
    got = numeric_array(values, arrow_type)
    assert got.type == arrow_type
    assert got.equals(pa.array(values.reshape(-1), type=arrow_type))


def test_numeric_nulls_equal_pa_array() -> None:
    values = np.array([1.0, 0.0, 3.5, 0.0, -2.0, 0.0, 7.0, 8.0, 9.0], dtype=np.float32)
    valid = np.array([True, False, True, False, True, False, True, True, True])
    got = numeric_array(values, pa.float32(), valid)
    want = pa.array([v if ok else None for v, ok in zip(values.tolist(), valid, strict=True)], type=pa.float32())
    assert got.null_count == 3
    assert got.equals(want)


def test_integer_that_does_not_fit_is_refused() -> None:
    with pytest.raises(SchemaMismatchError, match="do not fit int8"):
        numeric_array(np.array([1, 300]), pa.int8())
    with pytest.raises(SchemaMismatchError, match="do not fit"):
        numeric_array(np.array([1.5]), pa.int32())
    with pytest.raises(SchemaMismatchError, match="not numbers"):
        numeric_array(np.array(["a"]), pa.float32())


def test_bools_across_a_byte_boundary() -> None:
    rng = np.random.default_rng(3)
    values = rng.random((3, 7)) > 0.4  # 21 values: three bytes, the last partly used
    valid = rng.random(21) > 0.3
    got = bool_array(values, valid)
    flat = values.reshape(-1).tolist()
    want = pa.array([v if ok else None for v, ok in zip(flat, valid, strict=True)], type=pa.bool_())
    assert got.equals(want)
    assert bool_array(values).equals(pa.array(flat, type=pa.bool_()))


def test_strings_with_unicode_and_nulls() -> None:
    values = ["", "AV", None, "Zürich-東京", "x" * 300]
    assert string_array(values).equals(pa.array(values, type=pa.string()))
    with pytest.raises(SchemaMismatchError, match="string expected"):
        string_array(["a", 3])  # type: ignore[list-item]


def test_ascii_strings_take_the_joined_path_and_equal_pa_array() -> None:
    values = ["", "AV", "x" * 300, "00000000-0000-0000-0000-000000044142", "a"]
    got = string_array(values)
    assert got.equals(pa.array(values, type=pa.string())) and got.null_count == 0
    assert string_array(["ab", "c"]).to_pylist() == ["ab", "c"]  # offsets of unequal lengths
    with pytest.raises(SchemaMismatchError, match="string expected"):
        string_array(["a", b"b"])  # type: ignore[list-item]


def test_dictionary_in_first_appearance_order() -> None:
    values = ["val", "train", "val", "test", "train"]
    arrow_type = pa.dictionary(pa.int32(), pa.string())
    got = dictionary_string_array(values, arrow_type)
    want = pa.array(values, type=arrow_type)
    assert got.type == arrow_type
    assert got.dictionary.to_pylist() == ["val", "train", "test"] == want.dictionary.to_pylist()
    assert got.equals(want)
    with pytest.raises(SchemaMismatchError):
        dictionary_string_array(["a", None], arrow_type)  # type: ignore[list-item]


def test_leaf_array_object_strings() -> None:
    ids = np.empty((2, 3), dtype=object)
    ids[:] = [["7", "", "12"], ["AV", "3", ""]]
    assert leaf_array(ids, pa.string()).to_pylist() == ["7", "", "12", "AV", "3", ""]


def test_building_a_batch_does_not_import_pandas() -> None:
    """The first ``pa.array`` of a worker used to import pandas: 0.4-0.8 s of CPU per worker."""
    code = (
        "import sys\n"
        "from cgtp_data.config import FeatureConfig\n"
        "from cgtp_data.features.sample import build_sample\n"
        "from cgtp_data.store.schema import sample_schema, samples_to_record_batch\n"
        "from tests.cgtp_data.store.fakes import make_scene\n"
        "cfg = FeatureConfig()\n"
        "samples = [build_sample(make_scene(f's{i}', i, f's{i}.txt', cfg.t_obs, cfg.t_fut), cfg) for i in range(3)]\n"
        "batch = samples_to_record_batch(samples, sample_schema(cfg.store_dims()))\n"
        "assert batch.num_rows == 3\n"
        "print('pandas' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_numpy_view_of_slices_chunks_and_dictionaries() -> None:
    values = np.arange(20, dtype=np.float64) * 0.5
    arr = pa.array(values)
    np.testing.assert_array_equal(numpy_view(arr.slice(7, 9)), values[7:16])  # offset into the buffer
    bits = np.random.default_rng(1).random(21) > 0.5
    np.testing.assert_array_equal(numpy_view(pa.array(bits).slice(3, 13)), bits[3:16])  # offset inside a byte
    chunked = pa.chunked_array([pa.array([1, 2], type=pa.int32()), pa.array([3], type=pa.int32())])
    np.testing.assert_array_equal(numpy_view(chunked), [1, 2, 3])
    codes = numpy_view(pa.array(["b", "a", "b"], type=pa.dictionary(pa.int32(), pa.string())))
    np.testing.assert_array_equal(codes, [0, 1, 0])
    with_null = numpy_view(pa.array([1.0, None, 3.0]))
    assert with_null[0] == 1.0 and np.isnan(with_null[1])  # nulls: the to_numpy fallback
