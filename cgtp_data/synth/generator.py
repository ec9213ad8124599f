"""Generate synthetic scenes: per-scene pure function, and the parallel run that writes a folder.

Determinism: scene ``i`` of a run with seed ``S`` draws everything from
``SeedSequence(S, spawn_key=(i,))`` (its *scene seed*), and attempt ``a`` of that scene from
``default_rng([scene_seed, a])``. Nothing depends on the worker that runs it, so the output is
byte-identical for every ``-j``.
"""

from __future__ import annotations

import copy
import logging
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from joblib import Parallel, delayed

from cgtp_data.datasets.synthetic.sidecar import (
    DATA_DIR,
    HIDDEN_SIDECAR_FIELDS,
    MAP_DIR,
    SIDECAR_NAME,
    SIDECAR_SCHEMA,
    SYNTH_CITY,
    SYNTH_MAP_FILE,
)
from cgtp_data.errors import ConfigError, SceneError
from cgtp_data.synth.config import NUM_STEPS, SynthConfig, SynthSummary
from cgtp_data.synth.hidden import branch_specs, check_branches, design_hidden_scene, joint_mode_label, mode_endpoints
from cgtp_data.synth.map_writer import write_map_xml
from cgtp_data.synth.observe import boxes_overlap, csv_text, observe, timestamps, track_ids, write_atomic
from cgtp_data.synth.road_network import MapSize, SynthMap, cached_map
from cgtp_data.synth.scenarios import JUNCTION_ONLY, Design, InteractionKind, design_scene, interaction_ok, is_junction
from cgtp_data.synth.simulator import SimResult, Simulation, VehicleSpec

log = logging.getLogger(__name__)

MAX_ATTEMPTS: Final = 40
CHUNK: Final = 64
BATCH: Final = 16


@dataclass(frozen=True)
class SceneOutput:
    """One generated scene: its CSV text and sidecar row (dict in ``SIDECAR_SCHEMA`` order).

    For a hidden-intention scene, ``counterfactual`` is the ground truth of the branch that was not
    written (the other decision); with twins, ``twin`` is the other branch's scene (B goes).
    """

    scene_id: str
    csv: str
    row: dict[str, object]
    attempts: int
    design: Design
    result: SimResult
    counterfactual: SimResult | None = None
    twin: SceneOutput | None = None


def scene_seed(seed: int, index: int) -> int:
    """The 63-bit seed of scene ``index`` of a run with ``seed``."""
    state = np.random.SeedSequence(seed, spawn_key=(index,)).generate_state(2, np.uint32)
    return int(((int(state[0]) << 32) | int(state[1])) & ((1 << 63) - 1))


def draw_kind(rng: np.random.Generator, kinds: tuple[InteractionKind, ...], junction_ratio: float
              ) -> tuple[InteractionKind, bool]:
    """Junction flag first (so the ratio holds for ``mixed``), then a kind that exists there."""
    junction = bool(rng.random() < junction_ratio)
    allowed = [k for k in kinds if junction or k not in JUNCTION_ONLY] or list(kinds)
    kind = allowed[int(rng.integers(0, len(allowed)))]
    return kind, junction or kind in JUNCTION_ONLY


