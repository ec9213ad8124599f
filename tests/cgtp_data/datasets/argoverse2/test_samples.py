"""Samples built from the four real Argoverse 2 scenarios: frames, DFS lanes, goal candidates, labels."""

from __future__ import annotations

import numpy as np
import pytest

from cgtp_data.config import FeatureConfig, default_config_path, load_preprocess_config
from cgtp_data.features.frames import to_world
from cgtp_data.maps.lane_graph import LaneGraph
from cgtp_data.scene import Scene
from cgtp_data.store.schema import (
    AgentFeatures,
    Sample,
    StoreDims,
    decode_batch,
    sample_schema,
    samples_to_record_batch,
)
from cgtp_data.types import NDArrayF64
from tests.cgtp_data.datasets.argoverse2.conftest import SCENARIOS, TEST_SPLIT_SCENARIO

sample_module = pytest.importorskip("cgtp_data.features.sample")

ON_CENTERLINE_M = 0.03
"""Goal candidates must lie this close (metres) to their lane segment's centerline."""


@pytest.fixture(scope="module")
def av2_features() -> FeatureConfig:
    return load_preprocess_config(default_config_path("argoverse2")).features


@pytest.fixture(scope="module")
def av2_samples(av2_scenes: dict[str, Scene], av2_features: FeatureConfig) -> dict[str, Sample]:
    return {sid: sample_module.build_sample(scene, av2_features) for sid, scene in av2_scenes.items()}


def _distance_to_polyline(point: NDArrayF64, polyline: NDArrayF64) -> float:
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = np.clip(((point - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-12), 0.0, 1.0)
    return float(np.sqrt((((a + t[:, None] * ab) - point) ** 2).sum(axis=1)).min())


def _agents(sample: Sample) -> list[tuple[str, AgentFeatures]]:
    return [("A", sample.agent_a), ("B", sample.agent_b)]


@pytest.mark.integration
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_normalised_history_ends_at_the_origin_and_maps_back_to_the_track(
    av2_scenes: dict[str, Scene], av2_samples: dict[str, Sample], scenario_id: str
) -> None:
    scene, sample = av2_scenes[scenario_id], av2_samples[scenario_id]
    assert sample.agent_a.track_id == scene.track_a.track_id and sample.agent_b.track_id == "AV"
    for track, agent in ((scene.track_a, sample.agent_a), (scene.track_b, sample.agent_b)):
        t_obs = scene.t_obs
        np.testing.assert_array_equal(agent.history_xy[t_obs - 1], [0.0, 0.0])
        np.testing.assert_allclose(agent.world_to_agent[:2], track.xy[t_obs - 1])
        valid = agent.history_valid
        np.testing.assert_array_equal(valid, track.valid[:t_obs])
        back = to_world(agent.history_xy[valid].astype(np.float64), agent.world_to_agent)
        np.testing.assert_allclose(back, track.xy[:t_obs][valid], atol=1e-3)
        assert agent.box_is_default  # Argoverse 2 has no box sizes


@pytest.mark.integration
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_dfs_lanes_follow_the_maps_successor_links(
    av2_scenes: dict[str, Scene], av2_samples: dict[str, Sample], av2_features: FeatureConfig, scenario_id: str
) -> None:
    graph = av2_scenes[scenario_id].lane_graph
    assert isinstance(graph, LaneGraph)
    p, g = av2_features.num_lanes, av2_features.goals_per_lane
    for role, agent in _agents(av2_samples[scenario_id]):
        assert not agent.lane_fallback, f"agent {role} fell back to a virtual lane on a real map"
        ids = agent.goal_lane_segment_id.reshape(p, g)
        valid = agent.goal_valid.reshape(p, g)
        links = 0
        for lane in range(p):
            seq = ids[lane][valid[lane]].tolist()
            assert all(i in graph for i in seq)
            distinct = [x for k, x in enumerate(seq) if k == 0 or x != seq[k - 1]]
            assert len(set(distinct)) == len(distinct), f"agent {role} lane {lane} revisits a segment"
            for a, b in zip(distinct, distinct[1:], strict=False):
                # A segment shorter than the goal spacing may hold no candidate: allow one skipped hop.
                skipped = [
                    c
                    for c in graph.successors(a)
                    if graph.lane(c).length_m < av2_features.goal_spacing_m and b in graph.successors(c)
                ]
                assert b in graph.successors(a) or skipped, f"agent {role} lane {lane}: {a} -> {b} is no successor"
                links += 1
        assert int(agent.lane_valid.sum()) >= 1
        assert links > 0, f"agent {role}: no lane path crosses a segment boundary within its goals"


@pytest.mark.integration
@pytest.mark.parametrize("scenario_id", SCENARIOS)
def test_goal_candidates_lie_on_real_centerlines(
    av2_scenes: dict[str, Scene], av2_samples: dict[str, Sample], av2_features: FeatureConfig, scenario_id: str
) -> None:
    graph = av2_scenes[scenario_id].lane_graph
    assert isinstance(graph, LaneGraph)
    for role, agent in _agents(av2_samples[scenario_id]):
        keep = np.flatnonzero(agent.goal_valid)
        assert keep.size >= 100
        world = to_world(agent.goal_xy[keep].astype(np.float64), agent.world_to_agent)
        for point, lane_id in zip(world, agent.goal_lane_segment_id[keep].tolist(), strict=True):
            dist = _distance_to_polyline(point, graph.lane(lane_id).centerline)
            assert dist < ON_CENTERLINE_M, f"agent {role}: goal {point} is {dist:.3f} m off lane {lane_id}"
        # Consecutive candidates along each lane are about the goal spacing apart (paths are continuous;
        # a chord across a bend is a little shorter than the arc).
        p = av2_features.num_lanes
        for xy, valid in zip(agent.goal_xy.reshape(p, -1, 2), agent.goal_valid.reshape(p, -1), strict=True):
            step = np.hypot(*np.diff(xy[valid], axis=0).T)
            np.testing.assert_allclose(step, av2_features.goal_spacing_m, atol=0.05)


@pytest.mark.integration
def test_test_split_scenario_gives_a_sample_without_labels(av2_samples: dict[str, Sample]) -> None:
    sample = av2_samples[TEST_SPLIT_SCENARIO]
    assert not sample.has_future and sample.split == "test"
    for _, agent in _agents(sample):
        assert agent.goal_target_index == -1
        assert not agent.future_valid.any()
        assert not agent.future_xy.any()
    labelled = [s for sid, s in av2_samples.items() if sid != TEST_SPLIT_SCENARIO]
    for sample in labelled:
        assert sample.has_future
        assert sample.agent_a.goal_target_index >= 0 and sample.agent_a.future_valid.all()


@pytest.mark.integration
def test_samples_fit_the_store_schema_and_round_trip(
    av2_samples: dict[str, Sample], av2_features: FeatureConfig
) -> None:
    f = av2_features
    dims = StoreDims(f.t_obs, f.t_fut, f.num_others, f.num_lanes, f.goals_per_lane, f.goal_spacing_m)
    samples = [av2_samples[sid] for sid in SCENARIOS]
    batch = samples_to_record_batch(samples, sample_schema(dims))
    assert batch.num_rows == len(SCENARIOS)
    decoded = decode_batch(batch)
    np.testing.assert_array_equal(decoded["agent_a.goal_xy"][0], samples[0].agent_a.goal_xy)
