"""Fixtures for the Argoverse 2 adapter tests: the four real scenarios in ``../shared/data/argoverse2``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from cgtp_data.datasets.argoverse2.adapter import Argoverse2Adapter
from cgtp_data.datasets.base import AdapterOptions
from cgtp_data.scene import Scene

SCENARIOS = (
    "00a0ec58-1fb9-4a2b-bfd7-f4e5da7a9eff",
    "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca",
    "0a0af725-fbc3-41de-b969-3be718f694e2",  # test split: only the 50 observed steps
    "0a1e6f0a-1817-4a98-b02e-db8c9327d151",  # the 18-column layout (map_id, slice_id)
)
TEST_SPLIT_SCENARIO = SCENARIOS[2]
WIDE_LAYOUT_SCENARIO = SCENARIOS[3]


def options(raw_dir: Path, **overrides: object) -> AdapterOptions:
    base = AdapterOptions(raw_dir=raw_dir, map_dir=None, use_map=True, split="val", t_obs=50, t_fut=60)
    return replace(base, **overrides)  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def av2_dir(shared_data: Path) -> Path:
    path = shared_data / "argoverse2"
    if not path.is_dir():
        pytest.skip(f"Argoverse 2 samples not found at {path}")
    return path


@pytest.fixture(scope="session")
def av2_adapter(av2_dir: Path) -> Argoverse2Adapter:
    return Argoverse2Adapter(options(av2_dir))


@pytest.fixture(scope="session")
def av2_scenes(av2_adapter: Argoverse2Adapter) -> dict[str, Scene]:
    """The four real scenes, loaded once for the session, keyed by scenario id."""
    return {s.path.parent.name: av2_adapter.load_scene(s) for s in av2_adapter.list_sources()}


def map_path(av2_dir: Path, scenario_id: str) -> Path:
    return av2_dir / scenario_id / f"log_map_archive_{scenario_id}.json"


def dummy_map_path(av2_dir: Path) -> Path:
    found = sorted(av2_dir.glob("dummy_log_map_*/log_map_archive_*.json"))
    if not found:
        pytest.skip(f"the devkit dummy map is not under {av2_dir}")
    return found[0]
