"""Build small, plausible feature stores for the model tests and benchmarks.

A sample is a two-lane road: A drives in its lane (x = 0 in its frame), B starts in the lane to
A's right, 4-10 m behind, and either cuts in (moves to A's lane) or keeps its lane; A slows down
when B cuts in. Goal candidates are the two lanes' centre lines every ``goal_spacing_m``; histories
run along +y; futures end near a candidate. Written with the shard schema v1 and a manifest,
without the preprocessing pipeline (``cgtp_model`` may only rely on ``cgtp_data.store``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cgtp_data.config import StoreConfig
from cgtp_data.store.manifest import SHARDS_DIR, new_manifest, write_manifest
from cgtp_data.store.schema import (
    F_A,
    AgentFeatures,
    Sample,
    StoreDims,
    sample_schema,
)
from cgtp_data.store.writer import ShardWriter

TINY_DIMS = StoreDims(t_obs=6, t_fut=8, num_others=3, num_lanes=2, goals_per_lane=40, goal_spacing_m=0.5)
DT_S = 0.1
LANE_WIDTH_M = 3.5


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _to_agent(p_world: np.ndarray, w2a: np.ndarray) -> np.ndarray:
    return (p_world - w2a[:2]) @ _rot(w2a[2]).T


def _to_world(p_agent: np.ndarray, w2a: np.ndarray) -> np.ndarray:
    return p_agent @ _rot(w2a[2]) + w2a[:2]


def _vectors(track: np.ndarray, valid: np.ndarray, index: int, obj_type: int) -> tuple[np.ndarray, np.ndarray]:
    t = len(track)
    vec = np.zeros((t - 1, F_A), dtype=np.float32)
    vec[:, 0:2] = track[:-1]
    vec[:, 2:4] = track[1:]
    vec[:, 4] = np.arange(1, t)
    vec[:, 5] = obj_type
    vec[:, 6] = index
    vvalid = valid[:-1] & valid[1:]
    vec[~vvalid] = 0.0
    return vec, vvalid


def _agent(
    dims: StoreDims,
    w2a: np.ndarray,
    world_tracks: list[np.ndarray],
    lane_x: list[float],
    lane_ids: list[int],
    track_ids: list[str],
    future_world: np.ndarray,
    rng: np.random.Generator,
) -> AgentFeatures:
    """One agent block from world tracks (index 0 = itself, 1 = partner) and lanes at x = lane_x (own frame)."""
    t_obs, t_fut, o1 = dims.t_obs, dims.t_fut, dims.num_agents
    vecs = np.zeros((o1, t_obs - 1, F_A), dtype=np.float32)
    vvalid = np.zeros((o1, t_obs - 1), dtype=bool)
    ids = [""] * o1
    for m, (track, tid) in enumerate(zip(world_tracks[:o1], track_ids[:o1], strict=True)):
        local = _to_agent(track, w2a).astype(np.float32)
        valid = np.ones(t_obs, dtype=bool)
        if m >= 2 and rng.random() < 0.3:
            valid[: rng.integers(1, t_obs - 2)] = False
        vecs[m], vvalid[m] = _vectors(local, valid, m, 1)
        ids[m] = tid
    history = _to_agent(world_tracks[0], w2a).astype(np.float32)
    future = _to_agent(future_world, w2a).astype(np.float32)
    p, g = dims.num_lanes, dims.goals_per_lane
    goal_xy = np.zeros((p, g, 2), dtype=np.float32)
    goal_valid = np.zeros((p, g), dtype=bool)
    seg_id = np.full((p, g), -1, dtype=np.int64)
    lane_valid = np.zeros(p, dtype=bool)
    for j, (x, lid) in enumerate(zip(lane_x[:p], lane_ids[:p], strict=True)):
        goal_xy[j, :, 0] = x
        goal_xy[j, :, 1] = np.arange(g) * dims.goal_spacing_m
        goal_valid[j] = True
        seg_id[j] = lid + (np.arange(g) * dims.goal_spacing_m // 10).astype(np.int64) * 1000
        lane_valid[j] = True
    goal_xy[~goal_valid] = 0.0
    flat_goals = goal_xy.reshape(-1, 2)
    flat_valid = goal_valid.reshape(-1)
    endpoint = future[-1]
    dist = np.linalg.norm(flat_goals - endpoint, axis=1)
    dist[~flat_valid] = np.inf
    target = int(np.argmin(dist))
    velocity = (history[-1] - history[-2]) / DT_S
    return AgentFeatures(
        track_id=track_ids[0],
        object_type="vehicle",
        world_to_agent=w2a.astype(np.float64),
        box_length_width=np.array([4.5, 2.0], dtype=np.float32),
        box_is_default=False,
        history_xy=history,
        history_valid=np.ones(t_obs, dtype=bool),
        future_xy=future,
        future_valid=np.ones(t_fut, dtype=bool),
        velocity_xy=velocity.astype(np.float32),
        agent_vectors=vecs,
        agent_vectors_valid=vvalid,
        agent_track_ids=tuple(ids),
        lane_valid=lane_valid,
        goal_xy=flat_goals.copy(),
        goal_valid=flat_valid.copy(),
        goal_lane_segment_id=seg_id.reshape(-1),
        goal_lane_flags=np.zeros(p * g, dtype=np.uint8),
        goal_target_index=target,
        goal_target_offset=(endpoint - flat_goals[target]).astype(np.float32),
        lane_fallback=False,
    )


def make_sample(index: int, dims: StoreDims, rng: np.random.Generator) -> Sample:
    """One cut-in / lane-keep sample (see the module docstring)."""
    t_obs, t_fut = dims.t_obs, dims.t_fut
    heading = rng.uniform(-math.pi, math.pi)
    w2a_a = np.array([rng.uniform(-500, 500), rng.uniform(-500, 500), math.pi / 2 - heading])
    cut_in = bool(rng.random() < 0.5)
    v_a = rng.uniform(6.0, 9.0)
    v_b = v_a + rng.uniform(0.5, 2.5)
    gap = rng.uniform(4.0, 10.0)
    steps_h = np.arange(-(t_obs - 1), 1) * DT_S
    steps_f = np.arange(1, t_fut + 1) * DT_S
    # Everything below in A's frame first.
    a_hist = np.stack([np.zeros_like(steps_h), v_a * steps_h], axis=1)
    v_a_fut = v_a * (0.7 if cut_in else 1.0)
    a_fut = np.stack([rng.normal(0, 0.1) * steps_f, v_a_fut * steps_f], axis=1)
    b_hist = np.stack([np.full_like(steps_h, LANE_WIDTH_M), -gap + v_b * steps_h], axis=1)
    shift = np.clip(steps_f / steps_f[-1], 0, 1) if cut_in else np.zeros_like(steps_f)
    b_fut = np.stack([LANE_WIDTH_M * (1 - shift), -gap + v_b * steps_f], axis=1)
    others = []
    for m in range(dims.num_others - 1):
        x0 = rng.choice([0.0, LANE_WIDTH_M])
        y0 = rng.uniform(15, 60) * rng.choice([-1, 1]) + m
        v = rng.uniform(5, 10)
        others.append(np.stack([np.full_like(steps_h, x0), y0 + v * steps_h], axis=1))
    to_world_a = lambda p: _to_world(p, w2a_a)  # noqa: E731
    origin_b = to_world_a(b_hist[-1])
    w2a_b = np.array([origin_b[0], origin_b[1], w2a_a[2]])
    tracks_world_a = [to_world_a(a_hist), to_world_a(b_hist)] + [to_world_a(o) for o in others]
    tracks_world_b = [tracks_world_a[1], tracks_world_a[0]] + tracks_world_a[2:]
    ids = [f"A{index}", f"B{index}"] + [f"O{index}_{m}" for m in range(len(others))]
    ids_b = [ids[1], ids[0]] + ids[2:]
    lane_ids = [1000 * index + 1, 1000 * index + 2]
    agent_a = _agent(dims, w2a_a, tracks_world_a, [0.0, LANE_WIDTH_M], lane_ids, ids, to_world_a(a_fut), rng)
    agent_b = _agent(dims, w2a_b, tracks_world_b, [0.0, -LANE_WIDTH_M], [lane_ids[1], lane_ids[0]], ids_b,
                     to_world_a(b_fut), rng)
    return Sample(
        sample_id=f"synthetic/s{index:05d}/A{index}/B{index}",
        dataset="synthetic",
        split="train",
        scene_id=f"s{index:05d}",
        city="TEST",
        source_file=f"s{index:05d}.csv",
        has_future=True,
        interaction="cut_in" if cut_in else "lane_keep",
        is_junction=False,
        relation=None,
        agent_a=agent_a,
        agent_b=agent_b,
    )


def build_store(
    root: Path,
    num_samples: int,
    dims: StoreDims = TINY_DIMS,
    rows_per_shard: int = 64,
    rows_per_row_group: int = 16,
    seed: int = 0,
    type_b: Callable[[int], str] | None = None,
) -> Path:
    """Write a store of ``num_samples`` samples under ``root`` with the real shard writer; returns ``root``.

    ``type_b(i)``: the object type of sample ``i``'s agent B (default: every agent is a vehicle).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    config_hash = "test" + hashlib.sha256(f"{dims}{seed}".encode()).hexdigest()[:12]
    schema = sample_schema(dims, config_hash)
    manifest = new_manifest("synthetic", "train", config_hash, "test", {"builder": "tests"}, dims)
    store_config = StoreConfig(rows_per_shard=rows_per_shard, rows_per_row_group=rows_per_row_group)
    with ShardWriter(root, lambda seq: f"{SHARDS_DIR}/train-w0-{seq:05d}.parquet", schema, store_config) as writer:
        for start in range(0, num_samples, rows_per_row_group):
            stop = min(num_samples, start + rows_per_row_group)
            samples = [make_sample(i, dims, rng) for i in range(start, stop)]
            if type_b is not None:
                samples = [dataclasses.replace(s, agent_b=dataclasses.replace(s.agent_b, object_type=type_b(i)))
                           for i, s in zip(range(start, stop), samples, strict=True)]
            writer.write_samples(samples)
    manifest.shards.extend(writer.entries)
    manifest.complete = True
    manifest.source_count = num_samples
    write_manifest(root, manifest)
    return root
