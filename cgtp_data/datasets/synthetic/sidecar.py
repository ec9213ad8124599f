"""The sidecar table ``cgtp-synth`` writes next to its scenes: one row per scene.

File: ``<out>/synthetic_scenes.parquet``. Written by ``cgtp_data.synth``, read by the synthetic
adapter. Layout of a ``cgtp-synth --out DIR`` folder::

    DIR/data/<scene_id>.csv                               Argoverse 1 sequence CSVs
    DIR/map/pruned_argoverse_SYN_10001_vector_map.xml     Argoverse 1 vector map (city ``SYN``)
    DIR/synthetic_scenes.parquet                          this table
"""

from __future__ import annotations

from typing import Final

import pyarrow as pa

SIDECAR_NAME: Final = "synthetic_scenes.parquet"
DATA_DIR: Final = "data"
MAP_DIR: Final = "map"
SYNTH_CITY: Final = "SYN"
SYNTH_MAP_FILE: Final = "pruned_argoverse_SYN_10001_vector_map.xml"

SIDECAR_SCHEMA: Final = pa.schema(
    [
        pa.field("scene_id", pa.string(), nullable=False),  # the CSV's stem
        pa.field("interaction", pa.string(), nullable=False),  # cut-in | yield | merge | left-turn
        pa.field("is_junction", pa.bool_(), nullable=False),
        pa.field("near_miss", pa.bool_(), nullable=False),  # boxes may overlap in ground truth
        pa.field("agent_length_m", pa.float64(), nullable=False),  # A (AGENT) box
        pa.field("agent_width_m", pa.float64(), nullable=False),
        pa.field("av_length_m", pa.float64(), nullable=False),  # B (AV) box
        pa.field("av_width_m", pa.float64(), nullable=False),
        pa.field("seed", pa.int64(), nullable=False),  # the scene's own seed
    ]
)
