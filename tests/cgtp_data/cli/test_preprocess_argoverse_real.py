"""`cgtp-preprocess --no-map` on the 69 real Argoverse 1 sequences: every file a sample, gaps masked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pytest

from cgtp_data.cli.preprocess import main
from cgtp_data.store.reader import FeatureStore

T_OBS = 20


@pytest.fixture(scope="module")
def real_store(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FeatureStore]:
    raw = shared_data / "argoverse1" / "forecasting_sample"
    out = tmp_path_factory.mktemp("av1real") / "store"
    assert main(["--dataset", "argoverse", "--raw-dir", str(raw), "--out", str(out), "--no-map", "--no-progress",
                 "--max-failures", "0"]) == 0
    return raw, FeatureStore(out)


@pytest.mark.integration
def test_every_real_file_gives_a_sample_with_the_agent_at_the_origin(real_store: tuple[Path, FeatureStore]) -> None:
    raw, store = real_store
    assert len(list(raw.glob("*.csv"))) == 69 and len(store) == 69 and store.manifest.num_errors == 0
    rows = next(iter([_all(store)]))
    hist = rows["agent_a.history_xy"]
    np.testing.assert_allclose(hist[:, -1], 0.0, atol=1e-5)
    assert rows["agent_a.history_valid"][:, -1].all()
    assert rows["agent_a.lane_fallback"].all() and rows["agent_b.lane_fallback"].all()
    assert sorted(rows["source_file"]) == sorted(p.name for p in raw.glob("*.csv"))


def _all(store: FeatureStore) -> dict[str, np.ndarray]:
    parts = list(store.iter_decoded(columns=["sample_id", "source_file", "agent_a", "agent_b"]))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@pytest.mark.integration
def test_real_track_gaps_are_masked_not_interpolated(real_store: tuple[Path, FeatureStore]) -> None:
    raw, store = real_store
    rows = _all(store)
    gaps_seen = 0
    for i, name in enumerate(rows["source_file"]):
        table = pacsv.read_csv(raw / name).to_pydict()
        grid = sorted(set(table["TIMESTAMP"]))[:T_OBS]
        step = {t: k for k, t in enumerate(grid)}
        present: dict[str, np.ndarray] = {}
        for t, tid in zip(table["TIMESTAMP"], table["TRACK_ID"], strict=True):
            if t in step:
                present.setdefault(str(tid), np.zeros(T_OBS, dtype=bool))[step[t]] = True
        for agent in ("agent_a", "agent_b"):
            ids = rows[f"{agent}.agent_track_ids"][i]
            valid = rows[f"{agent}.agent_vectors_valid"][i]  # (O+1, T_obs-1)
            vectors = rows[f"{agent}.agent_vectors"][i]
            for k, tid in enumerate(ids):
                if not tid:
                    assert not valid[k].any()
                    continue
                seen = present[str(tid)]
                expected = seen[:-1] & seen[1:]  # a vector needs both of its end points observed
                np.testing.assert_array_equal(valid[k], expected, err_msg=f"{name} {agent} track {tid}")
                assert not vectors[k][~valid[k]].any(), "masked vectors must be zeros"
                gaps_seen += int((~seen[seen.argmax():]).sum())  # missing steps after the track appeared
        hist_valid = rows["agent_a.history_valid"][i]
        agent_id = rows["agent_a.agent_track_ids"][i][0]
        np.testing.assert_array_equal(hist_valid, present[str(agent_id)], err_msg=name)
    assert gaps_seen > 0, "the real sample has tracks with gaps; none were seen"
