"""The shard schema in code matches its JSON snapshots in data_schemas/."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from cgtp_data.store.schema import SCHEMA_VERSION

SNAPSHOTS = Path(__file__).resolve().parents[3] / "data_schemas"


def _regenerate_module():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("regenerate", SNAPSHOTS / "regenerate.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.unit
def test_snapshots_match_the_code() -> None:
    expected = _regenerate_module().snapshots()
    assert expected, "no pipeline configs found"
    for path, text in expected.items():
        assert path.is_file(), f"{path.name} missing: run python data_schemas/regenerate.py"
        assert path.read_text() == text, (
            f"{path.name} differs from the schema in code: bump SCHEMA_VERSION if the change is real, then run "
            "python data_schemas/regenerate.py"
        )


@pytest.mark.unit
def test_snapshot_records_version_and_argoverse_shapes() -> None:
    doc = json.loads((SNAPSHOTS / f"sample_v{SCHEMA_VERSION}_argoverse.json").read_text())
    assert doc["schema_version"] == SCHEMA_VERSION and doc["dims"]["t_obs"] == 20
    agent = next(f for f in doc["fields"] if f["name"] == "agent_a")["type"]["struct"]
    goal = next(f for f in agent if f["name"] == "goal_xy")
    assert goal["shape"] == [1200, 2] and goal["type"] == {"fixed_size_list": "float", "size": 2400}
    vectors = next(f for f in agent if f["name"] == "agent_vectors")
    assert vectors["shape"] == [15, 19, 7] and vectors["type"]["size"] == 15 * 19 * 7
