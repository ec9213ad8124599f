"""Write a ``LaneGraph`` as an Argoverse 1 vector-map XML file (SPEC section 7).

Layout, as in ``pruned_argoverse_*_vector_map.xml``::

    <ArgoverseVectorMap>
      <node id="1" x="2501.2345" y="1187.5432"/>
      ...
      <way lane_id="1000001">
        <tag k="has_traffic_control" v="False"/>
        <tag k="turn_direction" v="NONE"/>
        <tag k="is_intersection" v="False"/>
        <tag k="l_neighbor_id" v="None"/>
        <tag k="r_neighbor_id" v="1000009"/>
        <nd ref="1"/>
        ...
        <tag k="predecessor" v="1000123"/>
        <tag k="successor" v="1000002"/>
      </way>
    </ArgoverseVectorMap>

Every way has its own nodes (ids 1, 2, ... in lane order). Coordinates are written with the
shortest repr of the (already 0.1 mm-rounded) floats, so a reader gets the in-memory values back.
"""

from __future__ import annotations

import os
from pathlib import Path

from cgtp_data.maps.lane_graph import LaneGraph


def map_xml_text(graph: LaneGraph) -> str:
    """The XML document of ``graph`` (lanes in id order)."""
    nodes: list[str] = []
    ways: list[str] = []
    next_node = 1
    for lane in graph.lanes():
        refs = []
        for x, y in lane.centerline.tolist():
            nodes.append(f'  <node id="{next_node}" x="{x!r}" y="{y!r}"/>\n')
            refs.append(f'    <nd ref="{next_node}"/>\n')
            next_node += 1
        left = "None" if lane.left_neighbor is None else str(lane.left_neighbor)
        right = "None" if lane.right_neighbor is None else str(lane.right_neighbor)
        parts = [
            f'  <way lane_id="{lane.lane_id}">\n',
            f'    <tag k="has_traffic_control" v="{lane.has_traffic_control}"/>\n',
            f'    <tag k="turn_direction" v="{lane.turn_direction.value}"/>\n',
            f'    <tag k="is_intersection" v="{lane.is_intersection}"/>\n',
            f'    <tag k="l_neighbor_id" v="{left}"/>\n',
            f'    <tag k="r_neighbor_id" v="{right}"/>\n',
            *refs,
            *(f'    <tag k="predecessor" v="{p}"/>\n' for p in lane.predecessors),
            *(f'    <tag k="successor" v="{s}"/>\n' for s in lane.successors),
            "  </way>\n",
        ]
        ways.append("".join(parts))
    return '<?xml version="1.0" encoding="UTF-8"?>\n<ArgoverseVectorMap>\n' + "".join(nodes) + "".join(ways) + (
        "</ArgoverseVectorMap>\n"
    )


def write_map_xml(graph: LaneGraph, path: Path) -> None:
    """Write ``graph`` to ``path`` atomically (``path.tmp``, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(map_xml_text(graph), encoding="utf-8")
    os.replace(tmp, path)
