"""Mode coverage, coherent top pair and their oracle, on hand-made predictions with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from cgtp_model.metrics import (
    MetricInputError,
    coherent_top_pair,
    hidden_intention_metrics,
    mode_coverage,
    mode_oracle,
    predicted_modes,
)

# One set of mode endpoints for every sample: (mode, agent, xy), each agent in its own frame.
# Mode 0 (B does not go): A far ahead, B in the lane to the right; mode 1 (B goes): A shorter, B in A's lane.
ENDS = np.array([[[0.0, 30.0], [3.6, 25.0]],
                 [[0.0, 25.0], [0.0, 28.0]]])
A0, A1 = [0.2, 29.5], [0.0, 25.5]
B0, B1 = [3.4, 25.3], [0.1, 27.6]
PAIRS = np.array([[A0, B1],  # pair 0: incoherent (A keeps going, B goes)
                  [A1, B1],  # pair 1: coherent mode 1
                  [A0, B0]])  # pair 2: coherent mode 0
PRED = np.broadcast_to(PAIRS, (3, 3, 2, 2)).copy()
MODE_ENDS = np.broadcast_to(ENDS, (3, 2, 2, 2)).copy()
SCORES = np.array([[0.5, 0.3, 0.2],  # top: incoherent pair 0
                   [0.1, 0.7, 0.2],  # top: pair 1 (mode 1)
                   [0.2, 0.3, 0.5]])  # top: pair 2 (mode 0), then pair 1 (mode 1)
TRUTH = np.array([0, 1, 1])


@pytest.mark.unit
def test_each_endpoint_takes_the_mode_of_its_nearest_mode_endpoint() -> None:
    modes = predicted_modes(PRED, MODE_ENDS)
    assert modes.shape == (3, 3, 2)
    assert modes[0].tolist() == [[0, 1], [1, 1], [0, 0]]
    # asymmetric: A near its mode-1 end, B near its mode-0 end; a tie goes to mode 0
    one = np.array([[[[0.0, 26.0], [3.0, 25.0]], [[0.0, 27.5], [1.8, 26.5]]]])
    assert predicted_modes(one, MODE_ENDS[:1]).tolist() == [[[1, 0], [0, 0]]]


@pytest.mark.unit
@pytest.mark.parametrize(("k", "covered"), [(1, [False, True, False]), (2, [False, True, True]),
                                            (3, [True, True, True]), (25, [True, True, True])],
                         ids=["K=1", "K=2", "K=3", "K>pairs"])
def test_mode_coverage_at_k(k: int, covered: list[bool]) -> None:
    res = mode_coverage(PRED, SCORES, MODE_ENDS, TRUTH, k)
    assert res.covered.tolist() == covered
    assert res.coverage == pytest.approx(np.mean(covered)) and res.k == min(k, 3) and res.num_evaluated == 3


@pytest.mark.unit
def test_mode_coverage_takes_booleans_for_the_truth() -> None:
    assert mode_coverage(PRED, SCORES, MODE_ENDS, TRUTH.astype(bool), 1).covered.tolist() == [False, True, False]


@pytest.mark.unit
def test_coherent_top_pair() -> None:
    res = coherent_top_pair(PRED, SCORES, MODE_ENDS)
    assert res.coherent.tolist() == [False, True, True]
    assert res.top_mode.tolist() == [[0, 1], [1, 1], [0, 0]]
    assert res.rate == pytest.approx(2 / 3)


@pytest.mark.unit
def test_oracle_from_known_probabilities() -> None:
    p = np.array([0.2, 0.7, 0.5])
    near = MODE_ENDS.copy()
    near[2, 1] = near[2, 0] + np.array([[0.0, 3.0], [-3.0, 0.0]])  # sample 2: modes 3 m apart, one pair can hit both
    oracle = mode_oracle(p, (1, 2), near, miss_threshold_m=2.0)
    assert oracle.coverage_at[1] == pytest.approx((0.8 + 0.7 + 0.5) / 3)
    assert oracle.coverage_at[2] == pytest.approx(1.0)
    assert oracle.coherent_top_pair == 1.0
    assert oracle.separable.tolist() == [True, True, False]
    assert oracle.miss_rate_at_1_lower_bound == pytest.approx((0.2 + 0.3 + 0.0) / 3)
    assert np.isnan(mode_oracle(p, (1,)).miss_rate_at_1_lower_bound)


@pytest.mark.unit
def test_no_predictor_beats_the_oracle() -> None:
    """Random predictions against decisions drawn with their probabilities stay below the bounds."""
    rng = np.random.default_rng(0)
    n = 4000
    p = rng.uniform(0.1, 0.9, n)
    truth = (rng.random(n) < p).astype(np.int64)
    ends = np.broadcast_to(ENDS, (n, 2, 2, 2))
    # the best guess: the more likely joint mode on top, the other second
    best = np.where((p >= 0.5)[:, None, None, None], PAIRS[[1, 2]][None], PAIRS[[2, 1]][None])
    scores = np.broadcast_to(np.array([1.0, 0.5]), (n, 2))
    got = hidden_intention_metrics(best, scores, ends, truth, p, ks=(1, 2))
    assert got["mode_coverage"]["K=1"] == pytest.approx(got["oracle"]["mode_coverage"]["K=1"], abs=0.02)
    assert got["mode_coverage"]["K=2"] == 1.0 == got["oracle"]["mode_coverage"]["K=2"]
    assert got["coherent_top_pair"] == 1.0
    flipped = hidden_intention_metrics(best[:, ::-1], scores, ends, truth, p, ks=(1,))
    assert flipped["mode_coverage"]["K=1"] < got["oracle"]["mode_coverage"]["K=1"] - 0.2


@pytest.mark.unit
def test_report_dict() -> None:
    got = hidden_intention_metrics(PRED, SCORES, MODE_ENDS, TRUTH.astype(bool), np.array([0.2, 0.7, 0.5]),
                                   ks=(1, 2, 6))
    assert got["num_samples"] == 3
    assert got["mode_coverage"] == pytest.approx({"K=1": 1 / 3, "K=2": 2 / 3, "K=3": 1.0})
    assert got["coherent_top_pair"] == pytest.approx(2 / 3)
    assert got["oracle"]["mode_coverage"] == pytest.approx({"K=1": 2 / 3, "K=2": 1.0, "K=3": 1.0})
    assert got["joint_mode_frequency"]["b_goes"] == pytest.approx(2 / 3)


@pytest.mark.unit
def test_torch_tensors_are_accepted() -> None:
    torch = pytest.importorskip("torch")
    res = mode_coverage(torch.tensor(PRED), torch.tensor(SCORES), torch.tensor(MODE_ENDS), torch.tensor(TRUTH), 2)
    assert res.covered.tolist() == [False, True, True]


@pytest.mark.unit
@pytest.mark.parametrize(
    ("call", "words"),
    [
        (lambda: predicted_modes(PRED[:, :, :1], MODE_ENDS), "pred_endpoint_xy"),
        (lambda: predicted_modes(PRED, MODE_ENDS[:2]), "mode_endpoint_xy"),
        (lambda: mode_coverage(PRED, SCORES[:, :2], MODE_ENDS, TRUTH, 1), "scores"),
        (lambda: mode_coverage(PRED, SCORES, MODE_ENDS, np.array([0, 2, 1]), 1), "modes must be 0"),
        (lambda: mode_coverage(PRED, SCORES, MODE_ENDS, TRUTH, 0), "at least 1"),
        (lambda: mode_oracle(np.array([0.5, 1.5])), "[0, 1]"),
        (lambda: predicted_modes(np.full_like(PRED, np.nan), MODE_ENDS), "NaN"),
    ],
    ids=["agent-axis", "sample-count", "score-shape", "bad-mode", "k-zero", "probability", "nan"],
)
def test_bad_input(call: object, words: str) -> None:
    with pytest.raises(MetricInputError, match=words.replace("[", r"\[").replace("]", r"\]")):
        call()  # type: ignore[operator]