def generate_scenes(
    smap: SynthMap, items: list[tuple[str, int]], kinds: tuple[InteractionKind, ...], junction_ratio: float,
    batch: int = BATCH, hidden: bool = False, twin_ids: list[str] | None = None,
) -> list[SceneOutput | SceneError]:
    """Design, simulate, verify and render scenes ``items`` = [(scene id, scene seed), ...].

    Attempts of up to ``batch`` scenes are simulated together; a scene whose attempt misses its
    interaction, its junction flag, or has overlapping boxes is redrawn with the next attempt.
    Each scene's output depends only on its id, seed, ``kinds``, ``junction_ratio`` and ``hidden``.

    ``hidden``: the hidden-intention designs (``cgtp_data.synth.hidden``); ``twin_ids`` (hidden only):
    write each scene twice, as ``items[j][0]`` with B not going and as ``twin_ids[j]`` with B going.

    Returns:
        One ``SceneOutput`` per item, or the ``SceneError`` of a scene that failed every attempt.
    """
    if hidden:
        return _generate_hidden(smap, items, kinds, junction_ratio, batch, twin_ids)
    if twin_ids is not None:
        raise ValueError("twin scenes exist only for the hidden-intention kinds")
    n = len(items)
    drawn = [draw_kind(np.random.default_rng([seed, 1 << 20]), kinds, junction_ratio) for _, seed in items]
    attempt = [0] * n
    fallback: list[tuple[Design, SimResult, int] | None] = [None] * n
    out: list[SceneOutput | SceneError | None] = [None] * n
    pending = list(range(n))
    while pending:
        group: list[tuple[int, Design, np.random.Generator]] = []
        rest: list[int] = []
        for j in pending:
            if len(group) >= batch:
                rest.append(j)
                continue
            design, rng, attempt[j] = _next_design(design_scene, smap, drawn[j], items[j][1], attempt[j])
            if design is None or rng is None:
                out[j] = _give_up(items[j], drawn[j][0], fallback[j])
            else:
                group.append((j, design, rng))
        pending = rest
        if not group:
            continue
        results = Simulation(smap, [(d.specs, rng) for _, d, rng in group]).run(NUM_STEPS)
        for (j, design, rng), result in zip(group, results, strict=True):
            attempt[j] += 1
            if is_junction(smap, result) != design.junction or not interaction_ok(smap, design, result):
                pending.append(j)
                continue
            length = np.array([sp.length for sp in design.specs])
            width = np.array([sp.width for sp in design.specs])
            if boxes_overlap(result.xy, result.heading, length, width).any():
                fallback[j] = fallback[j] or (design, result, attempt[j])
                pending.append(j)
                continue
            out[j] = _render(items[j][0], items[j][1], design, result, rng, attempt[j], near_miss=False)
        pending.sort()
    return [o if o is not None else SceneError("internal: scene not generated") for o in out]


def _next_design(
    design_fn: Callable[[SynthMap, InteractionKind, bool, np.random.Generator], Design | None],
    smap: SynthMap, drawn: tuple[InteractionKind, bool], seed: int, attempt: int,
) -> tuple[Design | None, np.random.Generator | None, int]:
    """The first attempt, from ``attempt`` on, whose design succeeds: (design, its generator, that attempt).

    Attempt k of a scene always draws from the generator seeded ``[seed, k]``, so a retry never
    depends on what other scenes of the batch did. (None, None, MAX_ATTEMPTS) when every attempt fails.
    """
    kind, junction = drawn
    while attempt < MAX_ATTEMPTS:
        rng = np.random.default_rng([seed, attempt])
        design = design_fn(smap, kind, junction, rng)
        if design is not None:
            return design, rng, attempt
        attempt += 1
    return None, None, attempt


