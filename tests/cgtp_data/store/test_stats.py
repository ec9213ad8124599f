"""Store statistics: streaming histograms, known answers on the tiny builder store, PNG output."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.stats import Histogram, stats_columns, store_stats
from cgtp_data.viz.stats_plot import plot_store_stats
from tests.cgtp_data.store.shards_store import build_store


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> FeatureStore:
    return FeatureStore(build_store(tmp_path_factory.mktemp("stats") / "store"))


@pytest.mark.unit
def test_integer_histogram_percentiles_are_exact() -> None:
    values = np.array([0, 1, 1, 2, 2, 2, 3, 5, 5, 15])
    h = Histogram.for_counts("n", 15)
    h.add(values[:4])
    h.add(values[4:])
    for q in (10, 50, 90, 100):
        assert h.percentile(q) == np.percentile(values, q, method="inverted_cdf")
    assert h.min == 0 and h.max == 15 and h.mean == pytest.approx(values.mean())


@pytest.mark.unit
def test_fine_histogram_percentiles_are_within_a_bin() -> None:
    rng = np.random.default_rng(0)
    values = rng.exponential(2.0, 5000)
    h = Histogram("d", "m", 0.0, 10.0, 0.01)
    h.add(values)
    h.add(np.array([np.nan, np.inf]))  # ignored
    assert h.n == 5000
    for q in (50, 90, 99):
        assert h.percentile(q) == pytest.approx(np.percentile(values, q), abs=0.011)
    assert h.overflow == int((values >= 10.0).sum())
    assert h.percentile(100) == pytest.approx(values.max())  # from the overflow: the exact max
    assert h.fraction_at_most(1.0) == pytest.approx((values <= 1.0).mean(), abs=1e-3)


@pytest.mark.unit
def test_known_answers_on_the_builder_store(store: FeatureStore) -> None:
    s = store_stats(store)
    assert s.num_samples == 7 and s.with_future == 6
    a, b = s.agents["agent_a"], s.agents["agent_b"]
    assert a.samples == 7 and a.fallback == 1 and a.fallback_rate == pytest.approx(1 / 7)
    # straight0..2 have A, B and the two neighbours C and D; the others only A and B.
    assert a.agents_present.max == 4 and a.agents_present.min == 2
    assert a.agents_present.total == 3 * 4 + 4 * 2
    # A drives 10 m/s on the straight road: 30 future steps at 10 Hz make 30 m.
    assert a.future_length_m.max == pytest.approx(30.0, abs=1e-3)
    assert a.speed_mps.max == pytest.approx(10.0, abs=1e-3)
    assert a.future_mean_speed_mps.max == pytest.approx(10.0, abs=1e-3)
    assert a.with_endpoint == 6 and b.with_endpoint == 6  # the test-split sample has no endpoint
    # A's futures follow the lanes: every endpoint is within half the 0.5 m spacing of a candidate.
    assert a.endpoint_to_candidate_m.max <= 0.25 + 1e-6
    # B beside the dead end drives 3 m off its only lane.
    assert b.endpoint_to_candidate_m.max == pytest.approx(3.0, abs=1e-3)
    d = s.to_dict()
    assert d["agents"]["agent_a"]["endpoint_coverage"]["within_0.25_m"] == 1.0
    assert d["agents"]["agent_b"]["valid_lanes"]["max"] == 2


@pytest.mark.unit
def test_stats_read_only_the_leaves_they_need_row_group_by_row_group(store: FeatureStore,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[list[str] | None] = []
    original = FeatureStore.read_row_group

    def spy(self: FeatureStore, ref, columns=None):  # type: ignore[no-untyped-def]
        seen.append(list(columns) if columns else None)
        return original(self, ref, columns)

    monkeypatch.setattr(FeatureStore, "read_row_group", spy)
    store_stats(store)
    assert len(seen) == len(store.row_groups()) == 5
    assert all(cols == stats_columns() for cols in seen)
    assert "agent_a.agent_vectors" not in stats_columns()


@pytest.mark.unit
def test_plots_are_written_one_png_per_metric(store: FeatureStore, tmp_path: Path) -> None:
    paths = plot_store_stats(store_stats(store), tmp_path / "plots")
    assert [p.name for p in paths] == sorted(f"stats_{n}.png" for n in (
        "agents_present", "valid_lanes", "valid_goals", "future_length_m", "speed_mps", "future_mean_speed_mps",
        "endpoint_to_candidate_m"))
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000 for p in paths)
