"""VectorNet(noGNN) baseline (SPEC section 6): polyline subgraphs and max-pooling, no global graph.

The paper's variant "whose context representations are purely captured by MLP and Max-pooling":
GoINet's local graphs (:class:`~cgtp_model.modules.goinet.LocalGraph`, the same layers and
widths) give each polyline its local feature; **no self-attention** follows. The agent's feature is
[local feature of its own history polyline, max-pool of the local features over all valid polylines
(its O + 1 agent polylines and P lanes)], 2 d_H = 192 wide like VectorNet's ``s_i^X``, so the map and
the other agents still reach the head, through a permutation-invariant max instead of message passing
(decision: without that pool the variant would ignore the context entirely). Head, pairs and loss are
VectorNet's (:class:`~cgtp_model.baselines.vectornet.VectorNetModel`).
"""

from __future__ import annotations

import torch
from torch import nn

from cgtp_data.store.schema import F_A, F_L
from cgtp_model.baselines.vectornet import VectorNetModel
from cgtp_model.modules.goinet import LocalGraph, _extent


class PolylineMaxPool(nn.Module):
    """Local graphs per polyline kind, then [own polyline, max over all polylines] (no attention).

    Args:
        d_h: first-layer half width (16). num_layers: L (3).
    """

    def __init__(self, d_h: int, num_layers: int) -> None:
        super().__init__()
        self.agent_graph = LocalGraph(F_A, d_h, num_layers)
        self.lane_graph = LocalGraph(F_L, d_h, num_layers)

    def forward(self, agent_vectors: torch.Tensor, agent_vectors_valid: torch.Tensor, lane_vectors: torch.Tensor,
                lane_vectors_valid: torch.Tensor) -> torch.Tensor:
        """(N, 2 d_H) per agent; inputs as :meth:`GoINet.forward` (own frame)."""
        _, agent_local = self.agent_graph(agent_vectors, agent_vectors_valid)  # (N, O1, d_H)
        # Lane slots and tail nodes invalid in the whole batch contribute nothing: run on the used block.
        p_used = _extent(lane_vectors_valid.any(dim=2).any(dim=0))
        g_used = _extent(lane_vectors_valid.any(dim=1).any(dim=0))
        lane_valid = lane_vectors_valid[:, :p_used, :g_used]
        _, lane_local = self.lane_graph(lane_vectors[:, :p_used, :g_used], lane_valid)  # (N, P', d_H)
        local = torch.cat([agent_local, lane_local], dim=1)
        valid = torch.cat([agent_vectors_valid.any(-1), lane_valid.any(-1)], dim=1).clone()
        valid[:, 0] = True  # the agent's own polyline always counts (as in GoINet)
        pooled = local.masked_fill(~valid[..., None], torch.finfo(local.dtype).min).amax(dim=1)
        return torch.cat([agent_local[:, 0], pooled], dim=-1)


class VectorNetNoGNNModel(VectorNetModel):
    """VectorNet without the global graph: :class:`PolylineMaxPool` features -> the same regression head."""

    def build_encoder(self) -> nn.Module:
        return PolylineMaxPool(self.config.d_h, self.config.num_graph_layers)

    def agent_features(self, agent_vectors: torch.Tensor, agent_vectors_valid: torch.Tensor,
                       lane_vectors: torch.Tensor, lane_vectors_valid: torch.Tensor) -> torch.Tensor:
        feature: torch.Tensor = self.encoder(agent_vectors, agent_vectors_valid, lane_vectors, lane_vectors_valid)
        return feature
