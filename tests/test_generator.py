"""The scenario generator: seeded, inside its ranges, and only scenarios the validator accepts."""

import dataclasses

from hypothesis import given, settings
from hypothesis import strategies as st

from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model
from twin.scenario import scenario_from_dict

SETTINGS = GeneratorSettings()


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=0, max_value=2**40))
def test_every_generated_scenario_is_valid_and_in_range(seed):
    s = generate_scenario(seed)
    # the validator scenario files pass accepts it, and reads back the same numbers
    again = scenario_from_dict(s.to_dict(), source="<round trip>")
    assert again.content_hash() == s.content_hash()
    assert SETTINGS.grid_min <= s.grid_size <= SETTINGS.grid_max
    assert SETTINGS.nodes_min <= s.num_nodes <= SETTINGS.nodes_max
    distance = abs(s.start[0] - s.final[0]) + abs(s.start[1] - s.final[1])
    assert max(distance, 1) <= s.tau <= SETTINGS.tau_max
    assert len({n.cell for n in s.nodes}) == s.num_nodes  # one node per cell
    assert all(n.battery_quanta >= 1 and n.weight > 0 for n in s.nodes)
    assert s.radio == type(s.radio)()  # the paper's radio


def test_the_same_seed_gives_the_same_scenario_and_seeds_differ():
    assert generate_scenario(7).content_hash() == generate_scenario(7).content_hash()
    hashes = {generate_scenario(seed).content_hash() for seed in range(30)}
    assert len(hashes) == 30


def test_the_ranges_are_covered():
    scenarios = [generate_scenario(seed) for seed in range(300)]
    assert {s.num_nodes for s in scenarios} == set(range(1, 9))
    assert min(s.grid_size for s in scenarios) == 5 and max(s.grid_size for s in scenarios) == 20
    assert max(s.tau for s in scenarios) > 140
    assert len({s.height_m for s in scenarios}) > 100 and len({s.cell_size_m for s in scenarios}) > 100
    # some node can send at least once from its own cell in every scenario: a battery is never useless
    for s in scenarios[:20]:
        model = Model(s)
        quanta = [model.transmit_quanta_at(n.cell)[j] for j, n in enumerate(s.nodes)]
        assert all(n.battery_quanta >= q for n, q in zip(s.nodes, quanta))


def test_plenty_batteries_change_only_the_batteries_of_their_share_and_nothing_else():
    wide = GeneratorSettings(plenty_battery_share=0.25)
    changed = 0
    for seed in range(80):
        default, plenty = generate_scenario(seed), generate_scenario(seed, wide)
        if default.content_hash() == plenty.content_hash():
            continue
        changed += 1
        # the same field, nodes, weights and A_max: only the batteries, all of them above the default
        same = [dataclasses.replace(n, battery_quanta=0) for n in default.nodes]
        assert same == [dataclasses.replace(n, battery_quanta=0) for n in plenty.nodes]
        assert (default.grid_size, default.tau, default.start) == (plenty.grid_size, plenty.tau, plenty.start)
        model = Model(plenty)
        for j, node in enumerate(plenty.nodes):
            overhead = model.transmit_quanta_at(node.cell)[j]  # an update from right above the node
            assert node.battery_quanta >= 39.5 * overhead
    assert 8 <= changed <= 35  # about a quarter of 80