def _generate_hidden(
    smap: SynthMap, items: list[tuple[str, int]], kinds: tuple[InteractionKind, ...], junction_ratio: float,
    batch: int, twin_ids: list[str] | None,
) -> list[SceneOutput | SceneError]:
    """``generate_scenes`` for the hidden-intention kinds: both branches of every attempt are simulated
    (as two scenes of the batch, each with a copy of the attempt's generator) and must both pass."""
    if twin_ids is not None and len(twin_ids) != len(items):
        raise ValueError(f"{len(twin_ids)} twin ids for {len(items)} scenes")
    n = len(items)
    drawn = [draw_kind(np.random.default_rng([seed, 1 << 20]), kinds, junction_ratio) for _, seed in items]
    attempt = [0] * n
    fallback: list[tuple[Design, tuple[SimResult, SimResult], int] | None] = [None] * n
    out: list[SceneOutput | SceneError | None] = [None] * n
    pending = list(range(n))
    while pending:
        group: list[tuple[int, Design]] = []
        sims: list[tuple[list[VehicleSpec], np.random.Generator]] = []
        rest: list[int] = []
        for j in pending:
            if len(group) >= batch:
                rest.append(j)
                continue
            design, rng, attempt[j] = _next_design(design_hidden_scene, smap, drawn[j], items[j][1], attempt[j])
            if design is None or rng is None:
                out[j] = _give_up_hidden(items[j], twin_ids[j] if twin_ids else None, drawn[j][0], fallback[j])
            else:
                group.append((j, design))
                # both branches start from the same generator state: identical until the decision
                sims += [(branch_specs(design, False), copy.deepcopy(rng)), (branch_specs(design, True), rng)]
        pending = rest
        if not group:
            continue
        results = Simulation(smap, sims).run(NUM_STEPS)
        for g, (j, design) in enumerate(group):
            attempt[j] += 1
            nogo, go = results[2 * g], results[2 * g + 1]
            failure = check_branches(smap, design, nogo, go)
            if failure is not None:
                if failure.startswith("the branches differ"):  # a determinism bug, not a bad draw
                    log.warning("scene %s attempt %d: %s; redrawn", items[j][0], attempt[j] - 1, failure)
                pending.append(j)
                continue
            length = np.array([sp.length for sp in design.specs])
            width = np.array([sp.width for sp in design.specs])
            if any(boxes_overlap(r.xy, r.heading, length, width).any() for r in (nogo, go)):
                fallback[j] = fallback[j] or (design, (nogo, go), attempt[j])
                pending.append(j)
                continue
            out[j] = _render_hidden(items[j], twin_ids[j] if twin_ids else None, design, (nogo, go), attempt[j],
                                    near_miss=False)
        pending.sort()
    return [o if o is not None else SceneError("internal: scene not generated") for o in out]


def _give_up_hidden(item: tuple[str, int], twin_id: str | None, kind: InteractionKind,
                    fallback: tuple[Design, tuple[SimResult, SimResult], int] | None) -> SceneOutput | SceneError:
    if fallback is not None:
        design, branches, attempt = fallback
        return _render_hidden(item, twin_id, design, branches, attempt, near_miss=True)
    return SceneError(f"scene {item[0]} (seed {item[1]}): no hidden-intention {kind.value} design passed its checks "
                      f"in {MAX_ATTEMPTS} attempts")


OBSERVE_STREAM: Final = 2
DECISION_STREAM: Final = 3


def decision_of(seed: int, attempt: int, probability: float) -> bool:
    """B's decision (True: goes) in attempt ``attempt`` of scene ``seed``: a draw from a stream of its own."""
    return bool(np.random.default_rng([seed, attempt, DECISION_STREAM]).random() < probability)


def _render_hidden(item: tuple[str, int], twin_id: str | None, design: Design, branches: tuple[SimResult, SimResult],
                   attempt: int, near_miss: bool) -> SceneOutput:
    """The written scene(s) of a hidden-intention attempt ``attempt - 1`` (twins: both branches).

    Observation noise, track ids and timestamps come from one stream per attempt, the same for both
    branches, so the observed rows of twins are byte-identical.
    """
    scene_id, seed = item
    hidden = design.hidden
    if hidden is None:
        raise ValueError("not a hidden-intention design")
    endpoints = mode_endpoints(*branches)

    def one(sid: str, goes: bool, twin: str | None) -> SceneOutput:
        rng = np.random.default_rng([seed, attempt - 1, OBSERVE_STREAM])
        base = _render(sid, seed, design, branches[int(goes)], rng, attempt, near_miss)
        row = dict(base.row)
        row.update(latent_decision=goes, decision_probability=round(hidden.probability, 6),
                   joint_mode=joint_mode_label(design.kind, goes), decision_step=hidden.decision_step,
                   mode_endpoints_xy=endpoints.round(4).tolist(), twin_scene_id=twin)
        return SceneOutput(sid, base.csv, row, attempt, design, branches[int(goes)], branches[1 - int(goes)])

    if twin_id is None:
        return one(scene_id, decision_of(seed, attempt - 1, hidden.probability), None)
    first = one(scene_id, False, twin_id)
    return replace(first, twin=one(twin_id, True, scene_id))


