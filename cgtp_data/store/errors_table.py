"""Schema of the error table: one row per scene that could not make a sample."""

from __future__ import annotations

from typing import Final

import pyarrow as pa

ERROR_SCHEMA: Final = pa.schema(
    [
        pa.field("source_file", pa.string(), nullable=False),  # relative to --raw-dir
        pa.field("source_key", pa.string(), nullable=False),  # file, or file#record
        pa.field("stage", pa.string(), nullable=False),  # cgtp_data.errors.Stage value
        pa.field("error_type", pa.string(), nullable=False),  # exception class name
        pa.field("reason", pa.string(), nullable=False),  # the message
        pa.field("scene_id", pa.string(), nullable=True),
    ]
)
