"""The package imports and its entry points are declared."""

import tomllib

import pytest

from tests.conftest import REPO_ROOT


@pytest.mark.unit
def test_console_scripts_declared() -> None:
    data = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())
    scripts = data["project"]["scripts"]
    assert set(scripts) >= {"cgtp-synth", "cgtp-preprocess", "cgtp-train", "cgtp-eval", "cgtp-shards"}


@pytest.mark.unit
def test_shared_data_fixture(shared_data) -> None:
    assert (shared_data / "argoverse1" / "forecasting_sample").is_dir()
