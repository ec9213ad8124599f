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
        # hidden-intention scenes only (``cgtp_data.synth.hidden``); null for the other kinds
        pa.field("latent_decision", pa.bool_(), nullable=True),  # B goes
        pa.field("decision_probability", pa.float64(), nullable=True),  # P(B goes), as designed
        pa.field("joint_mode", pa.string(), nullable=True),  # label of the written branch's joint mode
        pa.field("decision_step", pa.int32(), nullable=True),  # branches identical up to this step
        # (2 modes: B does not go, B goes) x (2 agents: A, B) x (x, y), world metres, at the last step
        pa.field("mode_endpoints_xy", pa.list_(pa.list_(pa.list_(pa.float64(), 2), 2), 2), nullable=True),
        pa.field("twin_scene_id", pa.string(), nullable=True),  # --twins: the other branch's scene
    ]
)

HIDDEN_SIDECAR_FIELDS: Final = (
    "latent_decision",
    "decision_probability",
    "joint_mode",
    "decision_step",
    "mode_endpoints_xy",
    "twin_scene_id",
)
"""Nullable columns, written for hidden-intention scenes only; a sidecar without them (older
``cgtp-synth``) reads as all null."""
