"""Moving points between the two agents' frames, in torch (the paper's phi_A, phi_B).

``world_to_agent = (ox, oy, angle)`` with ``p_agent = R(angle) (p_world - o)`` (see
``cgtp_data.store.schema.AgentFeatures``). From frame s to frame d:
``p_d = R(a_d - a_s) p_s + R(a_d) (o_s - o_d)``; the transform is formed in float64 (world
coordinates are large) and applied in the points' dtype.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class FrameTransform:
    """p_dst = p_src @ rotation^T + translation, batched.

    Attributes:
        rotation: (B, 2, 2) float32. translation: (B, 2) float32, metres.
    """

    rotation: torch.Tensor
    translation: torch.Tensor

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """(B, ..., 2) points in the source frame -> the destination frame (same shape)."""
        b = points.shape[0]
        flat = points.reshape(b, -1, 2)
        out = torch.einsum("bij,bnj->bni", self.rotation.to(points.dtype), flat) + self.translation.to(
            points.dtype
        )[:, None, :]
        return out.reshape(points.shape)

    def repeat_interleave(self, repeats: int) -> FrameTransform:
        """Each sample's transform repeated ``repeats`` times (rows b*repeats .. b*repeats+repeats-1)."""
        return FrameTransform(self.rotation.repeat_interleave(repeats, 0),
                              self.translation.repeat_interleave(repeats, 0))


def _rot(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def frame_transform(src_world_to_agent: torch.Tensor, dst_world_to_agent: torch.Tensor) -> FrameTransform:
    """The transform from frame ``src`` to frame ``dst``; both (B, 3) float64 world_to_agent."""
    src = src_world_to_agent.double()
    dst = dst_world_to_agent.double()
    rotation = _rot(dst[:, 2] - src[:, 2])
    translation = torch.einsum("bij,bj->bi", _rot(dst[:, 2]), src[:, :2] - dst[:, :2])
    return FrameTransform(rotation.float(), translation.float())


def agent_to_world(points: torch.Tensor, world_to_agent: torch.Tensor) -> torch.Tensor:
    """(B, ..., 2) agent-frame points -> world (float64), ``p_world = R(-angle) p + o``."""
    w = world_to_agent.double()
    b = points.shape[0]
    flat = points.double().reshape(b, -1, 2)
    out = torch.einsum("bij,bnj->bni", _rot(-w[:, 2]), flat) + w[:, None, :2]
    return out.reshape(points.shape)
