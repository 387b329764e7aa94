"""mission.wpl: QGC WPL 110 mission files, written and read back exactly."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.items import MissionItem, build_mission
from mission.wpl import WplError, read_wpl, write_wpl


def test_written_file_has_the_header_and_one_tab_separated_line_per_item(tmp_path):
    path = tmp_path / "mission.waypoints"
    write_wpl(path, build_mission([(0, 5), (1, 5)], [2], 100.0, 100.0))
    lines = path.read_text().splitlines()
    assert lines == [
        "QGC WPL 110",
        "0\t0\t6\t16\t0.0\t0.0\t0.0\t0.0\t-35.3587548\t149.1652300\t0.0\t1",
        "1\t0\t6\t22\t0.0\t0.0\t0.0\t0.0\t0.0000000\t0.0000000\t100.0\t1",
        "2\t0\t6\t16\t0.0\t0.0\t0.0\t0.0\t-35.3587548\t149.1652300\t100.0\t1",
        "3\t0\t2\t217\t2.0\t1.0\t0.0\t0.0\t0.0000000\t0.0000000\t0.0\t1",
        "4\t0\t6\t21\t0.0\t0.0\t0.0\t0.0\t-35.3587548\t149.1663302\t0.0\t1",
    ]


def test_reading_a_written_mission_gives_the_same_items(tmp_path):
    items = build_mission([(0, 5), (0, 6), (1, 6), (2, 6), (2, 5)], [1, 0, 2, 0], 100.0, 100.0)
    write_wpl(tmp_path / "m.waypoints", items)
    assert read_wpl(tmp_path / "m.waypoints") == items


records = st.lists(
    st.builds(
        MissionItem,
        seq=st.just(0),
        frame=st.integers(0, 20),
        command=st.integers(0, 65535),
        current=st.integers(0, 1),
        autocontinue=st.integers(0, 1),
        param1=st.floats(-3e38, 3e38),
        param2=st.floats(-1e6, 1e6),
        param3=st.floats(allow_nan=False, width=32),
        param4=st.floats(-360, 360),
        x=st.integers(-900_000_000, 900_000_000),
        y=st.integers(-1_800_000_000, 1_800_000_000),
        z=st.floats(-1e4, 1e4),
    ),
    max_size=20,
)


@settings(max_examples=60)
@given(records)
def test_any_items_survive_a_file_exactly(tmp_path_factory, items):
    items = [MissionItem(**{**vars(item), "seq": seq}) for seq, item in enumerate(items)]
    path = tmp_path_factory.mktemp("wpl") / "m.waypoints"
    write_wpl(path, items)
    assert read_wpl(path) == items


def test_files_from_other_tools_with_spaces_blank_lines_and_crlf_are_read(tmp_path):
    path = tmp_path / "qgc.waypoints"
    path.write_bytes(
        b"QGC WPL 110\r\n0 1 0 16 0 0 0 0 -35.363261 149.165230 584.000000 1\r\n\r\n"
        b"1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t20\t1\r\n"
    )
    assert read_wpl(path) == [
        MissionItem(
            seq=0,
            frame=0,
            command=16,
            current=1,
            autocontinue=1,
            param1=0.0,
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=-353632610,
            y=1491652300,
            z=584.0,
        ),
        MissionItem(
            seq=1,
            frame=3,
            command=22,
            current=0,
            autocontinue=1,
            param1=0.0,
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=0,
            y=0,
            z=20.0,
        ),
    ]


def test_an_empty_mission_is_the_header_alone(tmp_path):
    write_wpl(tmp_path / "empty.waypoints", [])
    assert (tmp_path / "empty.waypoints").read_text() == "QGC WPL 110\n"
    assert read_wpl(tmp_path / "empty.waypoints") == []


@pytest.mark.parametrize(
    "text, message",
    [
        ("", ":1: expected the header 'QGC WPL 110', got an empty file"),
        ("QGC WPL 100\n", ":1: expected the header 'QGC WPL 110', got 'QGC WPL 100'"),
        (
            "QGC WPL 110\n0\t0\t6\t16\t0\t0\n",
            ":2: expected 12 tab-separated fields (seq current frame command param1 param2 param3 "
            "param4 x y z autocontinue), got 6",
        ),
        (
            "QGC WPL 110\n0\t0\t6\t16\t0\t0\t0\t0\tnorth\t149.1\t100\t1\n",
            ":2: expected a number for x, got 'north'",
        ),
        (
            "QGC WPL 110\n0\t0\t6.5\t16\t0\t0\t0\t0\t0\t0\t100\t1\n",
            ":2: expected an integer for frame, got '6.5'",
        ),
        ("QGC WPL 110\n\n1\t0\t6\t16\t0\t0\t0\t0\t0\t0\t100\t1\n", ":3: expected item seq 0, got 1"),
    ],
)
def test_a_malformed_file_names_the_file_the_line_and_what_was_expected(tmp_path, text, message):
    path = tmp_path / "bad.waypoints"
    path.write_text(text)
    with pytest.raises(WplError) as error:
        read_wpl(path)
    assert str(error.value) == f"{path}{message}"
