"""Constant-velocity baseline (eval only): each agent keeps its last observed velocity.

The velocity is the mean displacement per step over the last ``window`` observed steps that are
valid (own frame, so it points roughly along +y); one pair with score 1 per sample.
"""

from __future__ import annotations

import torch

from cgtp_model.data import AgentBatch, PairBatch
from cgtp_model.outputs import PairPrediction


def constant_velocity_trajectory(agent: AgentBatch, num_steps: int, window: int = 5) -> torch.Tensor:
    """(B, T, 2) positions, own frame, metres: ``p_t = t * v`` with v in metres per step."""
    hist, valid = agent.history_xy, agent.history_valid
    b, t_obs, _ = hist.shape
    steps = torch.arange(t_obs, device=hist.device).expand(b, t_obs)
    last = torch.where(valid, steps, torch.full_like(steps, -1)).amax(dim=1)
    lo = (last - window).clamp(min=0)
    first_in = torch.where(valid & (steps >= lo[:, None]), steps, torch.full_like(steps, t_obs)).amin(dim=1)
    first_in = torch.minimum(first_in, last.clamp(min=0))
    p_last = torch.gather(hist, 1, last.clamp(min=0)[:, None, None].expand(-1, 1, 2))[:, 0]
    p_first = torch.gather(hist, 1, first_in[:, None, None].expand(-1, 1, 2))[:, 0]
    span = (last - first_in).clamp(min=1).to(hist.dtype)
    velocity = (p_last - p_first) / span[:, None]
    t = torch.arange(1, num_steps + 1, device=hist.device, dtype=hist.dtype)
    return p_last[:, None, :] + t[None, :, None] * velocity[:, None, :]


class ConstantVelocity:
    """Predicts one trajectory pair by extrapolating each agent's last velocity."""

    name = "constant-velocity"

    def __init__(self, num_steps: int, window: int = 5) -> None:
        self.num_steps = num_steps
        self.window = window

    def predict(self, batch: PairBatch) -> PairPrediction:
        traj_a = constant_velocity_trajectory(batch.a, self.num_steps, self.window)[:, None]
        traj_b = constant_velocity_trajectory(batch.b, self.num_steps, self.window)[:, None]
        n = len(batch)
        device = traj_a.device
        return PairPrediction(
            goal_a=traj_a[:, :, -1], goal_b=traj_b[:, :, -1], traj_a=traj_a, traj_b=traj_b,
            score=torch.ones(n, 1, device=device), pair_index=torch.zeros(n, 1, dtype=torch.int64, device=device),
            valid=torch.ones(n, 1, dtype=torch.bool, device=device),
        )
