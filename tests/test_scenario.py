"""Scenario files: presets, the YAML format, and an error naming file, field and expectation."""

import pytest
import yaml

from twin.scenario import PRESETS, ScenarioError, load_scenario, scenario_from_dict


def write(tmp_path, data, name="mine.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def valid():
    return {
        "grid_size": 11,
        "cell_size_m": 100,
        "height_m": 100,
        "start": [0, 5],
        "final": [10, 5],
        "tau": 16,
        "nodes": [{"cell": [2, 10], "battery_quanta": 5}, {"cell": [8, 10], "battery_quanta": 5}],
    }


def test_every_paper_instance_has_a_preset():
    expected = (
        [f"paper-1-y{y}" for y in range(5, 11)]
        + ["paper-2"]
        + [f"paper-3-e{2**k}" for k in range(11)]
        + [f"paper-4-tau{t}" for t in range(10, 101, 10)]
        + [f"paper-5-k{k}" for k in range(5)]
    )
    assert sorted(PRESETS) == sorted(expected)


def test_preset_paper_2_matches_the_papers_table():
    s = load_scenario("paper-2")
    assert (s.grid_size, s.cell_size_m, s.height_m, s.start, s.final, s.tau) == (
        11,
        100.0,
        100.0,
        (0, 5),
        (10, 5),
        16,
    )
    assert [(n.cell, n.battery_quanta, n.aoi_max, n.weight) for n in s.nodes] == [
        ((2, 10), 5, 50, 0.5),
        ((8, 10), 5, 50, 0.5),
    ]


def test_preset_scenario_5_layouts_go_from_dense_to_sparse():
    assert [n.cell for n in load_scenario("paper-5-k0").nodes] == [(5, 6), (4, 4), (6, 4)]
    assert [n.cell for n in load_scenario("paper-5-k4").nodes] == [(5, 10), (0, 0), (10, 0)]


def test_preset_yaml_reads_back_to_the_same_scenario(tmp_path):
    for name in ["paper-2", "paper-3-e64", "paper-5-k2"]:
        path = write(tmp_path, PRESETS[name].to_yaml(), f"{name}.yaml")
        assert load_scenario(path) == PRESETS[name]


def test_content_hash_ignores_the_name():
    a = scenario_from_dict(dict(valid(), name="a"))
    b = scenario_from_dict(dict(valid(), name="b"))
    assert a.content_hash() == b.content_hash() == PRESETS["paper-2"].content_hash()


def test_weights_default_to_one_over_m(tmp_path):
    s = load_scenario(write(tmp_path, valid()))
    assert [n.weight for n in s.nodes] == [0.5, 0.5]
    assert s.name == "mine"


@pytest.mark.parametrize(
    "mutate, field, expected",
    [
        (lambda d: d["nodes"][1].update(cell=[11, 3]), "nodes[1].cell", "inside the 11 x 11 grid"),
        (lambda d: d.update(tau=9), "tau", "at least 10 slots"),
        (lambda d: d["nodes"][0].update(battery_quanta=-1), "nodes[0].battery_quanta", "negative battery"),
        (lambda d: d.update(colour="red"), "colour", "unknown key"),
        (lambda d: d["nodes"][0].update(colour="red"), "nodes[0].colour", "unknown key"),
        (lambda d: d.update(radio={"bandwith_hz": 1e6}), "radio.bandwith_hz", "unknown key"),
        (lambda d: d.update(tau="16"), "tau", "an integer"),
        (lambda d: d.update(start=[0]), "start", "a cell [x, y]"),
        (lambda d: d.update(height_m=0), "height_m", "a number > 0"),
        (
            lambda d: [n.update(weight=w) for n, w in zip(d["nodes"], [0.5, 0])],
            "nodes[1].weight",
            "weights must be positive",
        ),
        (lambda d: d["nodes"][0].update(weight=1.0), "nodes", "a weight on every node or on none"),
        (lambda d: d.pop("final"), "final", "required field is missing"),
        (lambda d: d.update(nodes=[]), "nodes", "a non-empty list"),
        (lambda d: d["nodes"][0].update(aoi_max=0), "nodes[0].aoi_max", "an integer >= 1"),
    ],
)
def test_bad_input_names_file_field_and_expectation(tmp_path, mutate, field, expected):
    data = valid()
    mutate(data)
    path = write(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: field '{field}': expected ")
    assert expected in message


def test_invalid_yaml_is_reported_with_the_file(tmp_path):
    path = write(tmp_path, "grid_size: [1, 2\n")
    with pytest.raises(ScenarioError, match=rf"^{path}: not valid YAML"):
        load_scenario(path)


def test_unknown_preset_suggests_the_list():
    with pytest.raises(ScenarioError, match="paper-9: not a preset name and no such file"):
        load_scenario("paper-9")
