"""Hidden-intention scenes: the decision falls after the observation window, twins prove two futures
from one past, A reacts only when B goes, and decisions follow their stated probabilities."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cgtp_data.datasets.synthetic.sidecar import SIDECAR_NAME
from cgtp_data.synth.config import KindChoice, SynthConfig
from cgtp_data.synth.generator import SceneOutput, decision_of, generate, generate_scenes, scene_seed
from cgtp_data.synth.hidden import (
    JOINT_MODES,
    MIN_MODE_SEPARATION_M,
    P_MAX,
    P_MIN,
    decision_probability,
    incoherent_conflict,
)
from cgtp_data.synth.road_network import SynthMap
from cgtp_data.synth.scenarios import InteractionKind

T_OBS = 20
CASES = [(InteractionKind.CUT_IN, False), (InteractionKind.CUT_IN, True), (InteractionKind.YIELD, False),
         (InteractionKind.YIELD, True), (InteractionKind.MERGE, False), (InteractionKind.MERGE, True),
         (InteractionKind.LEFT_TURN, True)]
CASE_IDS = ["cut-in", "cut-in@junction", "yield", "yield@junction", "merge", "merge@junction", "left-turn@junction"]
Twins = dict[tuple[InteractionKind, bool], list[SceneOutput]]


@pytest.fixture(scope="module")
def twins(small_map: SynthMap) -> Twins:
    """Two twin pairs (in memory, ground truth kept) for every (kind, junction) case."""
    out: Twins = {}
    for kind, junction in CASES:
        items = [(str(2 * i + 1), scene_seed(17, i)) for i in range(2)]
        got = generate_scenes(small_map, items, (kind,), 1.0 if junction else 0.0, hidden=True,
                              twin_ids=[str(2 * i + 2) for i in range(2)])
        out[(kind, junction)] = [g for g in got if isinstance(g, SceneOutput)]
    return out


def _rows_by_step(csv: str) -> tuple[list[str], list[str]]:
    """The CSV's data lines of the observed steps and of the future steps (timestamps in file order)."""
    lines = csv.splitlines(keepends=True)[1:]
    stamps = sorted({line.split(",", 1)[0] for line in lines}, key=float)
    observed = set(stamps[:T_OBS])
    return [ln for ln in lines if ln.split(",", 1)[0] in observed], [ln for ln in lines if ln.split(",", 1)[0]
                                                                      not in observed]


@pytest.mark.unit
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_twins_share_their_observed_rows_byte_for_byte_and_differ_in_the_future(twins: Twins,
                                                                                  case: tuple[InteractionKind, bool]
                                                                                  ) -> None:
    pairs = twins[case]
    assert len(pairs) == 2
    for nogo in pairs:
        go = nogo.twin
        assert go is not None and go.twin is None
        obs_a, fut_a = _rows_by_step(nogo.csv)
        obs_b, fut_b = _rows_by_step(go.csv)
        assert len(obs_a) >= 2 * T_OBS
        assert "".join(obs_a).encode() == "".join(obs_b).encode()
        assert fut_a != fut_b
        # A's and B's own future rows differ, by more than observation noise at the end
        end_a = np.asarray(nogo.result.xy[:2, -1])
        end_b = np.asarray(go.result.xy[:2, -1])
        assert (np.linalg.norm(end_a - end_b, axis=-1) >= MIN_MODE_SEPARATION_M).all()
        assert (nogo.row["latent_decision"], go.row["latent_decision"]) == (False, True)
        assert (nogo.row["twin_scene_id"], go.row["twin_scene_id"]) == (go.scene_id, nogo.scene_id)
        assert (nogo.row["joint_mode"], go.row["joint_mode"]) == JOINT_MODES[case[0]]
        assert nogo.row["decision_probability"] == go.row["decision_probability"]
        assert nogo.row["interaction"] == case[0].value and nogo.row["is_junction"] == case[1]


