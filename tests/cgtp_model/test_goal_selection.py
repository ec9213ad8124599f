"""Goal selection: M candidates by score, then NMS to K goals at least a threshold apart (or plain top-K)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from cgtp_model.config import LossConfig, ModelConfig, load_run_config
from cgtp_model.data import PairBatch, StoreDataset
from cgtp_model.modules.cgpnet import GoalSelection, select_goals
from cgtp_model.modules.frames import frame_transform
from cgtp_model.registry import build_model
from tests.cgtp_model.store_builder import TINY_DIMS

G = 200
SPACING_M = 0.5
NMS = GoalSelection(k=5, nms=True, num_candidates=50, threshold_m=2.0)
TOP_K = GoalSelection(k=5, nms=False)


def _two_lanes(n: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """(n, 2G, 2) candidates: lane 0 along +y at x = 0, lane 1 at x = 3.5, 0.5 m apart; all valid."""
    y = torch.arange(G, dtype=torch.float32) * SPACING_M
    lane0 = torch.stack([torch.zeros(G), y], dim=-1)
    lane1 = torch.stack([torch.full((G,), 3.5), y], dim=-1)
    xy = torch.cat([lane0, lane1])[None].expand(n, -1, -1).clone()
    return xy, torch.ones(n, 2 * G, dtype=torch.bool)


def _smooth_peak(xy: torch.Tensor, centre: tuple[float, float], sigma_m: float = 3.0) -> torch.Tensor:
    """(n, K) log-scores of a Gaussian bump: smooth, as a trained head's are (neighbours score alike)."""
    d2 = ((xy - torch.tensor(centre)) ** 2).sum(dim=-1)
    return torch.log_softmax(-d2 / (2 * sigma_m**2), dim=-1)


def _pairwise(xy: torch.Tensor) -> torch.Tensor:
    """(S, 2) -> the S (S - 1) / 2 pairwise distances."""
    d = torch.cdist(xy, xy)
    i, j = torch.triu_indices(len(xy), len(xy), offset=1)
    return d[i, j]


@pytest.mark.unit
def test_nms_goals_are_pairwise_apart_and_top_k_goals_are_adjacent() -> None:
    xy, valid = _two_lanes()
    lp = _smooth_peak(xy, (0.4, 30.0))[:, None]  # (1, 1, K): one distribution, peak on lane 0 at 30 m
    nms = select_goals(lp, xy, valid, NMS)[0, 0]
    top = select_goals(lp, xy, valid, TOP_K)[0, 0]
    assert len(set(nms.tolist())) == 5 and len(set(top.tolist())) == 5
    assert int(nms[0]) == int(top[0]) == 60  # both start at the best candidate (lane 0, 30 m)
    assert (_pairwise(xy[0, nms]) >= NMS.threshold_m).all()
    # The paper's top-K: 5 adjacent candidates of one lane, 0.5 m apart, 2 m end to end at most.
    assert sorted(top.tolist()) == list(range(58, 63))
    assert float(_pairwise(xy[0, top]).max()) <= 2.0
    # NMS goals keep score order.
    scores = lp[0, 0, nms]
    assert (scores[:-1] >= scores[1:]).all()


@pytest.mark.unit
def test_nms_per_query_and_threshold_from_the_config() -> None:
    xy, valid = _two_lanes(2)
    # Two samples, three queries each (B's conditional distributions given three goals of A): peaks differ.
    peaks = [[(0.0, 10.0), (3.5, 40.0), (1.75, 70.0)], [(3.5, 5.0), (0.0, 99.0), (0.0, 50.0)]]
    lp = torch.stack([torch.stack([_smooth_peak(xy[i : i + 1], c)[0] for c in row]) for i, row in enumerate(peaks)])
    wide = GoalSelection(k=5, nms=True, num_candidates=50, threshold_m=3.0)
    idx = select_goals(lp, xy, valid, wide)
    assert idx.shape == (2, 3, 5)
    for i in range(2):
        for q in range(3):
            assert (_pairwise(xy[i, idx[i, q]]) >= 3.0).all(), (i, q)
            assert int(idx[i, q, 0]) == int(lp[i, q].argmax())


@pytest.mark.unit
def test_nms_fills_with_the_best_skipped_candidates_where_too_few_are_apart() -> None:
    xy, valid = _two_lanes()
    valid = torch.zeros_like(valid)
    valid[0, 60:64] = True  # only 4 valid candidates, 1.5 m end to end: one goal survives NMS
    lp = _smooth_peak(xy, (0.0, 30.0)).masked_fill(~valid, -1e9)[:, None]
    idx = select_goals(lp, xy, valid, NMS)[0, 0]
    assert idx[:4].tolist() == [60, 61, 62, 63]  # the survivor, then the skipped valid ones in score order
    assert not bool(valid[0, idx[4]])  # the fifth slot is necessarily invalid


@pytest.mark.unit
def test_models_select_goals_by_nms_by_default(tiny_store: Path) -> None:
    assert ModelConfig().goal_nms and ModelConfig().goal_nms_threshold_m == 2.0
    for name in ("cgtp", "cgtp_nointer", "tnt"):
        shipped = load_run_config(Path(__file__).parents[2] / "pipelines" / f"train_{name}.toml").model
        assert shipped.goal_nms and shipped.goal_nms_candidates == 50, name
    batch: PairBatch = next(iter(StoreDataset(tiny_store, batch_size=8, shuffle=False)))
    for name in ("cgtp", "tnt"):
        torch.manual_seed(0)
        model = build_model(name, TINY_DIMS, ModelConfig(), LossConfig()).eval()
        assert model.cgpnet.selection == NMS  # type: ignore[union-attr]
        a, b = batch.a, batch.b
        with torch.no_grad():
            enc_a, enc_b, _, _ = model.encode(batch)  # type: ignore[union-attr]
            goals_a, goals_b = model.cgpnet(enc_a, enc_b, a.goal_xy, a.goal_valid, b.goal_xy, b.goal_valid,  # type: ignore[operator, union-attr]
                                            frame_transform(a.world_to_agent, b.world_to_agent))
        for i in range(len(batch)):
            assert (_pairwise(a.goal_xy[i, goals_a.index[i, 0]]) >= 2.0).all(), (name, i)
            for q in range(5):
                assert (_pairwise(b.goal_xy[i, goals_b.index[i, q]]) >= 2.0).all(), (name, i, q)
        # The plain top-K switch gives the paper's selection.
        plain = build_model(name, TINY_DIMS, ModelConfig(goal_nms=False), LossConfig())
        assert plain.cgpnet.selection == GoalSelection(k=5, nms=False)  # type: ignore[union-attr]
