"""VectorNet(noGNN) baseline (SPEC section 6): polyline subgraphs and max-pooling, no global graph.

The paper's variant "whose context representations are purely captured by MLP and Max-pooling":
GoINet's input scaling and local graphs (:class:`~cgtp_model.modules.goinet.PolylineEncoder`, the
same code, layers and widths) give each polyline its local feature; **no self-attention** follows.
The agent's feature is [local feature of its own history polyline, max-pool of the local features
over all valid polylines (its O + 1 agent polylines and P lanes)], 2 d_H = 192 wide like VectorNet's
``s_i^X``, so the map and the other agents still reach the head, through a permutation-invariant max
instead of message passing (decision: without that pool the variant would ignore the context
entirely). Head, pairs and loss are VectorNet's (:class:`~cgtp_model.baselines.vectornet.VectorNetModel`).
"""

from __future__ import annotations

import torch
from torch import nn

from cgtp_data.store.schema import F_A, F_L
from cgtp_model.baselines.vectornet import VectorNetModel
from cgtp_model.modules.goinet import PolylineEncoder


class PolylineMaxPool(PolylineEncoder):
    """GoINet's input scaling and local graphs, then [own polyline, max over all polylines] (no attention).

    Args:
        d_h: first-layer half width (16). num_layers: L (3). position_scale_m: input scaling, as GoINet's.
    """

    def __init__(self, d_h: int, num_layers: int, position_scale_m: float) -> None:
        super().__init__(F_A, F_L, d_h, num_layers, position_scale_m)

    def forward(self, agent_vectors: torch.Tensor, agent_vectors_valid: torch.Tensor, lane_vectors: torch.Tensor,
                lane_vectors_valid: torch.Tensor) -> torch.Tensor:
        """(N, 2 d_H) per agent; inputs as :meth:`GoINet.forward` (own frame, metres)."""
        poly = self.polylines(agent_vectors, agent_vectors_valid, lane_vectors, lane_vectors_valid)
        local = poly.local  # (N, O1 + P, d_H)
        pooled = local.masked_fill(~poly.valid[..., None], torch.finfo(local.dtype).min).amax(dim=1)
        return torch.cat([local[:, 0], pooled], dim=-1)


class VectorNetNoGNNModel(VectorNetModel):
    """VectorNet without the global graph: :class:`PolylineMaxPool` features -> the same regression head."""

    def build_encoder(self) -> nn.Module:
        return PolylineMaxPool(self.config.d_h, self.config.num_graph_layers, self.config.position_scale_m)

    def agent_features(self, agent_vectors: torch.Tensor, agent_vectors_valid: torch.Tensor,
                       lane_vectors: torch.Tensor, lane_vectors_valid: torch.Tensor) -> torch.Tensor:
        feature: torch.Tensor = self.encoder(agent_vectors, agent_vectors_valid, lane_vectors, lane_vectors_valid)
        return feature
