"""GTFNet: trajectory interactive prediction (paper section IV-C, SPEC section 4).

- Encoder: a 2-layer bidirectional GRU (hidden 128) over the agent's observed history
  ``[x, y, valid]`` (own frame, positions / ``position_scale_m``); ``u_i^X`` is the last layer's final
  forward and backward states, concatenated (256).
- Decoder: a 2-layer *unidirectional* GRU (hidden 128; SPEC decision: a step-wise rollout cannot be
  bidirectional), weights shared by A and B, stepped once per future step with input
  ``[other agent's position at delta-1 in i's frame, i's goal, s_i^X, u_i^X]``; at the first step the
  other's position at delta-1 is its current position (the origin of its frame). ``f_traj`` (one
  Linear layer) maps the decoder state to i's position at delta (times ``position_scale_m``).
- A and B are rolled out together: at every step both see the other's previous position.
- Teacher forcing (training): the other's *true* positions are known up front, so the decoder runs
  over the whole sequence in one GRU call; this is the same computation as stepping it.
- ``interactive=False`` (the TNT baseline) feeds zeros instead of the other's position, so each
  trajectory is completed without seeing the other agent.
"""

from __future__ import annotations

import torch
from torch import nn

from cgtp_model.modules.frames import FrameTransform


def fp32_linear(layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)`` in float32 even under autocast: output positions and offsets keep centimetre precision."""
    with torch.autocast(x.device.type, enabled=False):
        return layer(x.float())


class GTFNet(nn.Module):
    """GRU encoder-decoder shared by both agents (see the module docstring).

    Args:
        history_features: width of s_i^X (2 d_H). hidden: GRU hidden units (128).
        num_layers: GRU layers (2). position_scale_m: position normalisation. interactive: see above.
    """

    def __init__(self, history_features: int, hidden: int = 128, num_layers: int = 2,
                 position_scale_m: float = 10.0, interactive: bool = True) -> None:
        super().__init__()
        self.scale = position_scale_m
        self.interactive = interactive
        self.encoder = nn.GRU(3, hidden, num_layers, batch_first=True, bidirectional=True)
        self.decoder = nn.GRU(2 + 2 + history_features + 2 * hidden, hidden, num_layers, batch_first=True)
        self.f_traj = nn.Linear(hidden, 2)

    def encode(self, history_xy: torch.Tensor, history_valid: torch.Tensor) -> torch.Tensor:
        """u^X for N agents: history (N, T_obs, 2) own frame, valid (N, T_obs) -> (N, 2 hidden)."""
        x = torch.cat([history_xy / self.scale, history_valid[..., None].to(history_xy.dtype)], dim=-1)
        _, h_n = self.encoder(x)
        return torch.cat([h_n[-2], h_n[-1]], dim=-1)

    def _static(self, goal_xy: torch.Tensor, s_x: torch.Tensor, u_x: torch.Tensor) -> torch.Tensor:
        return torch.cat([goal_xy / self.scale, s_x, u_x], dim=-1)

    def _other(self, other_xy: torch.Tensor) -> torch.Tensor:
        return other_xy / self.scale if self.interactive else torch.zeros_like(other_xy)

    def teacher_forced(self, goal_xy: torch.Tensor, s_x: torch.Tensor, u_x: torch.Tensor,
                       other_prev_xy: torch.Tensor) -> torch.Tensor:
        """Rollout with known inputs.

        Args:
            goal_xy: (N, 2) own frame. s_x: (N, 2 d_H). u_x: (N, 2 hidden).
            other_prev_xy: (N, T, 2) the other agent's position at delta-1, already in own frame.

        Returns:
            (N, T, 2) predicted positions, own frame, metres.
        """
        t = other_prev_xy.shape[1]
        static = self._static(goal_xy, s_x, u_x)[:, None, :].expand(-1, t, -1)
        out, _ = self.decoder(torch.cat([self._other(other_prev_xy), static], dim=-1))
        return fp32_linear(self.f_traj, out) * self.scale

    def forward(self, goal_a: torch.Tensor, goal_b: torch.Tensor, s_a: torch.Tensor, s_b: torch.Tensor,
                u_a: torch.Tensor, u_b: torch.Tensor, a_to_b: FrameTransform, b_to_a: FrameTransform,
                num_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint step-wise rollout of R pairs, each agent seeing the other's *predicted* previous position.

        Args:
            goal_a, goal_b: (R, 2) goals, own frames. s_a, s_b: (R, 2 d_H). u_a, u_b: (R, 2 hidden).
            a_to_b, b_to_a: per-row frame transforms (R rows). num_steps: T.

        Returns:
            traj_a, traj_b: (R, T, 2), own frames, metres.
        """
        r = goal_a.shape[0]
        static = torch.cat([self._static(goal_a, s_a, u_a), self._static(goal_b, s_b, u_b)], dim=0)
        zero = torch.zeros(r, 1, 2, dtype=goal_a.dtype, device=goal_a.device)
        # Other's position at delta-1 = its current position = its frame origin, moved into own frame.
        prev_b_in_a = b_to_a.apply(zero)
        prev_a_in_b = a_to_b.apply(zero)
        hidden: torch.Tensor | None = None
        out_a, out_b = [], []
        for _ in range(num_steps):
            other = torch.cat([prev_b_in_a, prev_a_in_b], dim=0)  # (2R, 1, 2)
            step_in = torch.cat([self._other(other), static[:, None, :]], dim=-1)
            out, hidden = self.decoder(step_in, hidden)
            pos = fp32_linear(self.f_traj, out) * self.scale  # (2R, 1, 2)
            pos_a, pos_b = pos[:r], pos[r:]
            out_a.append(pos_a)
            out_b.append(pos_b)
            prev_b_in_a = b_to_a.apply(pos_b)
            prev_a_in_b = a_to_b.apply(pos_a)
        return torch.cat(out_a, dim=1), torch.cat(out_b, dim=1)
