"""Argoverse 1 vector-map XML: a hand-written map parsed right, hostile and corrupt files refused fast."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from cgtp_data.datasets.argoverse.map_xml import expected_map_name, find_city_map, parse_vector_map, read_vector_map
from cgtp_data.errors import MapFormatError, MissingMapError
from cgtp_data.maps.lane_graph import TurnDirection
from tests.cgtp_data.datasets.argoverse.av1_files import FORK_LANES, FORK_NODES, vector_map_xml, write_fork_map

MAX_REFUSAL_S = 2.0
"""A hostile file must be refused at once; generous for a loaded CI machine."""


@pytest.mark.unit
def test_hand_written_map_gives_the_right_lane_graph(tmp_path: Path) -> None:
    graph = parse_vector_map(write_fork_map(tmp_path))
    assert graph.lane_ids == [100, 101, 102, 103]
    trunk, left, right, side = (graph.lane(i) for i in (100, 101, 102, 103))
    np.testing.assert_array_equal(trunk.centerline, [[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    np.testing.assert_array_equal(left.centerline, [[20.0, 0.0], [30.0, 5.0]])
    assert trunk.successors == (101, 102) and trunk.predecessors == ()
    assert left.predecessors == (100,) and right.predecessors == (100,)
    assert graph.successors(103) == ()  # 999 is not in the (pruned) map
    assert side.successors == (999,)
    assert trunk.left_neighbor == 103 and trunk.right_neighbor is None
    assert side.right_neighbor == 100 and side.left_neighbor is None
    assert left.turn_direction is TurnDirection.LEFT and right.turn_direction is TurnDirection.RIGHT
    assert trunk.turn_direction is TurnDirection.NONE
    assert left.is_intersection and right.is_intersection and not trunk.is_intersection
    assert left.has_traffic_control and not right.has_traffic_control
    near = graph.lanes_near(np.array([5.0, 0.5]), 2.0)
    assert [c.lane_id for c in near] == [100]


@pytest.mark.unit
def test_node_order_and_missing_optional_tags(tmp_path: Path) -> None:
    text = (
        '<ArgoverseVectorMap><way lane_id="7"><nd ref="b"/><nd ref="a"/></way>'
        '<node id="a" x="1.5" y="2"/><node id="b" x="0" y="0" height="3.0"/></ArgoverseVectorMap>'
    )
    path = tmp_path / "m.xml"
    path.write_text(text)
    lane = parse_vector_map(path).lane(7)
    np.testing.assert_array_equal(lane.centerline, [[0.0, 0.0], [1.5, 2.0]])
    assert lane.successors == () and lane.left_neighbor is None and not lane.is_intersection


BILLION_LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol1 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol2 "&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
 <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
 <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
 <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
 <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
 <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<ArgoverseVectorMap><node id="0" x="&lol9;" y="0"/></ArgoverseVectorMap>
"""
EXTERNAL_ENTITY = """<?xml version="1.0"?>
<!DOCTYPE map [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>
<ArgoverseVectorMap><node id="0" x="0" y="0"/><way lane_id="1"><tag k="turn_direction" v="&xxe;"/></way>
</ArgoverseVectorMap>
"""
EXTERNAL_PARAMETER_ENTITY = """<?xml version="1.0"?>
<!DOCTYPE map [<!ENTITY % remote SYSTEM "http://example.invalid/evil.dtd"> %remote;]>
<ArgoverseVectorMap/>
"""
QUADRATIC_BLOWUP = (
    '<?xml version="1.0"?>\n<!DOCTYPE m [<!ENTITY a "' + "x" * 50_000 + '">]>\n<m>' + "&a;" * 1000 + "</m>"
)
_GOOD = vector_map_xml(FORK_LANES, FORK_NODES)