def _give_up(item: tuple[str, int], kind: InteractionKind, fallback: tuple[Design, SimResult, int] | None
             ) -> SceneOutput | SceneError:
    """After ``MAX_ATTEMPTS``: keep an attempt whose only fault was a box overlap, flagged near-miss."""
    scene_id, seed = item
    if fallback is not None:
        design, result, attempt = fallback
        rng = np.random.default_rng([seed, attempt, 1])
        return _render(scene_id, seed, design, result, rng, MAX_ATTEMPTS, near_miss=True)
    return SceneError(f"scene {scene_id} (seed {seed}): no {kind.value} design passed its checks in "
                      f"{MAX_ATTEMPTS} attempts")


def generate_scene(
    smap: SynthMap, scene_id: str, seed: int, kinds: tuple[InteractionKind, ...], junction_ratio: float
) -> SceneOutput:
    """One scene (see ``generate_scenes``).

    Raises:
        SceneError: no design passed its checks in ``MAX_ATTEMPTS`` attempts.
    """
    (result,) = generate_scenes(smap, [(scene_id, seed)], kinds, junction_ratio)
    if isinstance(result, SceneError):
        raise result
    return result


def _render(scene_id: str, seed: int, design: Design, result: SimResult, rng: np.random.Generator, attempts: int,
            near_miss: bool) -> SceneOutput:
    n = len(design.specs)
    noisy, detected = observe(result.xy, rng, av=1, always=(0, 1))
    ids = track_ids(n, rng, av=1)
    types = ["AGENT", "AV"] + ["OTHERS"] * (n - 2)
    ts = timestamps(NUM_STEPS, rng)
    text = csv_text(ts, ids, types, noisy, detected, SYNTH_CITY)
    a, b = design.specs[0], design.specs[1]
    row: dict[str, object] = {
        "scene_id": scene_id,
        "interaction": design.kind.value,
        "is_junction": design.junction,
        "near_miss": near_miss,
        "agent_length_m": round(a.length, 3),
        "agent_width_m": round(a.width, 3),
        "av_length_m": round(b.length, 3),
        "av_width_m": round(b.width, 3),
        "seed": seed,
        **dict.fromkeys(HIDDEN_SIDECAR_FIELDS),
    }
    return SceneOutput(scene_id, text, row, attempts, design, result)


def _chunk(
    map_size: MapSize, seed: int, first_id: int, indices: list[int], kinds: tuple[InteractionKind, ...],
    junction_ratio: float, data_dir: str, hidden: bool = False, twins: bool = False,
) -> list[tuple[int, list[dict[str, object]] | None, int, str]]:
    """Worker: generate and write the scenes ``indices``; returns (index, rows or None, attempts, error)."""
    smap = cached_map(map_size)
    ids = [first_id + 2 * i if twins else first_id + i for i in indices]
    items = [(str(sid), scene_seed(seed, i)) for sid, i in zip(ids, indices, strict=True)]
    twin_ids = [str(sid + 1) for sid in ids] if twins else None
    out: list[tuple[int, list[dict[str, object]] | None, int, str]] = []
    scenes = generate_scenes(smap, items, kinds, junction_ratio, hidden=hidden, twin_ids=twin_ids)
    for i, scene in zip(indices, scenes, strict=True):
        if isinstance(scene, SceneError):
            out.append((i, None, MAX_ATTEMPTS, str(scene)))
            continue
        written = [scene] if scene.twin is None else [scene, scene.twin]
        for one in written:
            write_atomic(Path(data_dir) / f"{one.scene_id}.csv", one.csv)
        out.append((i, [one.row for one in written], scene.attempts, ""))
    return out


