"""Numpy array aliases used across the project (shape, unit and frame go in docstrings)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

NDArrayF64 = npt.NDArray[np.float64]
NDArrayF32 = npt.NDArray[np.float32]
NDArrayI64 = npt.NDArray[np.int64]
NDArrayI32 = npt.NDArray[np.int32]
NDArrayBool = npt.NDArray[np.bool_]
NDArrayU8 = npt.NDArray[np.uint8]
