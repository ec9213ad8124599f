"""Writers of tiny Argoverse 1 files (sequence CSVs, vector-map XML) for the adapter tests."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"
T0 = 315971499.0250085


def timestamps(num_steps: int = 50, step_s: float = 0.1) -> list[float]:
    return [round(T0 + step_s * k, 7) for k in range(num_steps)]


def sequence_rows(
    num_steps: int = 50,
    others: int = 2,
    city: str = "PIT",
    gaps: dict[str, Iterable[int]] | None = None,
) -> list[list[str]]:
    """Rows of a valid sequence: an AGENT along +x, the AV along +y, ``others`` OTHERS; gaps: track -> steps absent."""
    gaps = {k: set(v) for k, v in (gaps or {}).items()}
    tracks = [("agent", "AGENT", (0.0, 0.0), (1.0, 0.0)), ("av", "AV", (10.0, -20.0), (0.0, 1.5))]
    tracks += [(f"other{k}", "OTHERS", (5.0 * k, 8.0), (0.5, 0.0)) for k in range(others)]
    rows = []
    for step, ts in enumerate(timestamps(num_steps)):
        for tid, kind, (x0, y0), (vx, vy) in tracks:
            if step in gaps.get(tid, ()):
                continue
            rows.append([repr(ts), tid, kind, repr(x0 + vx * step * 0.1), repr(y0 + vy * step * 0.1), city])
    return rows


def write_csv(path: Path, rows: Sequence[Sequence[str]], header: str = HEADER) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([header, *(",".join(r) for r in rows)]) + "\n")
    return path


def vector_map_xml(lanes: Sequence[dict[str, object]], nodes: dict[int, tuple[float, float]]) -> str:
    """An Argoverse 1 vector map; each lane dict: lane_id, refs, and optional tag values."""
    out = ['<?xml version="1.0" encoding="UTF-8"?>', "<ArgoverseVectorMap>"]
    out += [f'  <node id="{nid}" x="{x}" y="{y}" height="0.0"/>' for nid, (x, y) in nodes.items()]
    for lane in lanes:
        out.append(f'  <way lane_id="{lane["lane_id"]}">')
        out.append(f'    <tag k="has_traffic_control" v="{lane.get("traffic", False)}"/>')
        out.append(f'    <tag k="turn_direction" v="{lane.get("turn", "NONE")}"/>')
        out.append(f'    <tag k="is_intersection" v="{lane.get("intersection", False)}"/>')
        out.append(f'    <tag k="l_neighbor_id" v="{lane.get("left", "None")}"/>')
        out.append(f'    <tag k="r_neighbor_id" v="{lane.get("right", "None")}"/>')
        out += [f'    <nd ref="{r}"/>' for r in lane["refs"]]  # type: ignore[attr-defined]
        out += [f'    <tag k="predecessor" v="{p}"/>' for p in lane.get("pred", ())]  # type: ignore[attr-defined]
        out += [f'    <tag k="successor" v="{s}"/>' for s in lane.get("succ", ())]  # type: ignore[attr-defined]
        out.append("  </way>")
    out.append("</ArgoverseVectorMap>")
    return "\n".join(out) + "\n"


FORK_NODES = {0: (0.0, 0.0), 1: (10.0, 0.0), 2: (20.0, 0.0), 3: (30.0, 5.0), 4: (30.0, -5.0), 5: (20.0, 3.5)}
FORK_LANES: list[dict[str, object]] = [
    {"lane_id": 100, "refs": [0, 1, 2], "succ": [101, 102], "left": 103},
    {"lane_id": 101, "refs": [2, 3], "pred": [100], "turn": "LEFT", "intersection": True, "traffic": True},
    {"lane_id": 102, "refs": [2, 4], "pred": [100], "turn": "RIGHT", "intersection": True},
    {"lane_id": 103, "refs": [1, 5], "right": 100, "succ": [999]},  # 999: pruned away (dangling)
]
"""A fork: lane 100 splits into a left turn 101 and a right turn 102; 103 is its left neighbour."""


def write_fork_map(map_dir: Path, city: str = "PIT", map_id: str = "10314") -> Path:
    map_dir.mkdir(parents=True, exist_ok=True)
    path = map_dir / f"pruned_argoverse_{city}_{map_id}_vector_map.xml"
    path.write_text(vector_map_xml(FORK_LANES, FORK_NODES))
    return path
