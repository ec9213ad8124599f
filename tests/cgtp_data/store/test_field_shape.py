"""Schema v3: every fixed-shape field is one flat list whose shape is in its metadata, and decodes to that shape."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from cgtp_data.errors import SchemaMismatchError
from cgtp_data.store.schema import StoreDims, agent_struct_type, decode_batch, field_shape, sample_schema

pytestmark = pytest.mark.unit

DIMS = StoreDims(t_obs=7, t_fut=5, num_others=3, num_lanes=2, goals_per_lane=4)


def test_every_fixed_shape_field_is_flat_with_its_shape() -> None:
    agent = agent_struct_type(DIMS)
    shapes = {f.name: field_shape(f) for f in agent if pa.types.is_fixed_size_list(f.type)}
    assert shapes["agent_vectors"] == (4, 6, 7) and shapes["goal_xy"] == (8, 2) and shapes["history_valid"] == (7,)
    for f in agent:
        if pa.types.is_fixed_size_list(f.type):
            assert not pa.types.is_fixed_size_list(f.type.value_type), f.name  # one level only
            assert f.type.list_size == int(np.prod(field_shape(f)))
    top = sample_schema(DIMS)
    assert field_shape(top.field("mode_endpoint_xy")) == (2, 2, 2) and field_shape(top.field("sample_id")) == ()


def test_a_nested_list_without_metadata_has_its_nested_sizes() -> None:
    assert field_shape(pa.field("p", pa.list_(pa.list_(pa.float32(), 3), 5))) == (5, 3)


@pytest.mark.parametrize("meta", [b"[3, 3]", b"not json", b"[2, \"x\"]"], ids=["wrong-product", "not-json", "not-int"])
def test_bad_shape_metadata_is_refused(meta: bytes) -> None:
    f = pa.field("goal_xy", pa.list_(pa.float32(), 8), metadata={b"cgtp.shape": meta})
    with pytest.raises(SchemaMismatchError, match="goal_xy"):
        field_shape(f)


def test_decode_reshapes_row_major() -> None:
    values = np.arange(2 * 8 * 2, dtype=np.float32).reshape(2, 8, 2)  # 2 rows of (8, 2)
    f = pa.field("goal_xy", pa.list_(pa.float32(), 16), metadata={b"cgtp.shape": b"[8, 2]"})
    arr = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), 16)
    batch = pa.RecordBatch.from_arrays([arr], schema=pa.schema([f]))
    out = decode_batch(batch)["goal_xy"]
    assert out.shape == (2, 8, 2) and out[1, 3, 1] == values[1, 3, 1] == 23.0
    np.testing.assert_array_equal(out, values)
