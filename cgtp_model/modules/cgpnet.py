"""CGPNet: goal interactive prediction (paper section IV-B, SPEC section 4).

- Marginal, for A: ``f_A^seg(s_A^{g,q}, g_A^q)`` gives a logit per candidate, ``f_A^reg`` an offset.
- Conditional, for B: ``f_B^seg(s_B^{g,k}, g_B^k, phi_B(g_A^q))`` and ``f_B^reg``, where
  ``phi_B(g_A^q)`` is A's goal (candidate + offset) moved into B's frame.
- All four are 3-layer MLPs (Linear-ReLU-Linear-ReLU-Linear) with 128 hidden units; probabilities
  are a softmax over the valid candidates.
- Joint score ``pi(g_B^k, g_A^q) = pi(g_B^k | g_A^q) pi(g_A^q)``: the top 𝒦 = 5 goals of A, each a
  query for the top 5 goals of B, give 25 pairs, kappa = 5 q + k (0-based here).

A head's first layer is a Linear on the concatenation [node, lane, goal(, query)]; it is applied
part by part (node features once per lane node, lane features once per lane, queries once per
query), which is the same function and avoids materialising (N, Q, K, 3 d_H + 4) inputs.
With ``conditional=False`` B's heads take no query (the TNT baseline). ``uses_history=True`` (not
the paper; ``[model] goal_uses_history``) also feeds s_i^X to every head, so the agent's own motion
reaches the goal scores directly rather than only through the lanes' global attention features.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from cgtp_model.modules.frames import FrameTransform
from cgtp_model.modules.gtfnet import fp32_linear
from cgtp_model.outputs import SceneEncoding

NEG_LOGIT = -1e9
"""Logit of an invalid candidate (finite, so all-invalid rows give uniform, not NaN, softmax)."""


class GoalHead(nn.Module):
    """One of f^seg / f^reg: a 3-layer MLP over [s^{g,k}, g^k(, query)].

    Args:
        d_big_h: d_H (s^{g,k} has 3 d_H = [node d_H, lane local+global 2 d_H]).
        hidden: hidden units (128). out_features: 1 (logit) or 2 (offset). conditional: takes a query.
        position_scale_m: goals and queries are divided by it.
    """

    def __init__(self, d_big_h: int, hidden: int, out_features: int, conditional: bool,
                 position_scale_m: float, uses_history: bool = False) -> None:
        super().__init__()
        in_features = 3 * d_big_h + 2 + (2 if conditional else 0) + (2 * d_big_h if uses_history else 0)
        self.d_big_h = d_big_h
        self.conditional = conditional
        self.uses_history = uses_history
        self.scale = position_scale_m
        self.input = nn.Linear(in_features, hidden)
        self.hidden = nn.Linear(hidden, hidden)
        self.output = nn.Linear(hidden, out_features)

    def _weights(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        w = self.input.weight
        d = self.d_big_h
        node, lane, goal = w[:, :d], w[:, d : 3 * d], w[:, 3 * d : 3 * d + 2]
        query = w[:, 3 * d + 2 : 3 * d + 4] if self.conditional else None
        return node, lane, goal, query

    def _history_term(self, enc: SceneEncoding) -> torch.Tensor | None:
        """(N, 1, hidden) contribution of s_i^X, or None (the paper's heads do not take it)."""
        if not self.uses_history:
            return None
        start = 3 * self.d_big_h + 2 + (2 if self.conditional else 0)
        return F.linear(enc.history_feature, self.input.weight[:, start:])[:, None, :]

    def candidate_term(self, enc: SceneEncoding, goal_xy: torch.Tensor) -> torch.Tensor:
        """First-layer pre-activation of every candidate without the query part.

        Args:
            enc: N agents' encoding. goal_xy: (N, K, 2) candidates, own frame, metres.

        Returns:
            (N, K, hidden), bias included.
        """
        w_node, w_lane, w_goal, _ = self._weights()
        n, p, _, _ = enc.lane_node_feature.shape
        node = F.linear(enc.lane_node_feature, w_node)  # (N, P, G1, H)
        node = _nodes_to_candidates(node, enc.goal_node_index)  # (N, P, G, H)
        lane = F.linear(enc.lane_feature, w_lane)[:, :, None, :]  # (N, P, 1, H)
        term = (node + lane).reshape(n, -1, node.shape[-1]) + F.linear(goal_xy / self.scale, w_goal, self.input.bias)
        hist = self._history_term(enc)
        return term if hist is None else term + hist

    def gathered_term(self, enc: SceneEncoding, goal_xy: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """The same pre-activation at selected candidates only.

        Args:
            goal_xy: (N, K, 2). index: (N, S) candidate indices.

        Returns:
            (N, S, hidden).
        """
        w_node, w_lane, w_goal, _ = self._weights()
        n, p, g1, d = enc.lane_node_feature.shape
        g = enc.goal_node_index.shape[2]
        lane_idx = index // g
        node_idx = lane_idx * g1 + torch.gather(enc.goal_node_index.reshape(n, p * g), 1, index)
        nodes = torch.gather(enc.lane_node_feature.reshape(n, p * g1, d), 1, node_idx[..., None].expand(-1, -1, d))
        lanes = torch.gather(enc.lane_feature, 1, lane_idx[..., None].expand(-1, -1, enc.lane_feature.shape[-1]))
        goals = torch.gather(goal_xy, 1, index[..., None].expand(-1, -1, 2))
        term = F.linear(nodes, w_node) + F.linear(lanes, w_lane) + F.linear(goals / self.scale, w_goal, self.input.bias)
        hist = self._history_term(enc)
        return term if hist is None else term + hist

    def query_term(self, query_xy: torch.Tensor) -> torch.Tensor:
        """(N, Q, 2) queries (own frame, metres) -> (N, Q, hidden) first-layer contribution."""
        _, _, _, w_query = self._weights()
        if w_query is None:
            raise ValueError("query_term on a marginal head")
        return F.linear(query_xy / self.scale, w_query)

    def finish(self, pre: torch.Tensor) -> torch.Tensor:
        """First-layer pre-activation (..., hidden) -> output (..., out_features)."""
        hidden = torch.relu(self.hidden(torch.relu(pre)))
        # Logits and offsets leave in float32 even under autocast: bf16 keeps 8 bits of mantissa, so two
        # logits near 10 that differ by less than 0.06 would tie, and offsets need centimetres.
        return fp32_linear(self.output, hidden)


@dataclass
class GoalSet:
    """Top goals of one agent, per query.

    Attributes:
        index: (B, Q, S) candidate indices. log_prob: (B, Q, S) their log-probabilities.
        goal_xy: (B, Q, S, 2) candidate + predicted offset, own frame, metres.
        valid: (B, Q, S) bool, the candidate is valid.
    """

    index: torch.Tensor
    log_prob: torch.Tensor
    goal_xy: torch.Tensor
    valid: torch.Tensor


def _nodes_to_candidates(node: torch.Tensor, node_index: torch.Tensor) -> torch.Tensor:
    """Per-candidate copies of lane-node rows, (N, P, G1, H) -> (N, P, Gs, H) for ``node_index`` (N, P, Gs).

    ``node_index[..., j]`` is j or j-1 (:func:`~cgtp_model.modules.goinet.goal_node_index`), so this is
    a choice between two shifted slices (much faster than a gather or ``index_select`` on CPU).
    """
    g1, gs = node.shape[2], node_index.shape[2]
    own = node[:, :, : min(gs, g1)]
    if gs > g1:  # candidate G-1 has no vector of its own: both choices are the last vector
        own = torch.cat([own, node[:, :, -1:]], dim=2)
    prev = torch.cat([node[:, :, :1], node[:, :, : gs - 1]], dim=2)
    starts_here = node_index == torch.arange(gs, device=node_index.device)
    return torch.where(starts_here[..., None], own, prev)


@dataclass(frozen=True)
class GoalSelection:
    """How 𝒦 goals are taken from a distribution over candidates (``[model] goal_*`` in the config).

    Attributes:
        k: 𝒦, goals kept per distribution.
        nms: True: the ``num_candidates`` best candidates by score, then greedily (in score order) those
            at least ``threshold_m`` from every goal already kept (TNT's M = 50 targets + NMS); False:
            the paper's plain top 𝒦 (on a smooth score peak, 𝒦 adjacent candidates 0.5 m apart).
        num_candidates: M, the candidates NMS looks at.
        threshold_m: minimum distance between two kept goals' candidates, metres (same frame).
    """

    k: int = 5
    nms: bool = True
    num_candidates: int = 50
    threshold_m: float = 2.0


def select_goals(log_prob: torch.Tensor, goal_xy: torch.Tensor, goal_valid: torch.Tensor,
                 selection: GoalSelection) -> torch.Tensor:
    """Indices of the 𝒦 goals of each distribution, best score first.

    With NMS, where fewer than 𝒦 valid candidates among the M best survive, the best skipped ones
    fill the remaining slots in score order (valid before invalid), so the output always has 𝒦
    entries; only then can two goals be closer than the threshold.

    Args:
        log_prob: (N, Q, K) scores (any monotone form), invalid candidates lowest.
        goal_xy: (N, K, 2) candidates, metres. goal_valid: (N, K) bool.
        selection: 𝒦, the switch, M and the threshold.

    Returns:
        (N, Q, min(𝒦, K)) int64 candidate indices (no gradient).
    """
    n, q, kc = log_prob.shape
    k = min(selection.k, kc)
    if not selection.nms or selection.threshold_m <= 0 or k == 1:
        return log_prob.detach().topk(k, dim=-1).indices
    m = min(max(selection.num_candidates, k), kc)
    with torch.no_grad():
        top = log_prob.detach().topk(m, dim=-1).indices.reshape(n * q, m)  # score order
        rows = torch.arange(n, device=top.device).repeat_interleave(q)
        pos = goal_xy.detach().float()[rows[:, None], top]  # (R, M, 2)
        valid = goal_valid[rows[:, None], top]  # (R, M)
        close = torch.linalg.vector_norm(pos[:, :, None] - pos[:, None], dim=-1) < selection.threshold_m
        taken = torch.zeros_like(valid)
        count = torch.zeros(n * q, dtype=torch.int64, device=top.device)
        for j in range(m):
            accept = valid[:, j] & (count < k) & ~(close[:, j] & taken).any(dim=1)
            taken[:, j] = accept
            count += accept.to(torch.int64)
            if j + 1 >= k and bool((count >= k).all()):
                break
        slot = torch.arange(m, device=top.device).expand(n * q, m)
        rank = torch.where(taken, slot, torch.where(valid, slot + m, slot + 2 * m))
        order = rank.argsort(dim=1)[:, :k]
        return torch.gather(top, 1, order).reshape(n, q, k)


def pair_log_scores(log_prob_a: torch.Tensor, log_prob_b: torch.Tensor) -> torch.Tensor:
    """Joint log-scores log pi(B|A) + log pi(A) of the pairs, flattened A-major (kappa = 𝒦 q + k).

    Args:
        log_prob_a: (B, Q) log pi of A's Q goals. log_prob_b: (B, Q, S) log pi of B's S goals given A's goal q.

    Returns:
        (B, Q * S), entry q * S + k for A's goal q and B's goal k.
    """
    return (log_prob_a[:, :, None] + log_prob_b).reshape(log_prob_a.shape[0], -1)


def _extent(used: torch.Tensor) -> int:
    """1 + the last True index of a 1-D bool tensor (at least 1)."""
    idx = torch.nonzero(used)
    return int(idx[-1, 0]) + 1 if idx.numel() else 1


def masked_log_softmax(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """log-softmax over the last axis restricted to ``valid`` (float32)."""
    return torch.log_softmax(logits.float().masked_fill(~valid, NEG_LOGIT), dim=-1)


class CGPNet(nn.Module):
    """Goal heads of both agents (see the module docstring).

    Args:
        d_big_h: d_H of GoINet. hidden: MLP hidden units (128). top_k: 𝒦 (5).
        conditional: B's heads take A's goal as a query (CGTP) or not (TNT).
        position_scale_m: input normalisation of positions.
        selection: how the 𝒦 goals are picked; None: the paper's plain top ``top_k``.
    """

    def __init__(self, d_big_h: int, hidden: int = 128, top_k: int = 5, conditional: bool = True,
                 position_scale_m: float = 10.0, uses_history: bool = False,
                 selection: GoalSelection | None = None) -> None:
        super().__init__()
        self.selection = selection if selection is not None else GoalSelection(k=top_k, nms=False)
        self.top_k = self.selection.k
        self.conditional = conditional
        h = uses_history
        self.a_seg = GoalHead(d_big_h, hidden, 1, False, position_scale_m, h)
        self.a_reg = GoalHead(d_big_h, hidden, 2, False, position_scale_m, h)
        self.b_seg = GoalHead(d_big_h, hidden, 1, conditional, position_scale_m, h)
        self.b_reg = GoalHead(d_big_h, hidden, 2, conditional, position_scale_m, h)

    # ----------------------------------------------------------------- distributions
    def log_prob(self, head: GoalHead, enc: SceneEncoding, goal_xy: torch.Tensor, goal_valid: torch.Tensor,
                 query_xy: torch.Tensor | None = None) -> torch.Tensor:
        """log pi over candidates.

        The head runs only on the block of lanes and along-lane positions that holds a valid
        candidate somewhere in the batch (trailing padding is skipped); candidates outside it are
        invalid everywhere and get the same masked log-probability as inside, so the result is exact.

        Args:
            head: a seg head. goal_xy (N, K, 2); goal_valid (N, K). query_xy: (N, Q, 2) or None.

        Returns:
            (N, K) without a query, (N, Q, K) with one; float32.
        """
        n, k = goal_valid.shape
        p = enc.lane_node_feature.shape[1]
        g = k // p
        valid_pg = goal_valid.view(n, p, g)
        lanes_used = _extent(valid_pg.any(dim=2).any(dim=0))
        goals_used = _extent(valid_pg.any(dim=1).any(dim=0))
        sub = SceneEncoding(enc.history_feature, enc.lane_node_feature[:, :lanes_used],
                            enc.lane_feature[:, :lanes_used], enc.goal_node_index[:, :lanes_used, :goals_used])
        sub_xy = goal_xy.view(n, p, g, 2)[:, :lanes_used, :goals_used].reshape(n, -1, 2)
        sub_valid = valid_pg[:, :lanes_used, :goals_used].reshape(n, -1)
        pre = head.candidate_term(sub, sub_xy)
        if query_xy is None:
            sub_lp = masked_log_softmax(head.finish(pre)[..., 0], sub_valid)
        else:
            pre = pre[:, None] + head.query_term(query_xy)[:, :, None, :]
            sub_lp = masked_log_softmax(head.finish(pre)[..., 0], sub_valid[:, None, :])
        if lanes_used == p and goals_used == g:
            return sub_lp
        lead = sub_lp.shape[:-1]
        full = sub_lp.new_full((*lead, p, g), NEG_LOGIT)
        full[..., :lanes_used, :goals_used] = sub_lp.view(*lead, lanes_used, goals_used)
        # Invalid candidates inside the block hold NEG_LOGIT - logsumexp; outside it NEG_LOGIT: both ~ -1e9.
        return full.view(*lead, k)

    def offsets(self, head: GoalHead, enc: SceneEncoding, goal_xy: torch.Tensor, index: torch.Tensor,
                query_xy: torch.Tensor | None = None) -> torch.Tensor:
        """Predicted offsets at selected candidates.

        Args:
            head: a reg head. index: (N, S) without a query, (N, Q, S) with ``query_xy`` (N, Q, 2).

        Returns:
            (N, S, 2) or (N, Q, S, 2), metres.
        """
        if query_xy is None:
            return head.finish(head.gathered_term(enc, goal_xy, index)).float()
        n, q, s = index.shape
        pre = head.gathered_term(enc, goal_xy, index.reshape(n, q * s)).reshape(n, q, s, -1)
        pre = pre + head.query_term(query_xy)[:, :, None, :]
        return head.finish(pre).float()

    def top_goals(self, log_prob: torch.Tensor, goal_xy: torch.Tensor, goal_valid: torch.Tensor,
                  reg: GoalHead, enc: SceneEncoding, query_xy: torch.Tensor | None = None) -> GoalSet:
        """The 𝒦 goals of each distribution (:func:`select_goals`), with their regressed goals.

        Args:
            log_prob: (N, K) or (N, Q, K). query_xy: (N, Q, 2) when log_prob has queries.
        """
        lp = log_prob if log_prob.dim() == 3 else log_prob[:, None]
        index = select_goals(lp, goal_xy, goal_valid, self.selection)
        n, q, k = index.shape
        flat_idx = index.reshape(n, q * k)
        cand = torch.gather(goal_xy, 1, flat_idx[..., None].expand(-1, -1, 2)).reshape(n, q, k, 2)
        valid = torch.gather(goal_valid, 1, flat_idx).reshape(n, q, k)
        if query_xy is None:
            off = self.offsets(reg, enc, goal_xy, flat_idx).reshape(n, q, k, 2)
        else:
            off = self.offsets(reg, enc, goal_xy, index, query_xy)
        return GoalSet(index=index, log_prob=torch.gather(lp, 2, index), goal_xy=cand + off, valid=valid)

    # ----------------------------------------------------------------- inference
    def forward(self, enc_a: SceneEncoding, enc_b: SceneEncoding, goal_xy_a: torch.Tensor,
                goal_valid_a: torch.Tensor, goal_xy_b: torch.Tensor, goal_valid_b: torch.Tensor,
                a_to_b: FrameTransform) -> tuple[GoalSet, GoalSet]:
        """Predict 𝒦 goals of A and, per goal of A, 𝒦 goals of B.

        Returns:
            (goals of A with Q = 1: index (B, 1, 𝒦) ..., goals of B: (B, 𝒦, 𝒦) ...); the pair (q, k)
            has joint log-score ``a.log_prob[:, 0, q] + b.log_prob[:, q, k]``.
        """
        lp_a = self.log_prob(self.a_seg, enc_a, goal_xy_a, goal_valid_a)
        goals_a = self.top_goals(lp_a, goal_xy_a, goal_valid_a, self.a_reg, enc_a)
        if self.conditional:
            query = a_to_b.apply(goals_a.goal_xy[:, 0])  # (B, 𝒦, 2) in B's frame
            lp_b = self.log_prob(self.b_seg, enc_b, goal_xy_b, goal_valid_b, query)
            goals_b = self.top_goals(lp_b, goal_xy_b, goal_valid_b, self.b_reg, enc_b, query)
        else:
            lp_b = self.log_prob(self.b_seg, enc_b, goal_xy_b, goal_valid_b)
            one = self.top_goals(lp_b, goal_xy_b, goal_valid_b, self.b_reg, enc_b)
            q = goals_a.index.shape[-1]
            goals_b = GoalSet(*(t.expand(-1, q, *t.shape[2:]) for t in (one.index, one.log_prob, one.goal_xy,
                                                                         one.valid)))
        return goals_a, goals_b
