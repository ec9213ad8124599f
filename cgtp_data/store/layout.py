"""How shards are laid out: row bounds and compression (``[store]`` of a preprocessing config).

It lives in ``store/`` because the writers need it and ``store/`` imports nothing above itself;
``cgtp_data.config`` re-exports it as part of :class:`~cgtp_data.config.PreprocessConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass

from cgtp_data.errors import ConfigError


@dataclass(frozen=True)
class StoreConfig:
    """How shards are laid out on disk.

    Attributes:
        rows_per_shard: a shard is closed after this many rows.
        rows_per_row_group: rows per Parquet row group (the streaming unit of readers).
        compression: Parquet codec.
        compression_level: codec level.
    """

    rows_per_shard: int = 4096
    rows_per_row_group: int = 256
    compression: str = "zstd"
    compression_level: int = 1

    def validate(self) -> None:
        if self.rows_per_shard < 1 or self.rows_per_row_group < 1:
            raise ConfigError("[store] rows_per_shard and rows_per_row_group must be >= 1")
        if self.rows_per_row_group > self.rows_per_shard:
            raise ConfigError("[store] rows_per_row_group must not exceed rows_per_shard")
