"""Fixtures of the model tests: tiny feature stores built with the shard schema."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.cgtp_model.store_builder import TINY_DIMS, build_store


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """48 samples, 3 shards of 16 rows in row groups of 8 (tiny dims: T_obs 6, T_fut 8, O 3, P 2, G 40)."""
    return build_store(tmp_path_factory.mktemp("store") / "tiny", 48, TINY_DIMS, rows_per_shard=16,
                       rows_per_row_group=8, seed=0)
