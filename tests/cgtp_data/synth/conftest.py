"""Fixtures for the generator tests: one small generated folder per session, and in-memory scenes."""

from __future__ import annotations

from pathlib import Path

import pytest

from cgtp_data.synth.config import KindChoice, SynthConfig
from cgtp_data.synth.generator import SceneOutput, generate, generate_scenes, scene_seed
from cgtp_data.synth.road_network import MapSize, SynthMap, cached_map
from cgtp_data.synth.scenarios import InteractionKind

SCENES_PER_CASE = 3


@pytest.fixture(scope="session")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ``cgtp-synth`` folder: 16 mixed scenes on the small map, seed 3."""
    out = tmp_path_factory.mktemp("synth") / "out"
    generate(SynthConfig(out_dir=out, num_scenes=16, seed=3, kind=KindChoice.MIXED))
    return out


@pytest.fixture(scope="session")
def small_map() -> SynthMap:
    return cached_map(MapSize.SMALL)


@pytest.fixture(scope="session")
def scenes_by_case(small_map: SynthMap) -> dict[tuple[InteractionKind, bool], list[SceneOutput]]:
    """A few in-memory scenes (ground truth kept) for every (kind, junction) that exists."""
    out: dict[tuple[InteractionKind, bool], list[SceneOutput]] = {}
    for kind in InteractionKind:
        for junction in (False, True):
            if kind is InteractionKind.LEFT_TURN and not junction:
                continue
            items = [(str(i + 1), scene_seed(11, i)) for i in range(SCENES_PER_CASE)]
            got = generate_scenes(small_map, items, (kind,), 1.0 if junction else 0.0)
            out[(kind, junction)] = [g for g in got if isinstance(g, SceneOutput)]
    return out
