"""The flight's AoI in seconds (planner/flight/clock.py) over the slots' flown durations."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.flight.clock import aoi_seconds
from twin.model import Model
from twin.scenario import load_scenario


def optimal_states(name: str):
    from planner.search.solver import solve_exact

    model = Model(load_scenario(name))
    solution = solve_exact(model)
    states, _ = model.rollout(model.complete(solution.actions))
    return model, states, solution.sum_aoi


def test_on_time_slots_give_g_times_the_slot_over_tau():
    model, states, g = optimal_states("paper-2")
    weights = [n.weight for n in model.scenario.nodes]
    per_node, weighted = aoi_seconds(states, weights, model.tau, 16.0)
    assert weighted == pytest.approx(g * 16.0 / model.tau)  # eq. 7 in seconds
    same, weighted_flown = aoi_seconds(states, weights, model.tau, 16.0, [16.0] * model.tau)
    assert same == per_node and weighted_flown == pytest.approx(weighted)
    # paper-2's optimum: node 1 is updated from (2, 8) in slot 6, so it is 6 slots old at slot 6's start
    assert per_node[1].peak == max(s.aoi[0] for s in states[: model.tau]) * 16.0


def test_a_slot_that_overran_ages_every_node_by_its_flown_length():
    # one node, never updated (no battery): A(n) = n, slot 3 flown in 40 s instead of 10
    states = [type("S", (), {"aoi": (n,)})() for n in range(1, 6)]
    per_node, weighted = aoi_seconds(states, [1.0], 4, 10.0, [10.0, 10.0, 40.0, 10.0])
    # ages at the slots' starts, the last A(n) slots' durations (slot 0, before slot 1, nominal):
    # A(1) = 1 -> 10 s; A(2) = 2 -> 20 s; A(3) = 3 -> 30 s; A(4) = 4 -> 10 + 10 + 10 + 40 = 70 s
    expected_mean = (10 * 10 + 20 * 10 + 30 * 40 + 70 * 10) / 70
    assert per_node[1].mean == pytest.approx(expected_mean) and weighted == pytest.approx(expected_mean)
    assert per_node[1].peak == 70.0


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(min_value=1.0, max_value=60.0), min_size=16, max_size=16),
    st.floats(min_value=0.1, max_value=10.0),
)
def test_the_aoi_in_seconds_scales_with_the_clock_and_grows_with_overruns(durations, scale):
    model, states, g = optimal_states("paper-2")
    weights = [n.weight for n in model.scenario.nodes]
    # every slot `scale` s: exactly G * scale / tau
    _, uniform = aoi_seconds(states, weights, model.tau, scale, [scale] * model.tau)
    assert uniform == pytest.approx(g * scale / model.tau)
    # every slot at least the nominal 1 s: no age, in seconds, below its nominal A_m(n) * 1 s
    per_node, _ = aoi_seconds(states, weights, model.tau, 1.0, durations)
    assert all(a.peak >= max(s.aoi[m - 1] for s in states[:16]) for m, a in per_node.items())
