"""Hidden-intention labels (schema v2): from the scene into each agent's frame, through the store and back,
null elsewhere, and checked by the validator."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cgtp_data.config import StoreConfig
from cgtp_data.features.sample import build_sample
from cgtp_data.scene import IntentionLabels, Scene
from cgtp_data.store.manifest import SHARDS_DIR, new_manifest, write_manifest
from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.schema import Sample, StoreDims, sample_schema
from cgtp_data.store.validate import validate_store
from cgtp_data.store.writer import ShardWriter
from tests.cgtp_data.store.fakes import SMALL_FEATURES, make_scene, toy_lane_graph

F = SMALL_FEATURES
DIMS = StoreDims(F.t_obs, F.t_fut, F.num_others, F.num_lanes, F.goals_per_lane, F.goal_spacing_m)
COLUMNS = ["sample_id", "dataset", "latent_decision", "decision_probability", "joint_mode", "mode_endpoint_xy",
           "agent_a", "agent_b"]


def _labelled(scene: Scene, goes: bool = True, p: float = 0.3) -> Scene:
    """Mode ``goes`` ends where the scene's A and B really end; the other mode ends at A's and B's last
    observed positions (the origins of their frames)."""
    a, b = scene.track_a, scene.track_b
    real = np.stack([a.xy[-1], b.xy[-1]])
    now = np.stack([a.xy[scene.t_obs - 1], b.xy[scene.t_obs - 1]])
    ends = np.stack([now, real] if goes else [real, now])
    return replace(scene, intention=IntentionLabels(goes, p, "b-cuts-in" if goes else "b-keeps-lane", ends))


def _scene(i: int) -> Scene:
    return make_scene(f"sc{i}", i, f"sc{i}.csv", F.t_obs, F.t_fut, lane_graph=toy_lane_graph())


@pytest.mark.unit
@pytest.mark.parametrize("goes", [False, True], ids=["b-does-not-go", "b-goes"])
def test_mode_endpoints_go_into_each_agents_own_frame(goes: bool) -> None:
    sample = build_sample(_labelled(_scene(1), goes=goes, p=0.25), F)  # A and B end 6.5 m apart
    assert sample.latent_decision is goes and sample.decision_probability == 0.25
    assert sample.joint_mode == ("b-cuts-in" if goes else "b-keeps-lane")
    ends = sample.mode_endpoint_xy
    assert ends is not None and ends.shape == (2, 2, 2) and ends.dtype == np.float32
    real, now = int(goes), 1 - int(goes)
    # the real mode's endpoints are the agents' own future endpoints, in their own frames
    np.testing.assert_allclose(ends[real, 0], sample.agent_a.future_xy[-1], atol=1e-4)
    np.testing.assert_allclose(ends[real, 1], sample.agent_b.future_xy[-1], atol=1e-4)
    # the other mode's endpoints are the frames' origins
    np.testing.assert_allclose(ends[now], np.zeros((2, 2)), atol=1e-4)
    assert not np.allclose(sample.agent_a.future_xy[-1], sample.agent_b.future_xy[-1], atol=0.5)


@pytest.mark.unit
def test_a_scene_without_labels_gives_null_columns() -> None:
    sample = build_sample(_scene(4), F)
    assert (sample.latent_decision, sample.decision_probability, sample.joint_mode, sample.mode_endpoint_xy) == (
        None, None, None, None)


def _write(root: Path, samples: list[Sample]) -> Path:
    schema = sample_schema(DIMS, "intention-test")
    manifest = new_manifest("synthetic", "train", "intention-test", "test", {}, DIMS)
    with ShardWriter(root, lambda seq: f"{SHARDS_DIR}/train-c00000-{seq:04d}.parquet", schema, StoreConfig()) as writer:
        writer.write_samples(samples)
    manifest.shards.extend(writer.entries)
    manifest.complete = True
    manifest.source_count = len(samples)
    write_manifest(root, manifest)
    return root


@pytest.mark.unit
def test_labels_round_trip_and_nulls_decode_as_none_and_nan(tmp_path: Path) -> None:
    samples = [build_sample(_labelled(_scene(0), True, 0.8), F), build_sample(_scene(1), F),
               build_sample(_labelled(_scene(2), False, 0.4), F)]
    store = FeatureStore(_write(tmp_path / "store", samples))
    arrays = next(store.iter_decoded(columns=COLUMNS))
    assert arrays["latent_decision"].tolist() == [True, None, False]
    assert arrays["joint_mode"].tolist() == ["b-cuts-in", None, "b-keeps-lane"]
    np.testing.assert_allclose(arrays["decision_probability"][[0, 2]], [0.8, 0.4], rtol=1e-6)
    assert np.isnan(arrays["decision_probability"][1])
    assert arrays["mode_endpoint_xy"].shape == (3, 2, 2, 2)
    np.testing.assert_array_equal(arrays["mode_endpoint_xy"][0], samples[0].mode_endpoint_xy)
    np.testing.assert_array_equal(arrays["mode_endpoint_xy"][2], samples[2].mode_endpoint_xy)
    assert np.isnan(arrays["mode_endpoint_xy"][1]).all()
    assert validate_store(store.path).ok


def _problems(tmp_path: Path, sample: Sample) -> list[str]:
    report = validate_store(_write(tmp_path / "bad", [sample]))
    return [p.message for p in report.problems if p.check in ("labels", "finite")]


@pytest.mark.unit
@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"joint_mode": None}, "only partly set"),
        ({"decision_probability": None}, "only partly set"),
        ({"decision_probability": 1.0}, "outside (0, 1)"),
        ({"dataset": "argoverse"}, "not synthetic"),
    ],
    ids=["no-mode", "no-probability", "probability-one", "real-dataset"],
)
def test_validation_catches_bad_labels(tmp_path: Path, change: dict[str, object], words: str) -> None:
    good = build_sample(_labelled(_scene(5)), F)
    assert _problems(tmp_path / "good", good) == []
    problems = _problems(tmp_path, replace(good, **change))  # type: ignore[arg-type]
    assert any(words in p for p in problems), problems