def _prepare_out(cfg: SynthConfig) -> None:
    out = cfg.out_dir
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        ours = {DATA_DIR, MAP_DIR, SIDECAR_NAME}
        if not cfg.overwrite:
            raise ConfigError(f"--out {out} is not empty; pass --overwrite to replace its generated scenes")
        foreign = sorted(p.name for p in out.iterdir() if p.name not in ours)
        if foreign:
            raise ConfigError(f"--out {out} holds files cgtp-synth did not write ({', '.join(foreign[:5])}); "
                              "refusing to overwrite it")
        shutil.rmtree(out / DATA_DIR, ignore_errors=True)
        shutil.rmtree(out / MAP_DIR, ignore_errors=True)
        (out / SIDECAR_NAME).unlink(missing_ok=True)
    (out / DATA_DIR).mkdir(parents=True, exist_ok=True)
    (out / MAP_DIR).mkdir(parents=True, exist_ok=True)


def generate(cfg: SynthConfig) -> SynthSummary:
    """Write a map, ``cfg.num_scenes`` scene CSVs and the sidecar table into ``cfg.out_dir``.

    Raises:
        ConfigError: bad configuration or an output folder that cannot be used.
    """
    cfg.validate()
    t0 = time.perf_counter()
    _prepare_out(cfg)
    smap = cached_map(cfg.map_size)
    write_map_xml(smap.graph, cfg.out_dir / MAP_DIR / SYNTH_MAP_FILE)
    kinds = cfg.kind.kinds()
    ratio = cfg.effective_junction_ratio
    indices = list(range(cfg.num_scenes))
    chunk = max(1, min(CHUNK, -(-cfg.num_scenes // (4 * cfg.jobs))))
    batches = [indices[i:i + chunk] for i in range(0, len(indices), chunk)]
    data_dir = str(cfg.out_dir / DATA_DIR)
    tasks = (delayed(_chunk)(cfg.map_size, cfg.seed, cfg.first_scene_id, b, kinds, ratio, data_dir, cfg.kind.hidden,
                             cfg.twins) for b in batches)
    results: list[tuple[int, list[dict[str, object]] | None, int, str]] = []
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.num_scenes, unit="scene", desc="cgtp-synth")
    if cfg.jobs == 1:
        for task in tasks:
            fn, args, kwargs = task
            part = fn(*args, **kwargs)
            results.extend(part)
            if bar is not None:
                bar.update(len(part))
    else:
        for part in Parallel(n_jobs=cfg.jobs, return_as="generator")(tasks):
            results.extend(part)
            if bar is not None:
                bar.update(len(part))
    if bar is not None:
        bar.close()
    results.sort(key=lambda r: r[0])
    rows = [row for r in results if r[1] is not None for row in r[1]]
    table = pa.Table.from_pylist(rows, schema=SIDECAR_SCHEMA)
    sidecar = cfg.out_dir / SIDECAR_NAME
    tmp = sidecar.with_name(sidecar.name + ".tmp")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, sidecar)
    summary = SynthSummary(out_dir=cfg.out_dir, jobs=cfg.jobs, map_segments=len(smap.graph))
    summary.num_scenes = len(rows)
    step = 2 if cfg.twins else 1
    summary.failed = [(str(cfg.first_scene_id + step * i), why) for i, written, _, why in results if written is None]
    summary.attempts = sum(r[2] for r in results)
    for row in rows:
        hidden = row["latent_decision"] is not None
        kind = f"hidden-{row['interaction']}" if hidden else str(row["interaction"])
        summary.by_kind[kind] = summary.by_kind.get(kind, 0) + 1
        summary.junction += int(bool(row["is_junction"]))
        summary.near_miss += int(bool(row["near_miss"]))
        if hidden:
            summary.hidden += 1
            summary.goes += int(bool(row["latent_decision"]))
            summary.probability_sum += float(row["decision_probability"])  # type: ignore[arg-type]
    summary.elapsed_s = time.perf_counter() - t0
    for sid, why in summary.failed:
        log.warning("scene %s not generated: %s", sid, why)
    return summary
