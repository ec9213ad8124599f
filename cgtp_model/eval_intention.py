"""The hidden-intention figures of ``cgtp-eval`` on a predictions set (torch-free).

A store made from ``cgtp-synth --kind hidden-*`` scenes carries, per sample, B's latent decision,
its stated probability and the endpoints of the two joint modes (schema v2, docs/synthetic.md).
:func:`intention_metrics` joins predictions with those labels by ``sample_id`` and computes the
metrics of :mod:`cgtp_model.metrics.modes` (mode coverage, coherent top pair and the oracle line);
:func:`intention_metrics_from_predictions` does the same from a ``predictions.parquet`` file of
``cgtp-eval``. A pair's predicted endpoints are the last steps of its trajectories, each agent in its
own frame, like the stored mode endpoints.

Example::

    from cgtp_model.eval_intention import intention_metrics_from_predictions
    report = intention_metrics_from_predictions("runs/cgtp/eval-test/predictions.parquet", "stores/hidden-test")
    report["mode_coverage"]["K=1"], report["coherent_top_pair"], report["oracle"]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow.parquet as pq

from cgtp_data.errors import StoreError
from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.schema import decode_batch
from cgtp_model.metrics.modes import hidden_intention_metrics

LABEL_COLUMNS: Final = ("sample_id", "has_future", "latent_decision", "decision_probability", "mode_endpoint_xy")
DEFAULT_KS: Final = (1, 2, 6)


@dataclass(frozen=True)
class IntentionLabelArrays:
    """The labelled samples of a store, in store order.

    Attributes:
        sample_id: N ids. latent_decision: (N,) bool, B goes. decision_probability: (N,) float64.
        mode_endpoint_xy: (N, 2, 2, 2) float64, metres (mode, agent, xy; each agent in its own frame).
    """

    sample_id: list[str]
    latent_decision: np.ndarray
    decision_probability: np.ndarray
    mode_endpoint_xy: np.ndarray


def read_intention_labels(store: Path | str | FeatureStore) -> IntentionLabelArrays:
    """The samples of ``store`` that carry hidden-intention labels (and a future), streamed by row group."""
    fs = store if isinstance(store, FeatureStore) else FeatureStore(store)
    ids: list[str] = []
    decision, prob, ends = [], [], []
    for arrays in fs.iter_decoded(columns=list(LABEL_COLUMNS)):
        has = np.array([v is not None for v in arrays["latent_decision"].tolist()]) & arrays["has_future"].astype(bool)
        rows = np.flatnonzero(has)
        ids.extend(str(arrays["sample_id"][r]) for r in rows)
        decision.append(np.array([bool(arrays["latent_decision"][r]) for r in rows], dtype=bool))
        prob.append(arrays["decision_probability"][rows].astype(np.float64))
        ends.append(arrays["mode_endpoint_xy"][rows].astype(np.float64))
    return IntentionLabelArrays(
        sample_id=ids,
        latent_decision=np.concatenate(decision) if decision else np.zeros(0, dtype=bool),
        decision_probability=np.concatenate(prob) if prob else np.zeros(0),
        mode_endpoint_xy=np.concatenate(ends) if ends else np.zeros((0, 2, 2, 2)),
    )


def intention_metrics(sample_ids: Sequence[str], traj_a: np.ndarray, traj_b: np.ndarray, score: np.ndarray,
                      labels: IntentionLabelArrays, ks: tuple[int, ...] = DEFAULT_KS) -> dict[str, Any] | None:
    """Mode coverage, coherent top pair and oracle over the predicted samples that have labels.

    Args:
        sample_ids: N ids of the predictions. traj_a, traj_b: (N, K, T, 2) metres, each agent in its own
            frame. score: (N, K). labels: :func:`read_intention_labels` of the store.

    Returns:
        :func:`~cgtp_model.metrics.modes.hidden_intention_metrics`' dict, or None when no predicted
        sample has labels (a store of another kind).
    """
    where = {sid: i for i, sid in enumerate(labels.sample_id)}
    pred_rows = [i for i, sid in enumerate(sample_ids) if sid in where]
    if not pred_rows:
        return None
    label_rows = [where[sample_ids[i]] for i in pred_rows]
    end = np.stack([np.asarray(traj_a)[pred_rows, :, -1], np.asarray(traj_b)[pred_rows, :, -1]], axis=2)
    return hidden_intention_metrics(end, np.asarray(score, dtype=np.float64)[pred_rows],
                                    labels.mode_endpoint_xy[label_rows], labels.latent_decision[label_rows],
                                    labels.decision_probability[label_rows], ks=ks)


def intention_metrics_from_predictions(predictions: Path | str, store: Path | str | FeatureStore,
                                       ks: tuple[int, ...] = DEFAULT_KS) -> dict[str, Any] | None:
    """:func:`intention_metrics` of a ``predictions.parquet`` written by ``cgtp-eval`` on ``store``.

    Raises:
        StoreError: the predictions file lacks the columns ``sample_id``, ``score``, ``traj_a``, ``traj_b``.
    """
    table = pq.read_table(predictions)
    need = ("sample_id", "score", "traj_a", "traj_b")
    missing = [c for c in need if c not in table.column_names]
    if missing:
        raise StoreError(f"{predictions}: predictions table lacks column(s) {missing}")
    arrays = decode_batch(table.select(["score", "traj_a", "traj_b"]))  # nested fixed-size lists to (n, ...) arrays
    return intention_metrics(table.column("sample_id").to_pylist(), arrays["traj_a"], arrays["traj_b"], arrays["score"],
                             read_intention_labels(store), ks)
