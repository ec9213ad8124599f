"""Label-derived tensors shared by the model's teacher forcing and the losses."""

from __future__ import annotations

import torch

from cgtp_model.modules.frames import FrameTransform


def nearest_candidates(goal_xy: torch.Tensor, goal_valid: torch.Tensor, point_xy: torch.Tensor,
                       count: int) -> torch.Tensor:
    """Indices of the ``count`` valid candidates nearest to ``point_xy``.

    Args:
        goal_xy: (B, K, 2). goal_valid: (B, K). point_xy: (B, 2), same frame, metres.

    Returns:
        (B, count) int64, nearest first (invalid candidates only where fewer are valid).
    """
    dist = torch.linalg.vector_norm(goal_xy - point_xy[:, None, :], dim=-1)
    dist = dist.masked_fill(~goal_valid, float("inf"))
    return dist.topk(min(count, dist.shape[1]), dim=1, largest=False).indices


def joint_target(cand_a: torch.Tensor, valid_a: torch.Tensor, cand_b: torch.Tensor, valid_b: torch.Tensor,
                 end_a: torch.Tensor, end_b: torch.Tensor) -> torch.Tensor:
    """The pair whose candidates best match both true endpoints: L_joint^g's target, A-major.

    The pair (q, k) (A's goal q, B's goal k under query q) scores ``|cand_a[q] - end_a| +
    |cand_b[q, k] - end_b|``; invalid pairs never win unless every pair is invalid.

    Args:
        cand_a: (B, Q, 2) A's goal candidates, A's frame. valid_a: (B, Q) bool.
        cand_b: (B, Q, S, 2) B's goal candidates per query, B's frame. valid_b: (B, Q, S) bool.
        end_a, end_b: (B, 2) true endpoints, each in its own agent's frame, metres.

    Returns:
        (B,) int64 kappa = S q + k (the flattening of :func:`~cgtp_model.modules.cgpnet.pair_log_scores`).
    """
    n = cand_a.shape[0]
    dist = (torch.linalg.vector_norm(cand_a - end_a[:, None], dim=-1)[:, :, None]
            + torch.linalg.vector_norm(cand_b - end_b[:, None, None], dim=-1))  # (B, Q, S)
    dist = dist.masked_fill(~(valid_a[:, :, None] & valid_b), float("inf"))
    return dist.reshape(n, -1).argmin(dim=1)


def forward_fill(xy: torch.Tensor, valid: torch.Tensor, start_xy: torch.Tensor) -> torch.Tensor:
    """Replace invalid steps by the last valid one (``start_xy`` before the first valid step).

    Args:
        xy: (B, T, 2). valid: (B, T) bool. start_xy: (B, 2).

    Returns:
        (B, T, 2).
    """
    b, t, _ = xy.shape
    steps = torch.arange(1, t + 1, device=xy.device).expand(b, t)
    last = torch.where(valid, steps, torch.zeros_like(steps)).cummax(dim=1).values  # 0 = none yet
    padded = torch.cat([start_xy[:, None, :], xy], dim=1)
    return torch.gather(padded, 1, last[..., None].expand(-1, -1, 2))


def previous_other_positions(other_future_xy: torch.Tensor, other_future_valid: torch.Tensor,
                             other_to_self: FrameTransform) -> torch.Tensor:
    """The other agent's true position at delta-1 for delta = 1..T, moved into the own frame.

    Step 1 sees the other's current position (its frame origin); invalid future steps hold the last
    valid position.

    Args:
        other_future_xy: (B, T, 2), the other's own frame. other_future_valid: (B, T).

    Returns:
        (B, T, 2), own frame, metres.
    """
    zero = torch.zeros_like(other_future_xy[:, 0])
    filled = forward_fill(other_future_xy, other_future_valid, zero)
    prev = torch.cat([zero[:, None], filled[:, :-1]], dim=1)
    return other_to_self.apply(prev)