@pytest.mark.unit
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_the_decision_falls_after_the_observation_window(twins: Twins, case: tuple[InteractionKind, bool]) -> None:
    for nogo in twins[case]:
        go = nogo.twin
        assert go is not None
        k = int(nogo.row["decision_step"])  # type: ignore[call-overload]
        assert k >= T_OBS - 1 + 3  # 0.3 s after the last observed step
        # every vehicle's ground truth is the same up to the decision, and A or B differ after it
        assert np.array_equal(nogo.result.xy[:, :k + 1], go.result.xy[:, :k + 1])
        diverged = np.linalg.norm(nogo.result.xy[:2] - go.result.xy[:2], axis=-1).max(axis=0) > 0
        assert diverged[k + 1:].any() and not diverged[:k + 1].any()


def _along(result: object, agent: int) -> np.ndarray:
    """(T,) metres travelled by ``agent`` (path length of its ground truth)."""
    xy = result.xy[agent]  # type: ignore[attr-defined]
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


@pytest.mark.unit
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_a_gives_way_only_when_b_goes(twins: Twins, case: tuple[InteractionKind, bool]) -> None:
    """A brakes after the decision when B goes, keeps going when B does not, and ends further along."""
    for nogo in twins[case]:
        go = nogo.twin
        assert go is not None
        k = int(nogo.row["decision_step"])  # type: ignore[call-overload]
        assert go.result.accel[0, k:].min() < -0.5
        assert nogo.result.accel[0, k:].min() >= -1.0
        assert _along(nogo.result, 0)[-1] > _along(go.result, 0)[-1] + 1.0


def _lateral(result: object, step: int) -> float:
    """B's offset from A, across A's heading, at ``step`` (metres)."""
    h = result.heading[0, step]  # type: ignore[attr-defined]
    d = result.xy[1, step] - result.xy[0, step]  # type: ignore[attr-defined]
    return float(-d[0] * math.sin(h) + d[1] * math.cos(h))


@pytest.mark.unit
@pytest.mark.parametrize("junction", [False, True], ids=["road", "junction"])
def test_cut_in_twins_end_in_a_s_lane_or_beside_it(twins: Twins, junction: bool) -> None:
    for nogo in twins[(InteractionKind.CUT_IN, junction)]:
        go = nogo.twin
        assert go is not None
        assert abs(_lateral(go.result, -1)) < 1.5 < abs(_lateral(nogo.result, -1))
        assert int(go.result.lc_start_step[1]) >= int(go.row["decision_step"])  # type: ignore[call-overload]
        assert int(nogo.result.lc_start_step[1]) == -1


@pytest.mark.unit
@pytest.mark.parametrize("kind", [InteractionKind.YIELD, InteractionKind.MERGE, InteractionKind.LEFT_TURN],
                         ids=["yield", "merge", "left-turn"])
def test_both_going_at_a_junction_is_a_conflict(twins: Twins, kind: InteractionKind) -> None:
    """A's future when B waits and B's future when it goes would share the conflict zone."""
    for nogo in twins[(kind, True)]:
        go = nogo.twin
        assert go is not None
        assert incoherent_conflict(nogo.design, nogo.result, go.result)
        assert not incoherent_conflict(nogo.design, nogo.result, nogo.result)  # the coherent "B waits" pair


@pytest.mark.unit
def test_decision_probability_rule() -> None:
    assert decision_probability(0.0, 0.0) == pytest.approx(0.5)
    assert decision_probability(1.0, 0.0) == pytest.approx(1.0 / (1.0 + math.exp(-1.5)))
    assert decision_probability(-1.0, 0.5) == pytest.approx(1.0 / (1.0 + math.exp(1.0)))
    assert decision_probability(1.0, 1.0) == P_MAX and decision_probability(-1.0, -1.0) == P_MIN


def _binomial_two_sided_p(k: int, n: int, p: float) -> float:
    """Exact two-sided binomial test: the probability of an outcome no likelier than ``k``."""
    logs = [math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) + i * math.log(p)
            + (n - i) * math.log1p(-p) for i in range(n + 1)]
    pmf = np.exp(np.array(logs))
    return float(min(1.0, pmf[pmf <= pmf[k] * (1 + 1e-9)].sum()))


@pytest.fixture(scope="module")
def thousand_rows(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, object]]:
    """The sidecar of 1,200 mixed hidden-intention scenes, seed 2024."""
    out = tmp_path_factory.mktemp("hidden") / "out"
    summary = generate(SynthConfig(out_dir=out, num_scenes=1200, seed=2024, kind=KindChoice.MIXED_HIDDEN, jobs=1))
    assert summary.num_scenes == 1200 and not summary.failed
    return pq.read_table(out / SIDECAR_NAME).to_pylist()


