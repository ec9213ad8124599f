"""Read one sample's predicted pairs from a predictions Parquet file (written by ``cgtp-eval``).

The file holds one row per sample (column names below; see docs/shards.md):

- ``sample_id``: string, the store's sample id;
- ``traj_a``: M x T x 2 float, A's predicted trajectories, metres, A's frame;
- ``traj_b``: M x T x 2 float, B's predicted trajectories, metres, B's frame;
- ``score``: M float, the joint score of each pair (higher is better);
- ``valid``: M bool, optional (all True when absent).

Nested lists may be fixed-size or variable lists; M and T may differ from the store's T_fut.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from cgtp_data.errors import SchemaMismatchError
from cgtp_data.viz.sample_plot import PredictedPairs

PRED_SAMPLE_ID: Final = "sample_id"
PRED_TRAJ_A: Final = "traj_a"
PRED_TRAJ_B: Final = "traj_b"
PRED_SCORE: Final = "score"
PRED_VALID: Final = "valid"
REQUIRED_COLUMNS: Final = (PRED_SAMPLE_ID, PRED_TRAJ_A, PRED_TRAJ_B, PRED_SCORE)


def read_predictions(path: Path | str, sample_id: str) -> PredictedPairs | None:
    """The predicted pairs of ``sample_id`` in the file at ``path``, or None if it has no row for it.

    Raises:
        SchemaMismatchError: not a Parquet file, a required column is missing, or the arrays do not have
            matching shapes.
    """
    path = Path(path)
    try:
        pf = pq.ParquetFile(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise SchemaMismatchError(f"{path}: not a Parquet file ({exc}); --predictions wants the "
                                  "predictions.parquet that cgtp-eval writes") from exc
    names = pf.schema_arrow.names
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise SchemaMismatchError(f"{path}: predictions file lacks column(s) {missing}; it needs {REQUIRED_COLUMNS}")
    columns = [c for c in (*REQUIRED_COLUMNS, PRED_VALID) if c in names]
    for g in range(pf.metadata.num_row_groups):
        ids = pf.read_row_group(g, columns=[PRED_SAMPLE_ID]).column(PRED_SAMPLE_ID)
        hit = pc.index(ids, pa.scalar(sample_id, ids.type)).as_py()
        if hit is None or hit < 0:
            continue
        row = pf.read_row_group(g, columns=columns).slice(hit, 1).to_pylist()[0]
        traj_a = np.asarray(row[PRED_TRAJ_A], dtype=np.float64)
        traj_b = np.asarray(row[PRED_TRAJ_B], dtype=np.float64)
        score = np.asarray(row[PRED_SCORE], dtype=np.float64).reshape(-1)
        m = len(score)
        if traj_a.ndim != 3 or traj_a.shape[0] != m or traj_a.shape[2] != 2 or traj_b.shape != traj_a.shape:
            raise SchemaMismatchError(
                f"{path}: sample {sample_id!r}: traj_a {traj_a.shape} and traj_b {traj_b.shape} must both be"
                f" (M, T, 2) with M = {m} scores"
            )
        valid = np.asarray(row[PRED_VALID], dtype=bool) if PRED_VALID in row else np.ones(m, dtype=bool)
        return PredictedPairs(traj_a, traj_b, score, valid & np.isfinite(score))
    return None
