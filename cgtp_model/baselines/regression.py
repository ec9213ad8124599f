"""Shared machinery of the regression baselines: LSTM-ED, VectorNet(noGNN) and VectorNet (SPEC section 6).

The paper (section V-B) extends LSTM-ED and VectorNet "to the joint prediction task, producing the
marginal predictions for both two agents, without considering their future interactions", and says
they "predict trajectory-pairs via pure regression". Its Argoverse table scores them on the same
25 joint pairs as TNT and CGTP, so each baseline here is **multi-modal** (decision):

- every agent gets M = ``[model] top_k`` (5) regressed trajectories and a softmax score per mode,
  from its own encoder features only (A and B never see each other's future);
- the M x M pairs are the combinations, kappa = M a + b (0-based), scored by the product of the two
  mode probabilities pi_A(a) pi_B(b), exactly as TNT combines its marginal goals; 25 pairs for M = 5,
  or 6 after the usual NMS (``cgtp-eval --k 6``). ``top_k = 1`` gives the single-mode regressor (K = 1);
- training is winner-takes-all per agent: the mode with the smallest ADE to the agent's true future
  (over valid steps) is the winner; its MSE is the regression term and the cross-entropy of the mode
  scores against the winner is the classification term.

Loss terms (:func:`cgtp_model.losses.regression_losses`, re-exported here: the losses module sits
below the baselines, which build on it, never the other way round), reported under
:class:`~cgtp_model.losses.LossTerms`'s names and switched and weighted by ``[loss]``: ``traj`` = the
winners' MSE, averaged over A and B (``traj`` / ``weight_traj``); ``goal_a`` / ``goal_b`` = A's / B's
mode-score cross-entropy (``goal_a`` / ``weight_goal_a``, ...); ``joint`` is always 0 (the pairs are
not scored jointly). Samples count when they have a future.
"""

from __future__ import annotations

import torch
from torch import nn

from cgtp_data.errors import ConfigError
from cgtp_data.store.schema import StoreDims
from cgtp_model.config import LossConfig, ModelConfig
from cgtp_model.data import PairBatch
from cgtp_model.losses import regression_losses, winner_modes
from cgtp_model.outputs import ModeRegressionOutput, PairPrediction

__all__ = ["MarginalRegressionModel", "ModeRegressionOutput", "cat_agents", "regression_losses", "winner_modes"]


def cat_agents(batch: PairBatch, name: str) -> torch.Tensor:
    """Field ``name`` of A and B stacked along the batch axis: (2B, ...), A's rows first."""
    return torch.cat([getattr(batch.a, name), getattr(batch.b, name)])


class MarginalRegressionModel(nn.Module):
    """Base of the regression baselines: per-agent modes -> M x M pairs scored by pi_A pi_B.

    Subclasses implement :meth:`agent_modes` (A and B encoded together, 2B rows). ``forward`` is the
    training pass (returns :class:`ModeRegressionOutput`), ``predict`` the inference pass (returns
    :class:`~cgtp_model.outputs.PairPrediction`), so training, ``cgtp-eval`` and NMS treat them like
    CGTP and TNT.

    Args:
        dims: the store's shapes (T_fut is the regression length). config: sizes; ``top_k`` is M.
        loss: the loss switches (kept for the training loop).
    """

    def __init__(self, dims: StoreDims, config: ModelConfig, loss: LossConfig) -> None:
        super().__init__()
        if not (loss.traj or loss.goal_a or loss.goal_b):
            raise ConfigError("[loss] a regression baseline trains traj (winner MSE) and goal_a / goal_b (mode "
                              "scores); all three are off, and joint has no meaning for it")
        self.dims = dims
        self.config = config
        self.loss_config = loss
        self.num_modes = config.top_k
        self.scale = config.position_scale_m

    def agent_modes(self, batch: PairBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Modes of A and B: (2B, M, T, 2) positions (own frames, metres) and (2B, M) log-probabilities."""
        raise NotImplementedError

    def forward(self, batch: PairBatch) -> ModeRegressionOutput:
        traj, log_prob = self.agent_modes(batch)
        n = len(batch)
        return ModeRegressionOutput(traj_a=traj[:n], log_prob_a=log_prob[:n], traj_b=traj[n:],
                                    log_prob_b=log_prob[n:])

    @torch.no_grad()
    def predict(self, batch: PairBatch) -> PairPrediction:
        """All M x M combinations (kappa = M a + b), scored pi_A(a) pi_B(b), sorted by score."""
        out = self.forward(batch)
        n, m, t, _ = out.traj_a.shape
        pairs = m * m
        traj_a = out.traj_a[:, :, None].expand(n, m, m, t, 2).reshape(n, pairs, t, 2)
        traj_b = out.traj_b[:, None].expand(n, m, m, t, 2).reshape(n, pairs, t, 2)
        score = torch.exp(out.log_prob_a.float()[:, :, None] + out.log_prob_b.float()[:, None, :]).reshape(n, pairs)
        order = score.argsort(dim=1, descending=True, stable=True)

        def take(x: torch.Tensor) -> torch.Tensor:
            return torch.gather(x, 1, order.view(n, pairs, *([1] * (x.dim() - 2))).expand_as(x))

        traj_a, traj_b = take(traj_a.float()), take(traj_b.float())
        return PairPrediction(
            goal_a=traj_a[:, :, -1], goal_b=traj_b[:, :, -1], traj_a=traj_a, traj_b=traj_b, score=take(score),
            pair_index=take(torch.arange(pairs, device=score.device).expand(n, pairs)),
            valid=torch.ones(n, pairs, dtype=torch.bool, device=score.device),
        )
