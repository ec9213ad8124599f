"""Helpers for arrays of planar vectors, ``(..., 2)`` float: the hot paths' replacements for axis reductions.

``(v * v).sum(axis=-1)`` over a last axis of length 2 costs several times more than two column products
and one addition (numpy's reduction machinery per row); the results are the same bit for bit, because
both add the same two non-negative products.
"""

from __future__ import annotations

import numpy as np


def squared_norm(v: np.ndarray) -> np.ndarray:
    """``(...)`` squared lengths of the ``(..., 2)`` vectors ``v`` (units of ``v`` squared)."""
    x, y = v[..., 0], v[..., 1]
    return x * x + y * y


def norm(v: np.ndarray) -> np.ndarray:
    """``(...)`` lengths of the ``(..., 2)`` vectors ``v``: ``sqrt`` of :func:`squared_norm` (not ``hypot``)."""
    return np.sqrt(squared_norm(v))
