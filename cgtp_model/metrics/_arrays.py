"""Array plumbing shared by the metric modules: conversion from numpy/torch, shape checks, aliases.

Torch is never imported here: a tensor is recognised by duck typing (``detach`` and ``cpu``) and
moved to a numpy array, so the metrics package imports without torch installed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from cgtp_data.errors import CgtpError

NDArrayF64 = npt.NDArray[np.float64]
NDArrayBool = npt.NDArray[np.bool_]
NDArrayI64 = npt.NDArray[np.int64]


class MetricInputError(CgtpError, ValueError):
    """An array given to a metric has the wrong shape, dtype or content."""


def as_numpy(x: Any) -> np.ndarray:
    """``x`` (numpy array, torch tensor on any device, list, scalar) as a numpy array, no copy when possible."""
    if hasattr(x, "detach") and hasattr(x, "cpu") and hasattr(x, "numpy"):
        return np.asarray(x.detach().cpu().numpy())
    return np.asarray(x)


def as_float(x: Any, name: str, ndim: int | None = None, last: tuple[int, ...] = ()) -> NDArrayF64:
    """``x`` as float64, checking its number of dimensions and trailing sizes; NaN/inf are rejected."""
    arr = as_numpy(x).astype(np.float64, copy=False)
    _check_shape(arr, name, ndim, last)
    if not np.all(np.isfinite(arr)):
        raise MetricInputError(f"{name}: contains NaN or inf; mask invalid entries instead of setting them to NaN")
    return arr


def as_bool(x: Any, name: str, ndim: int | None = None) -> NDArrayBool:
    """``x`` as a bool array of ``ndim`` dimensions."""
    arr = as_numpy(x)
    if arr.dtype != np.bool_:
        if not np.issubdtype(arr.dtype, np.integer):
            raise MetricInputError(f"{name}: expected a bool (or 0/1 integer) array, got dtype {arr.dtype}")
        arr = arr != 0
    _check_shape(arr, name, ndim, ())
    return arr


def as_int(x: Any, name: str, ndim: int | None = None) -> NDArrayI64:
    """``x`` as an int64 array of ``ndim`` dimensions."""
    arr = as_numpy(x)
    if not np.issubdtype(arr.dtype, np.integer):
        raise MetricInputError(f"{name}: expected an integer array, got dtype {arr.dtype}")
    _check_shape(arr, name, ndim, ())
    return arr.astype(np.int64, copy=False)


def _check_shape(arr: np.ndarray, name: str, ndim: int | None, last: tuple[int, ...]) -> None:
    if ndim is not None and arr.ndim != ndim:
        raise MetricInputError(f"{name}: expected {ndim} dimensions, got shape {arr.shape}")
    if last and tuple(arr.shape[-len(last) :]) != last:
        raise MetricInputError(f"{name}: expected trailing dimensions {last}, got shape {arr.shape}")


def require_shape(arr: np.ndarray, name: str, shape: tuple[int, ...]) -> None:
    """Raise unless ``arr.shape == shape``."""
    if tuple(arr.shape) != tuple(shape):
        raise MetricInputError(f"{name}: expected shape {tuple(shape)}, got {tuple(arr.shape)}")


def nanmean_or_nan(values: np.ndarray) -> float:
    """Mean of the finite entries of ``values``; NaN (without a warning) when there are none."""
    finite = np.isfinite(values)
    if not np.any(finite):
        return float("nan")
    return float(np.mean(values[finite]))


def top_k_by_score(scores: NDArrayF64, k: int | None) -> np.ndarray:
    """(N, k') int64 indices of the ``k`` highest scores per row, descending, stable (first wins ties).

    ``k`` None keeps every column, still in score order. ``k'`` = min(k, K).
    """
    order = np.argsort(-scores, axis=1, kind="stable")
    if k is not None:
        if k < 1:
            raise MetricInputError(f"max_predictions: must be at least 1, got {k}")
        order = order[:, :k]
    return order.astype(np.int64, copy=False)
