"""``vec2``: the same numbers as the axis reductions it replaces, for any leading shape."""

from __future__ import annotations

import numpy as np
import pytest

from cgtp_data.vec2 import norm, squared_norm

pytestmark = pytest.mark.unit


def test_known_answers_and_leading_shapes() -> None:
    v = np.array([[[3.0, 4.0], [-5.0, 12.0]], [[0.0, -0.0], [1e-200, 1e-200]]])
    np.testing.assert_array_equal(squared_norm(v), [[25.0, 169.0], [0.0, 0.0]])  # 1e-400 underflows
    np.testing.assert_array_equal(norm(v[0]), [5.0, 13.0])
    assert squared_norm(np.zeros((0, 2))).shape == (0,)


def test_bit_identical_to_the_reduction() -> None:
    rng = np.random.default_rng(7)
    v = rng.normal(scale=[1e-3, 1e4], size=(5000, 2)) * rng.choice([1.0, -1.0], size=(5000, 2))
    np.testing.assert_array_equal(squared_norm(v), (v * v).sum(axis=1))
    np.testing.assert_array_equal(norm(v), np.sqrt((v * v).sum(axis=1)))
    f = v.astype(np.float32)
    assert squared_norm(f).dtype == np.float32
    np.testing.assert_array_equal(squared_norm(f), (f * f).sum(axis=1))
