"""The official Argoverse 1 forecasting evaluator's own cases must be reproduced exactly (2 decimals)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cgtp_model.metrics import argoverse_official_metrics, argoverse_official_metrics_per_agent

GOLDEN = Path("golden_metrics") / "argoverse1_forecasting_eval_cases.json"


@pytest.mark.unit
def test_all_golden_cases(shared_data: Path) -> None:
    data = json.loads((shared_data / GOLDEN).read_text())
    setup = data["setup"]
    trajectories = {name: np.asarray(v, dtype=np.float64) for name, v in data["trajectories"].items()}
    gt = trajectories["ground_truth"][None]
    assert len(data["cases"]) == 6
    for case in data["cases"]:
        forecasts = np.stack([trajectories[name] for name in case["forecasts"]])[None]
        probs = None if case["probabilities"] is None else np.asarray([case["probabilities"]])
        res = argoverse_official_metrics(
            forecasts,
            gt,
            probs,
            max_guesses=case["max_n_guesses"],
            horizon_steps=setup["horizon"],
            miss_threshold_m=setup["miss_threshold_m"],
        )
        got = res.means()
        assert set(got) == set(case["expected"]), f"case {case['id']}"
        for name, expected in case["expected"].items():
            assert round(got[name], 2) == pytest.approx(expected, abs=1e-9), f"case {case['id']} {name}: {got[name]}"


@pytest.mark.unit
def test_min_ade_is_taken_at_the_min_fde_mode() -> None:
    gt = np.zeros((1, 2, 2))
    gt[0, 1] = [0.0, 2.0]
    forecasts = np.zeros((1, 2, 2, 2))
    forecasts[0, 0] = [[0.0, 0.0], [0.0, 5.0]]  # ADE 1.5, FDE 3.0
    forecasts[0, 1] = [[2.0, 0.0], [2.0, 2.0]]  # ADE 2.0, FDE 2.0 -> min-FDE mode
    res = argoverse_official_metrics(forecasts, gt, horizon_steps=2, miss_threshold_m=2.0)
    assert res.mode_index[0] == 1
    assert res.min_ade_m[0] == pytest.approx(2.0)  # not the 1.5 of the other mode
    assert res.miss[0] == 0.0  # 2.0 is not above the threshold


@pytest.mark.unit
def test_per_agent_wrapper_ranks_by_joint_scores() -> None:
    t = 30
    gt = np.zeros((1, 2, t, 2))
    gt[0, :, :, 1] = np.arange(t)
    pred = np.repeat(gt[:, None], 8, axis=1).copy()
    pred[0, :7] += 3.0  # only pair 7 is exact, and it has the lowest score of 8
    scores = np.array([[0.2, 0.2, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]])
    res_a, res_b = argoverse_official_metrics_per_agent(pred, scores, gt)
    assert res_a.max_guesses == 6 and res_a.min_fde_m[0] > 4.0 and res_a.miss[0] == 1.0
    assert res_b.p_miss is not None and res_b.p_miss[0] == 1.0
