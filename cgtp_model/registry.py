"""The trainable models by name: what ``cgtp-train --model`` builds and a checkpoint rebuilds.

This module sits *above* the model and the baselines: ``cgtp_model.model`` (CGTP) and
``cgtp_model.baselines`` (TNT built from CGTP's parts, the regression baselines built on
``cgtp_model.losses`` and the modules) never import it, so the package has no import cycle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeAlias

from cgtp_data.store.schema import StoreDims
from cgtp_model.baselines.lstm_ed import LSTMEDModel
from cgtp_model.baselines.regression import MarginalRegressionModel
from cgtp_model.baselines.tnt import TNTModel
from cgtp_model.baselines.vectornet import VectorNetModel
from cgtp_model.baselines.vectornet_nognn import VectorNetNoGNNModel
from cgtp_model.config import LossConfig, ModelConfig, ModelName
from cgtp_model.model import CGTPModel

TrainableModel: TypeAlias = CGTPModel | MarginalRegressionModel
"""What ``cgtp-train`` trains: ``forward`` (teacher-forced outputs for the losses) and ``predict``."""

MODEL_CLASSES: dict[ModelName, Callable[[StoreDims, ModelConfig, LossConfig], TrainableModel]] = {
    ModelName.CGTP: CGTPModel,
    ModelName.TNT: TNTModel,
    ModelName.LSTM_ED: LSTMEDModel,
    ModelName.VECTORNET_NOGNN: VectorNetNoGNNModel,
    ModelName.VECTORNET: VectorNetModel,
}


def build_model(name: str, dims: StoreDims, config: ModelConfig, loss: LossConfig) -> TrainableModel:
    """The trainable model named ``name`` (a :class:`~cgtp_model.config.ModelName` value).

    Raises:
        ValueError: unknown name (the message lists the known ones).
    """
    try:
        key = ModelName(name)
    except ValueError as exc:
        raise ValueError(f"unknown model {name!r}; choose one of {[m.value for m in ModelName]}") from exc
    return MODEL_CLASSES[key](dims, config, loss)
