"""Argoverse 1 vector map (OSM-like XML) -> :class:`~cgtp_data.maps.lane_graph.LaneGraph`.

Format (SPEC section 7)::

    <ArgoverseVectorMap>
      <node id="0" x="2662.1" y="1190.4" height="0.0"/>          # height optional, ignored
      <way lane_id="9604854">
        <tag k="has_traffic_control" v="False"/>                  # True | False
        <tag k="turn_direction" v="NONE"/>                        # LEFT | RIGHT | NONE
        <tag k="is_intersection" v="False"/>                      # True | False
        <tag k="l_neighbor_id" v="None"/>                         # lane id | None
        <tag k="r_neighbor_id" v="9604855"/>
        <nd ref="0"/> <nd ref="1"/> ...                           # ordered centerline, >= 2 nodes
        <tag k="predecessor" v="9604853"/>                        # one tag per lane; 0 or more
        <tag k="successor" v="9604860"/>
      </way>
    </ArgoverseVectorMap>

The file is parsed with ``defusedxml`` (entity declarations and external references are refused,
so "billion laughs" and XXE files fail at once instead of expanding), streaming into a small
target instead of building an element tree. Node references are resolved after the whole file is
read, so node and way order does not matter. Map files are named
``pruned_argoverse_<CITY>_<ID>_vector_map.xml``; :func:`find_city_map` looks one up by city.

A way with fewer than 2 nodes cannot be a centerline: it is skipped with a warning that names it
(one bad way must not fail every scene of its city), and noted in :attr:`ParsedMap.notes`, which
the adapter reports to the run summary. :func:`load_vector_map` goes through the parsed-map cache
(:mod:`cgtp_data.maps.cache`), so a city map is parsed once per machine, not once per worker.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Final

import defusedxml
import defusedxml.ElementTree as DET
import numpy as np

from cgtp_data.errors import MapFormatError, MissingMapError
from cgtp_data.maps.cache import ParsedMap, cached_parse
from cgtp_data.maps.lane_graph import LaneGraph, LaneSegment, TurnDirection

log = logging.getLogger(__name__)

KNOWN_MAP_IDS: Final[Mapping[str, str]] = {"PIT": "10314", "MIA": "10316"}
"""City -> map id of the public Argoverse 1 HD maps (for messages naming the expected file)."""

MAP_GLOB: Final = "pruned_argoverse_{city}_*_vector_map.xml"
PARSER_NAME: Final = "argoverse1-xml"
PARSER_VERSION: Final = 2
"""Bump when what :func:`read_vector_map` makes of a file changes (it keys the parsed-map cache).
2: ways with fewer than 2 nodes are skipped, not an error."""
_READ_CHUNK_BYTES: Final = 1 << 20

_TAG_TRAFFIC_CONTROL: Final = "has_traffic_control"
_TAG_TURN: Final = "turn_direction"
_TAG_INTERSECTION: Final = "is_intersection"
_TAG_LEFT: Final = "l_neighbor_id"
_TAG_RIGHT: Final = "r_neighbor_id"
_TAG_PREDECESSOR: Final = "predecessor"
_TAG_SUCCESSOR: Final = "successor"
_BOOLS: Final = {"true": True, "false": False}
_TURNS: Final = {t.value: t for t in TurnDirection}


def expected_map_name(city: str, known_map_ids: Mapping[str, str] = KNOWN_MAP_IDS) -> str:
    """The file name the map of ``city`` should have (``<ID>`` where the id is unknown)."""
    return f"pruned_argoverse_{city}_{known_map_ids.get(city, '<ID>')}_vector_map.xml"


def find_city_map(map_dir: Path, city: str, known_map_ids: Mapping[str, str] = KNOWN_MAP_IDS) -> Path:
    """The vector map file of ``city`` in ``map_dir`` (glob ``pruned_argoverse_<CITY>_*_vector_map.xml``).

    Raises:
        MissingMapError: no such file (or no such folder); the message names the expected file
            and the ``--no-map`` way out.
        MapFormatError: several map files for the same city (ambiguous).
    """
    map_dir = Path(map_dir)
    found = sorted(map_dir.glob(MAP_GLOB.format(city=city))) if map_dir.is_dir() else []
    if not found:
        where = f"in {map_dir}" if map_dir.is_dir() else f"({map_dir} is not a folder)"
        raise MissingMapError(
            f"no map for city {city!r}: expected {expected_map_name(city, known_map_ids)} {where}; "
            "pass --map-dir with the folder that holds it, or --no-map to run without a map "
            "(every sample then uses the flagged virtual-lane fallback)"
        )
    if len(found) > 1:
        raise MapFormatError(
            f"several maps for city {city!r} in {map_dir}: {[p.name for p in found]}; keep exactly one"
        )
    return found[0]


def parse_vector_map(path: Path) -> LaneGraph:
    """The lane graph of one Argoverse 1 vector map file (parsed now; see :func:`read_vector_map`)."""
    return read_vector_map(path).graph


def load_vector_map(path: Path, cache_dir: Path | None = None) -> ParsedMap:
    """:func:`read_vector_map` through the parsed-map cache (:func:`cgtp_data.maps.cache.cached_parse`).

    Raises:
        MissingMapError, MapFormatError: as :func:`read_vector_map` (failures are never cached).
    """
    return cached_parse(Path(path), read_vector_map, PARSER_NAME, PARSER_VERSION, cache_dir)


def read_vector_map(path: Path) -> ParsedMap:
    """Parse one Argoverse 1 vector map file.

    Args:
        path: the XML file.

    Returns:
        The lane graph (world frame, metres, ``map_id`` = the file path) and one note per way skipped
        for having fewer than 2 nodes (each also logged as a warning).

    Raises:
        MissingMapError: the file does not exist.
        MapFormatError: unreadable, truncated, corrupt or hostile XML (DTD entities, external
            references), a bad attribute or tag value, a way referencing an undefined node, or a map
            with no lane of at least 2 nodes. The message names the file.
    """
    path = Path(path)
    builder = _MapBuilder(str(path))
    parser = DET.XMLParser(target=builder, forbid_dtd=False, forbid_entities=True, forbid_external=True)
    builder.expat = parser.parser
    try:
        with path.open("rb") as handle:
            while chunk := handle.read(_READ_CHUNK_BYTES):
                parser.feed(chunk)
        parser.close()
    except FileNotFoundError as exc:
        raise MissingMapError(f"{path}: map file not found") from exc
    except OSError as exc:
        raise MapFormatError(f"{path}: cannot read the map file: {exc}") from exc
    except defusedxml.DefusedXmlException as exc:
        raise MapFormatError(
            f"{path}: refused hostile XML ({type(exc).__name__}: {exc}); a vector map needs no DTD entities"
        ) from exc
    except ET.ParseError as exc:
        raise MapFormatError(f"{path}: corrupt or truncated XML: {exc}") from exc
    return builder.build()


class _MapBuilder:
    """Parser target: collects nodes and ways, then builds the lane graph."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.expat: object | None = None  # the expat parser, for line numbers
        self.nodes: dict[str, tuple[float, float]] = {}
        self.lanes: list[tuple[int, list[str], dict[str, object], int]] = []
        self._way: tuple[int, list[str], dict[str, object], int] | None = None

    # ---------------------------------------------------------------------------- callbacks
    def start(self, tag: str, attrib: dict[str, str]) -> None:
        way = self._way
        if tag == "nd":
            if way is None:
                raise self._error("<nd> outside a <way>")
            ref = attrib.get("ref")
            if ref is None:
                raise self._error(f"<nd> without a ref in lane {way[0]}")
            way[1].append(ref)
        elif tag == "node":
            node_id = attrib.get("id")
            if node_id is None:
                raise self._error("<node> without an id")
            if node_id in self.nodes:
                raise self._error(f"duplicate node id {node_id}")
            self.nodes[node_id] = (self._coord(attrib, "x", node_id), self._coord(attrib, "y", node_id))
        elif tag == "tag":
            if way is not None:
                self._way_tag(way, attrib)
        elif tag == "way":
            if way is not None:
                raise self._error(f"<way> nested in lane {way[0]}")
            raw_id = attrib.get("lane_id")
            if raw_id is None:
                raise self._error("<way> without a lane_id")
            self._way = (self._lane_id(raw_id, "lane_id"), [], {}, self._line())

    def end(self, tag: str) -> None:
        if tag == "way" and self._way is not None:
            self.lanes.append(self._way)
            self._way = None

    def close(self) -> None:
        return None

    # ---------------------------------------------------------------------------- building
    def build(self) -> ParsedMap:
        if not self.lanes:
            raise MapFormatError(f"{self.source}: no <way lane_id=...> elements: not an Argoverse vector map")
        nodes = self.nodes
        segments = []
        notes = []
        for lane_id, refs, tags, line in self.lanes:
            if len(refs) < 2:
                note = (
                    f"{self.source}: line {line}: lane {lane_id} has {len(refs)} <nd> node(s); a centerline needs"
                    " >= 2: lane skipped"
                )
                log.warning("%s", note)
                notes.append(note)
                continue
            try:
                points = [nodes[r] for r in refs]
            except KeyError as exc:
                raise MapFormatError(
                    f"{self.source}: line {line}: lane {lane_id} references node {exc.args[0]}, "
                    "which no <node> defines (truncated or corrupt map?)"
                ) from None
            segments.append(
                LaneSegment(
                    lane_id=lane_id,
                    centerline=np.array(points, dtype=np.float64),
                    successors=tuple(tags.get(_TAG_SUCCESSOR, ())),  # type: ignore[arg-type]
                    predecessors=tuple(tags.get(_TAG_PREDECESSOR, ())),  # type: ignore[arg-type]
                    left_neighbor=tags.get(_TAG_LEFT),  # type: ignore[arg-type]
                    right_neighbor=tags.get(_TAG_RIGHT),  # type: ignore[arg-type]
                    is_intersection=bool(tags.get(_TAG_INTERSECTION, False)),
                    has_traffic_control=bool(tags.get(_TAG_TRAFFIC_CONTROL, False)),
                    turn_direction=tags.get(_TAG_TURN, TurnDirection.NONE),  # type: ignore[arg-type]
                )
            )
        if not segments:
            raise MapFormatError(f"{self.source}: no lane has >= 2 <nd> nodes ({len(notes)} skipped): no usable map")
        graph = LaneGraph(segments, map_id=self.source)
        log.info("%s: %d lanes, %d nodes, %d lanes skipped", self.source, len(graph), len(nodes), len(notes))
        return ParsedMap(graph, tuple(notes))

    # ---------------------------------------------------------------------------- helpers
    def _way_tag(self, way: tuple[int, list[str], dict[str, object], int], attrib: dict[str, str]) -> None:
        key, value = attrib.get("k"), attrib.get("v")
        if key is None or value is None:
            raise self._error(f"<tag> without k or v in lane {way[0]}")
        tags = way[2]
        if key == _TAG_SUCCESSOR or key == _TAG_PREDECESSOR:
            tags.setdefault(key, []).append(self._lane_id(value, key))  # type: ignore[attr-defined]
        elif key == _TAG_LEFT or key == _TAG_RIGHT:
            tags[key] = None if value == "None" else self._lane_id(value, key)
        elif key == _TAG_INTERSECTION or key == _TAG_TRAFFIC_CONTROL:
            flag = _BOOLS.get(value.lower())
            if flag is None:
                raise self._error(f"lane {way[0]}: {key} is {value!r}, expected True or False")
            tags[key] = flag
        elif key == _TAG_TURN:
            turn = _TURNS.get(value.upper())
            if turn is None:
                raise self._error(f"lane {way[0]}: {key} is {value!r}, expected LEFT, RIGHT or NONE")
            tags[key] = turn
        # other tags are ignored

    def _lane_id(self, raw: str, field: str) -> int:
        try:
            return int(raw)
        except ValueError:
            raise self._error(f"{field} {raw!r} is not an integer lane id") from None

    def _coord(self, attrib: dict[str, str], axis: str, node_id: str) -> float:
        raw = attrib.get(axis)
        if raw is None:
            raise self._error(f"node {node_id} has no {axis}")
        try:
            value = float(raw)
        except ValueError:
            raise self._error(f"node {node_id}: {axis} {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise self._error(f"node {node_id}: {axis} is {raw!r}, not a finite number")
        return value

    def _line(self) -> int:
        return int(getattr(self.expat, "CurrentLineNumber", 0))

    def _error(self, problem: str) -> MapFormatError:
        return MapFormatError(f"{self.source}: line {self._line()}: {problem}")
