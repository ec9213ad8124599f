"""The road network and its Argoverse 1 XML map, read back with an independent parser."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from cgtp_data.datasets.synthetic.sidecar import MAP_DIR, SYNTH_MAP_FILE
from cgtp_data.synth.map_writer import map_xml_text
from cgtp_data.synth.road_network import LaneKind, MapSize, SynthMap, build_map

REQUIRED_TAGS = {"has_traffic_control", "turn_direction", "is_intersection", "l_neighbor_id", "r_neighbor_id"}


def _parse(text: str) -> tuple[dict[str, tuple[float, float]], dict[int, dict[str, object]]]:
    root = ET.fromstring(text)
    assert root.tag == "ArgoverseVectorMap"
    nodes = {n.attrib["id"]: (float(n.attrib["x"]), float(n.attrib["y"])) for n in root.findall("node")}
    ways: dict[int, dict[str, object]] = {}
    for way in root.findall("way"):
        tags: dict[str, list[str]] = {}
        for tag in way.findall("tag"):
            tags.setdefault(tag.attrib["k"], []).append(tag.attrib["v"])
        refs = [nd.attrib["ref"] for nd in way.findall("nd")]
        ways[int(way.attrib["lane_id"])] = {"tags": tags, "points": np.array([nodes[r] for r in refs])}
    return nodes, ways


@pytest.mark.unit
def test_written_map_parses_with_elementtree(synth_dir: Path, small_map: SynthMap) -> None:
    text = (synth_dir / MAP_DIR / SYNTH_MAP_FILE).read_text(encoding="utf-8")
    _, ways = _parse(text)
    assert len(ways) == len(small_map.graph)
    for lane_id, way in ways.items():
        tags = way["tags"]
        assert isinstance(tags, dict)
        assert REQUIRED_TAGS <= set(tags), lane_id
        assert all(len(tags[k]) == 1 for k in REQUIRED_TAGS)
        assert tags["has_traffic_control"][0] in ("True", "False")
        assert tags["is_intersection"][0] in ("True", "False")
        assert tags["turn_direction"][0] in ("LEFT", "RIGHT", "NONE")
        for k in ("l_neighbor_id", "r_neighbor_id"):
            v = tags[k][0]
            assert v == "None" or int(v) in ways
        for k in ("predecessor", "successor"):
            assert all(int(v) in ways for v in tags.get(k, []))
        points = way["points"]
        assert isinstance(points, np.ndarray) and points.shape[0] >= 2
        assert np.allclose(points, small_map.lane(lane_id).centerline)
    # successor / predecessor are two views of the same links
    succ = {(a, int(b)) for a, w in ways.items() for b in w["tags"].get("successor", [])}  # type: ignore[union-attr]
    pred = {(int(b), a) for a, w in ways.items() for b in w["tags"].get("predecessor", [])}  # type: ignore[union-attr]
    assert succ == pred


@pytest.mark.unit
def test_network_looks_like_a_city(small_map: SynthMap) -> None:
    lanes = small_map.graph.lanes()
    lengths = np.array([ln.length_m for ln in lanes])
    points = np.array([len(ln.centerline) for ln in lanes])
    street = np.array([small_map.meta[ln.lane_id].kind is not LaneKind.CONNECTOR for ln in lanes])
    assert np.all((lengths[street] >= 10.0) & (lengths[street] <= 30.0))
    assert np.all(points == 10)
    turns = Counter(ln.turn_direction.value for ln in lanes if ln.is_intersection)
    assert turns["LEFT"] > 0 and turns["RIGHT"] > 0 and turns["NONE"] > 0
    # multi-lane roads: lanes with a same-direction neighbour, both ways
    assert any(ln.left_neighbor is not None for ln in lanes) and any(ln.right_neighbor is not None for ln in lanes)
    # on-ramps: a non-intersection lane with two predecessors (the taper and the main lane merge)
    assert any(len(ln.predecessors) == 2 and not ln.is_intersection for ln in lanes)
    assert any(ln.has_traffic_control for ln in lanes) and any(not ln.has_traffic_control for ln in lanes)


@pytest.mark.unit
def test_city_map_has_at_least_5000_segments() -> None:
    city = build_map(MapSize.CITY)
    assert len(city.graph) >= 5000
    _, ways = _parse(map_xml_text(city.graph))
    assert len(ways) == len(city.graph)


@pytest.mark.unit
def test_map_is_deterministic() -> None:
    assert map_xml_text(build_map(MapSize.SMALL).graph) == map_xml_text(build_map(MapSize.SMALL).graph)