BAD_MAPS = [
    ("billion-laughs", BILLION_LAUGHS, "hostile"),
    ("external-entity", EXTERNAL_ENTITY, "hostile"),
    ("external-parameter-entity", EXTERNAL_PARAMETER_ENTITY, "hostile"),
    ("quadratic-blowup", QUADRATIC_BLOWUP, "hostile"),
    ("truncated", _GOOD[: len(_GOOD) // 2], "truncated"),
    ("truncated-mid-tag", _GOOD[: _GOOD.index("<way") + 9], "truncated"),
    ("not-xml", "TIMESTAMP,TRACK_ID\n1,2\n", "corrupt"),
    ("empty-file", "", "corrupt"),
    ("binary-garbage", "\x00\x01\x02garbage", "corrupt"),
    ("no-lanes", "<ArgoverseVectorMap><node id='1' x='0' y='0'/></ArgoverseVectorMap>", "no <way"),
    ("missing-node", _GOOD.replace('<node id="4" x="30.0" y="-5.0" height="0.0"/>', ""), "references node 4"),
    ("only-a-one-node-lane", "<m><node id='1' x='0' y='0'/><way lane_id='5'><nd ref='1'/></way></m>",
     "no lane has >= 2"),
    ("bad-lane-id", _GOOD.replace('lane_id="101"', 'lane_id="abc"'), "'abc' is not an integer"),
    ("bad-successor", _GOOD.replace('k="successor" v="101"', 'k="successor" v="x1"'), "successor 'x1'"),
    ("bad-neighbor", _GOOD.replace('k="l_neighbor_id" v="103"', 'k="l_neighbor_id" v="?"'), "l_neighbor_id"),
    ("bad-flag", _GOOD.replace('k="is_intersection" v="True"', 'k="is_intersection" v="yes"', 1), "True or False"),
    ("bad-turn", _GOOD.replace('v="LEFT"', 'v="UTURN"'), "LEFT, RIGHT or NONE"),
    ("bad-coordinate", _GOOD.replace('x="10.0"', 'x="ten"'), "'ten' is not a number"),
    ("nan-coordinate", _GOOD.replace('x="10.0"', 'x="nan"'), "not a finite number"),
    ("missing-coordinate", _GOOD.replace(' y="3.5"', ""), "has no y"),
    ("duplicate-node", _GOOD.replace('<node id="5"', '<node id="4"'), "duplicate node id 4"),
    ("duplicate-lane", _GOOD.replace('lane_id="103"', 'lane_id="100"'), "duplicate lane id 100"),
    ("way-without-lane-id", _GOOD.replace('lane_id="103"', 'id="103"'), "without a lane_id"),
]


@pytest.mark.unit
@pytest.mark.parametrize(("text", "words"), [c[1:] for c in BAD_MAPS], ids=[c[0] for c in BAD_MAPS])
def test_bad_map_raises_map_format_error_quickly(tmp_path: Path, text: str, words: str) -> None:
    path = tmp_path / "pruned_argoverse_PIT_10314_vector_map.xml"
    path.write_text(text)
    start = time.perf_counter()
    with pytest.raises(MapFormatError) as info:
        parse_vector_map(path)
    assert time.perf_counter() - start < MAX_REFUSAL_S
    assert str(path) in str(info.value)
    assert words in str(info.value)


@pytest.mark.unit
def test_absent_map_file_is_missing_map_error(tmp_path: Path) -> None:
    with pytest.raises(MissingMapError, match="not found"):
        parse_vector_map(tmp_path / "nope.xml")


@pytest.mark.unit
def test_find_city_map_globs_by_city(tmp_path: Path) -> None:
    pit = write_fork_map(tmp_path, "PIT", "10314")
    mia = write_fork_map(tmp_path, "MIA", "10316")
    assert find_city_map(tmp_path, "PIT") == pit
    assert find_city_map(tmp_path, "MIA") == mia


@pytest.mark.unit
@pytest.mark.parametrize(
    ("city", "expected"),
    [
        ("PIT", "pruned_argoverse_PIT_10314_vector_map.xml"),
        ("MIA", "pruned_argoverse_MIA_10316_vector_map.xml"),
        ("XYZ", "pruned_argoverse_XYZ_<ID>_vector_map.xml"),
    ],
    ids=["PIT", "MIA", "unknown-city"],
)
def test_missing_city_map_names_the_expected_file_and_no_map(tmp_path: Path, city: str, expected: str) -> None:
    write_fork_map(tmp_path, "SYN", "10001")
    assert expected_map_name(city) == expected
    with pytest.raises(MissingMapError) as info:
        find_city_map(tmp_path, city)
    message = str(info.value)
    assert expected in message and str(tmp_path) in message and "--no-map" in message


@pytest.mark.unit
def test_missing_map_dir_and_ambiguous_maps(tmp_path: Path) -> None:
    with pytest.raises(MissingMapError, match="not a folder"):
        find_city_map(tmp_path / "absent", "PIT")
    write_fork_map(tmp_path, "PIT", "10314")
    write_fork_map(tmp_path, "PIT", "99999")
    with pytest.raises(MapFormatError, match="several maps"):
        find_city_map(tmp_path, "PIT")


@pytest.mark.unit
def test_a_way_with_fewer_than_two_nodes_is_skipped_with_a_warning(tmp_path: Path,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    lanes = [*FORK_LANES, {"lane_id": 777, "refs": [4], "pred": [102]}, {"lane_id": 778, "refs": [], "pred": [102]}]
    path = tmp_path / "pruned_argoverse_PIT_10314_vector_map.xml"
    path.write_text(vector_map_xml(lanes, FORK_NODES))
    with caplog.at_level("WARNING"):
        parsed = read_vector_map(path)
    assert parsed.graph.lane_ids == [100, 101, 102, 103]
    assert len(parsed.notes) == 2
    assert "lane 777 has 1 <nd> node(s)" in parsed.notes[0] and "lane 778 has 0 <nd> node(s)" in parsed.notes[1]
    assert all(str(path) in note and "skipped" in note for note in parsed.notes)
    assert sum("lane 777" in r.getMessage() for r in caplog.records if r.levelname == "WARNING") == 1
    assert parse_vector_map(path).lane_ids == [100, 101, 102, 103]
