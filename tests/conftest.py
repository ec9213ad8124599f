"""Shared fixtures: the real dataset samples in ../shared/data, and tiny scene builders."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


def _shared_data_dir() -> Path:
    return Path(os.environ.get("CGTP_SHARED_DATA", REPO_ROOT.parent / "shared" / "data")).resolve()


@pytest.fixture(scope="session", autouse=True)
def _private_map_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Parsed maps of the tests go to a folder of this session, not the user's ``~/.cache/cgtp/maps``."""
    if "CGTP_MAP_CACHE" not in os.environ:
        os.environ["CGTP_MAP_CACHE"] = str(tmp_path_factory.mktemp("map-cache"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real samples folder (``CGTP_SHARED_DATA``, default ``../shared/data``); skips if absent."""
    path = _shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"real dataset samples not found at {path}; set CGTP_SHARED_DATA to their folder")
    return path
