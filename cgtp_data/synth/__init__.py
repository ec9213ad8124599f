"""Synthetic interactive driving scenes in the Argoverse 1 on-disk format (``cgtp-synth``).

Modules, in data-flow order: ``road_network`` (the map), ``routes``, ``simulator`` (IDM / MOBIL
traffic), ``scenarios`` (scene designs and their checks), ``observe`` (noise, detections, CSV),
``map_writer`` (XML), ``generator`` (the parallel run), ``plot``. See ``docs/synthetic.md``.
"""

from cgtp_data.synth.config import KindChoice, SynthConfig, SynthSummary
from cgtp_data.synth.generator import generate
from cgtp_data.synth.road_network import MapSize
from cgtp_data.synth.scenarios import InteractionKind

__all__ = ["InteractionKind", "KindChoice", "MapSize", "SynthConfig", "SynthSummary", "generate"]
