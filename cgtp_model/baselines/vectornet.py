"""VectorNet baseline (SPEC section 6): polyline subgraphs + the global self-attention graph, then a
trajectory regression head per agent.

The context encoder is CGTP's own GoINet (:class:`~cgtp_model.modules.goinet.GoINet`), which *is*
VectorNet's hierarchy: a local graph (L layers, LayerNorm, ReLU, max-pool over the other nodes) and a
max-pool per polyline, over the agent's O + 1 agent polylines and P lanes, then one self-attention
layer over the polyline features. The agent's feature is ``s_i^X`` = [local, global] feature of its
own history polyline (2 d_H = 192), as VectorNet decodes from the target agent's global-graph node.

Head (:class:`MultiModalMLPHead`): a 3-layer MLP (``mlp_hidden`` units, like the CGPNet heads) whose
shared trunk feeds one output layer for the M x T x 2 positions (times ``position_scale_m``, float32
under autocast) and one for the M mode logits. Each agent is encoded in its own frame with its own
context; the two agents' predictions do not depend on each other's future (marginal, as in the
paper). Pairs, scores and the winner-takes-all loss: :mod:`cgtp_model.baselines.regression`.
:class:`~cgtp_model.baselines.vectornet_nognn.VectorNetNoGNNModel` swaps the encoder for the local
graphs and a max-pool, without the attention.
"""

from __future__ import annotations

import torch
from torch import nn

from cgtp_data.store.schema import F_A, F_L, StoreDims
from cgtp_model.baselines.regression import MarginalRegressionModel, cat_agents
from cgtp_model.config import LossConfig, ModelConfig
from cgtp_model.data import PairBatch
from cgtp_model.modules.goinet import GoINet
from cgtp_model.modules.gtfnet import fp32_linear


class MultiModalMLPHead(nn.Module):
    """Feature (N, F) -> M trajectories (N, M, T, 2) and their log-probabilities (N, M).

    Args:
        in_features: F. hidden: MLP width. num_modes: M. num_steps: T. scale_m: output multiplier.
    """

    def __init__(self, in_features: int, hidden: int, num_modes: int, num_steps: int, scale_m: float) -> None:
        super().__init__()
        self.num_modes, self.num_steps, self.scale = num_modes, num_steps, scale_m
        self.trunk = nn.Sequential(nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.traj_out = nn.Linear(hidden, num_modes * num_steps * 2)
        self.score_out = nn.Linear(hidden, num_modes)

    def forward(self, feature: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(feature)
        traj = fp32_linear(self.traj_out, h).view(-1, self.num_modes, self.num_steps, 2) * self.scale
        return traj, torch.log_softmax(fp32_linear(self.score_out, h), dim=-1)


class VectorNetModel(MarginalRegressionModel):
    """VectorNet with the global graph: GoINet's ``s_i^X`` -> :class:`MultiModalMLPHead` per agent."""

    def __init__(self, dims: StoreDims, config: ModelConfig, loss: LossConfig) -> None:
        super().__init__(dims, config, loss)
        self.encoder = self.build_encoder()
        self.head = MultiModalMLPHead(2 * config.d_big_h, config.mlp_hidden, self.num_modes, dims.t_fut,
                                      self.scale)

    def build_encoder(self) -> nn.Module:
        """The context encoder; its output (see :meth:`agent_features`) is 2 d_H wide."""
        return GoINet(F_A, F_L, self.config.d_h, self.config.num_graph_layers, self.config.position_scale_m)

    def agent_features(self, agent_vectors: torch.Tensor, agent_vectors_valid: torch.Tensor,
                       lane_vectors: torch.Tensor, lane_vectors_valid: torch.Tensor) -> torch.Tensor:
        """(N, 2 d_H) feature of each agent's own polyline (shapes as :meth:`GoINet.forward`)."""
        encoding = self.encoder(agent_vectors, agent_vectors_valid, lane_vectors, lane_vectors_valid)
        return encoding.history_feature

    def agent_modes(self, batch: PairBatch) -> tuple[torch.Tensor, torch.Tensor]:
        feature = self.agent_features(cat_agents(batch, "agent_vectors"), cat_agents(batch, "agent_vectors_valid"),
                                      cat_agents(batch, "lane_vectors"), cat_agents(batch, "lane_vectors_valid"))
        traj, log_prob = self.head(feature)
        return traj, log_prob
