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

    def _step_weights(self, static: torch.Tensor) -> list[tuple[torch.Tensor, ...]]:
        """Per-layer GRU weights for stepping; layer 0's input projection of ``static`` is done once.

        Returns, per layer, (w_ih, b_ih_total (R, 3H) or (3H,), w_hh, b_hh), where layer 0's w_ih only
        covers the 2 "other position" inputs and its b_ih_total includes W_ih_static @ static.
        """
        layers: list[tuple[torch.Tensor, ...]] = []
        for layer in range(self.decoder.num_layers):
            w_ih = getattr(self.decoder, f"weight_ih_l{layer}")
            b_ih = getattr(self.decoder, f"bias_ih_l{layer}")
            w_hh = getattr(self.decoder, f"weight_hh_l{layer}")
            b_hh = getattr(self.decoder, f"bias_hh_l{layer}")
            if layer == 0:
                b_ih = torch.nn.functional.linear(static, w_ih[:, 2:], b_ih)
                w_ih = w_ih[:, :2]
            layers.append((w_ih, b_ih, w_hh, b_hh))
        return layers

    @staticmethod
    def _gru_cell(x: torch.Tensor, h: torch.Tensor, w_ih: torch.Tensor, b_ih: torch.Tensor, w_hh: torch.Tensor,
                  b_hh: torch.Tensor) -> torch.Tensor:
        """One GRU step, PyTorch's equations and gate order (r, z, n)."""
        gi = torch.nn.functional.linear(x, w_ih) + b_ih
        gh = torch.nn.functional.linear(h, w_hh, b_hh)
        i_r, i_z, i_n = gi.chunk(3, dim=-1)
        h_r, h_z, h_n = gh.chunk(3, dim=-1)
        r = torch.sigmoid(i_r + h_r)
        z = torch.sigmoid(i_z + h_z)
        n = torch.tanh(i_n + r * h_n)
        return (1.0 - z) * n + z * h

    def forward(self, goal_a: torch.Tensor, goal_b: torch.Tensor, s_a: torch.Tensor, s_b: torch.Tensor,
                u_a: torch.Tensor, u_b: torch.Tensor, a_to_b: FrameTransform, b_to_a: FrameTransform,
                num_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint step-wise rollout of R pairs, each agent seeing the other's *predicted* previous position.

        The decoder's own weights are stepped with explicit GRU-cell equations so that the constant
        part of the input ([goal, s^X, u^X]) is projected once, not once per step (same function as
        ``nn.GRU``; tested against :meth:`teacher_forced`).

        Args:
            goal_a, goal_b: (R, 2) goals, own frames. s_a, s_b: (R, 2 d_H). u_a, u_b: (R, 2 hidden).
            a_to_b, b_to_a: per-row frame transforms (R rows). num_steps: T.

        Returns:
            traj_a, traj_b: (R, T, 2), own frames, metres.
        """
        r = goal_a.shape[0]
        static = torch.cat([self._static(goal_a, s_a, u_a), self._static(goal_b, s_b, u_b)], dim=0)
        weights = self._step_weights(static)
        zero = torch.zeros(r, 1, 2, dtype=goal_a.dtype, device=goal_a.device)
        # Other's position at delta-1 = its current position = its frame origin, moved into own frame.
        prev_b_in_a = b_to_a.apply(zero)[:, 0]
        prev_a_in_b = a_to_b.apply(zero)[:, 0]
        hidden = [static.new_zeros(2 * r, self.decoder.hidden_size) for _ in weights]
        out_a, out_b = [], []
        for _ in range(num_steps):
            x = self._other(torch.cat([prev_b_in_a, prev_a_in_b], dim=0))  # (2R, 2)
            for layer, (w_ih, b_ih, w_hh, b_hh) in enumerate(weights):
                hidden[layer] = self._gru_cell(x, hidden[layer], w_ih, b_ih, w_hh, b_hh)
                x = hidden[layer]
            pos = fp32_linear(self.f_traj, x) * self.scale  # (2R, 2)
            pos_a, pos_b = pos[:r], pos[r:]
            out_a.append(pos_a)
            out_b.append(pos_b)
            prev_b_in_a = b_to_a.apply(pos_b[:, None])[:, 0]
            prev_a_in_b = a_to_b.apply(pos_a[:, None])[:, 0]
        return torch.stack(out_a, dim=1), torch.stack(out_b, dim=1)