@pytest.mark.integration
def test_decision_frequencies_match_the_stated_probabilities(thousand_rows: list[dict[str, object]]) -> None:
    """Binomial tests at a fixed seed, per band of stated probability (a band's scenes share about one p).

    Within a band the count of "B goes" is a sum of Bernoullis whose probabilities differ a little; the
    binomial with the band's mean probability has the same mean and a larger variance, so the test is
    conservative. Reversing the rule (going with probability 1 - p) fails the outer bands.
    """
    p = np.array([r["decision_probability"] for r in thousand_rows], dtype=np.float64)
    goes = np.array([r["latent_decision"] for r in thousand_rows], dtype=bool)
    assert p.min() >= P_MIN and p.max() <= P_MAX
    edges = [P_MIN, 0.3, 0.5, 0.7, P_MAX + 1e-9]
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        band = (p >= lo) & (p < hi)
        n = int(band.sum())
        assert n >= 100, (lo, hi, n)
        pval = _binomial_two_sided_p(int(goes[band].sum()), n, float(p[band].mean()))
        assert pval > 1e-3, (lo, hi, n, int(goes[band].sum()), float(p[band].mean()), pval)
    # overall, with the exact mean and variance of the Poisson binomial
    z = (goes.sum() - p.sum()) / math.sqrt(float((p * (1 - p)).sum()))
    assert abs(z) < 3.3


@pytest.mark.integration
def test_both_modes_and_every_kind_occur(thousand_rows: list[dict[str, object]]) -> None:
    kinds = {(r["interaction"], r["is_junction"]) for r in thousand_rows}
    assert kinds == {(k.value, j) for k, j in CASES}
    for kind in InteractionKind:
        modes = {r["joint_mode"] for r in thousand_rows if r["interaction"] == kind.value}
        assert modes == set(JOINT_MODES[kind])


@pytest.mark.unit
def test_decision_draw_uses_the_stated_probability() -> None:
    seeds = [scene_seed(5, i) for i in range(4000)]
    for prob in (0.15, 0.8):
        freq = np.mean([decision_of(s, 0, prob) for s in seeds])
        assert abs(freq - prob) < 4 * math.sqrt(prob * (1 - prob) / len(seeds))


@pytest.mark.unit
def test_a_scene_without_twins_is_its_twin_of_the_same_decision(tmp_path: Path) -> None:
    single, double = tmp_path / "single", tmp_path / "twins"
    generate(SynthConfig(out_dir=single, num_scenes=3, seed=8, kind=KindChoice.MIXED_HIDDEN))
    summary = generate(SynthConfig(out_dir=double, num_scenes=3, seed=8, kind=KindChoice.MIXED_HIDDEN, twins=True))
    assert summary.num_scenes == 6 and sorted(p.name for p in (double / "data").iterdir()) == [
        f"{i}.csv" for i in sorted(range(1, 7), key=str)]
    rows = {r["scene_id"]: r for r in pq.read_table(single / SIDECAR_NAME).to_pylist()}
    for i in range(3):
        goes = bool(rows[str(i + 1)]["latent_decision"])
        twin = double / "data" / f"{2 * i + 1 + int(goes)}.csv"
        assert (single / "data" / f"{i + 1}.csv").read_bytes() == twin.read_bytes()


@pytest.mark.unit
def test_classic_kinds_have_no_hidden_labels(synth_dir: Path) -> None:
    for row in pq.read_table(synth_dir / SIDECAR_NAME).to_pylist():
        assert all(row[name] is None for name in ("latent_decision", "decision_probability", "joint_mode",
                                                  "decision_step", "mode_endpoints_xy", "twin_scene_id"))


@pytest.mark.unit
def test_twins_need_a_hidden_kind(tmp_path: Path) -> None:
    from cgtp_data.errors import ConfigError

    with pytest.raises(ConfigError, match="--twins needs a hidden-intention --kind"):
        generate(SynthConfig(out_dir=tmp_path / "o", num_scenes=2, kind=KindChoice.CUT_IN, twins=True))
