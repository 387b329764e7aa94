"""The baseline policies and the solver policies: their rules, exact G values, and feasibility."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_solver import exhaustive_cost_to_go

from planner.policies.base import run_episode
from planner.policies.baselines import BeamPolicy, DistancePolicy, ExactPolicy, RandomWalkPolicy, make_policy
from planner.search.solver import solve_exact
from twin.model import Model, State, theorem1_bounds
from twin.scenario import load_scenario, scenario_from_dict


def paper(name: str) -> Model:
    return Model(load_scenario(name))


def labels(model: Model, actions: list[int]) -> list[list]:
    return [model.action_label(a) for a in actions]


def line_scenario(battery_quanta: int) -> Model:
    """A 5 x 5 grid flown straight east from (0, 2) to (4, 2) with no slack, one node at (2, 3)."""
    return Model(
        scenario_from_dict(
            {
                "grid_size": 5,
                "cell_size_m": 100,
                "height_m": 100,
                "start": [0, 2],
                "final": [4, 2],
                "tau": 4,
                "nodes": [{"cell": [2, 3], "battery_quanta": battery_quanta}],
            }
        )
    )


@st.composite
def small_scenarios(draw, identical: bool = False):
    """Grids of 3..5 cells a side, 1..3 nodes, tau <= 8; `identical`: Theorem 1's nodes."""
    g = draw(st.integers(3, 5))
    cell = st.tuples(st.integers(0, g - 1), st.integers(0, g - 1)).map(list)
    start, final = draw(cell), draw(cell)
    distance = abs(start[0] - final[0]) + abs(start[1] - final[1])
    m = draw(st.integers(1, 3))
    battery, aoi_max = draw(st.integers(0, 8)), draw(st.integers(m if identical else 1, 7))
    nodes = [
        {
            "cell": draw(cell),
            "battery_quanta": battery if identical else draw(st.integers(0, 8)),
            "aoi_max": aoi_max if identical else draw(st.integers(1, 7)),
        }
        for _ in range(m)
    ]
    return scenario_from_dict(
        {
            "grid_size": g,
            "cell_size_m": 100,
            "height_m": 100,
            "start": start,
            "final": final,
            "tau": draw(st.integers(max(1, distance), 8)),
            "nodes": nodes,
        }
    )


def all_policies():
    return [DistancePolicy(), RandomWalkPolicy(), ExactPolicy(), BeamPolicy(width=2)]


# --- the factory ----------------------------------------------------------------------------------


def test_make_policy_builds_each_policy_by_name():
    built = {name: make_policy(name) for name in ("distance", "random", "exact", "beam")}
    assert {name: type(p) for name, p in built.items()} == {
        "distance": DistancePolicy,
        "random": RandomWalkPolicy,
        "exact": ExactPolicy,
        "beam": BeamPolicy,
    }
    assert all(p.name == name for name, p in built.items())
    assert make_policy("beam", width=7).width == 7
    assert make_policy("exact", time_limit_s=5).time_limit_s == 5


def test_make_policy_rejects_unknown_names_listing_the_known_ones():
    with pytest.raises(
        ValueError, match="unknown policy 'dqn': known policies are distance, random, exact, beam"
    ):
        make_policy("dqn")


# --- distance-based ---------------------------------------------------------------------------------


def test_distance_policy_on_scenario_1_updates_within_two_cells_of_the_node():
    model = paper("paper-1-y5")  # the straight flight passes over the node at (5, 5)
    g, actions = run_episode(model, DistancePolicy())
    states, _ = model.rollout(actions)
    scheduled = [s.cell for s, a in zip(states, actions) if model.decode_action(a)[1]]
    assert scheduled == [(4, 5), (5, 5), (6, 5)]
    assert g == 1 + 2 + 3 + 4 + 5 + 1 + 1 + 1 + 2 + 3


def test_distance_policy_on_scenario_2_climbs_until_no_slack_and_never_gets_close_enough():
    model = paper("paper-2")
    g, actions = run_episode(model, DistancePolicy())
    # toward node 1 at (2, 10) along y (the larger difference) until the slack is 0 at (0, 8),
    # then toward L_f = (10, 5), the larger difference first; (2, 8) and (8, 8) are exactly
    # 2 cells from the nodes: not less than 2
    assert labels(model, actions) == ([["N", 0]] * 3 + [["E", 0]] * 8 + [["S", 0], ["E", 0]] * 2 + [["S", 0]])
    assert g == sum(range(1, 17))


@pytest.mark.parametrize("battery_quanta, g", [(1, 1 + 2 + 3 + 4), (2, 1 + 2 + 3 + 1)])
def test_distance_policy_schedules_only_what_the_battery_pays(battery_quanta, g):
    model = line_scenario(battery_quanta)  # e_T = 3, 2, 3 from (1, 2), (2, 2), (3, 2)
    assert run_episode(model, DistancePolicy())[0] == g


@pytest.mark.parametrize(
    "cell, aoi, move",
    [
        ((0, 5), (1, 1), "N"),  # AoI tie: node 1 at (2, 10); |dy| = 5 > |dx| = 2
        ((0, 5), (1, 2), "E"),  # node 2 at (8, 10): |dx| = 8 > |dy| = 5
        ((3, 5), (1, 2), "E"),  # |dx| = |dy| = 5: x first
        ((8, 10), (1, 2), "I"),  # above the node with the largest AoI: stay
    ],
)
def test_distance_policy_steps_toward_the_oldest_node_along_the_larger_difference(cell, aoi, move):
    model = paper("paper-2")
    policy = DistancePolicy()
    policy.reset(model)
    action = policy.act(State(slot=1, cell=cell, aoi=aoi, battery=(0, 0)))
    assert model.action_label(action) == [move, 0]


def test_distance_policy_heads_for_the_final_cell_once_the_slack_is_0():
    model = paper("paper-2")
    policy = DistancePolicy()
    policy.reset(model)
    state = State(slot=4, cell=(0, 8), aoi=(4, 4), battery=(5, 5))
    assert model.slack(state) == 0
    assert model.action_label(policy.act(state)) == ["E", 0]


def test_distance_policy_falls_back_to_a_feasible_move_toward_the_final_cell():
    model = paper("paper-2")
    policy = DistancePolicy()
    policy.reset(model)
    state = State(slot=4, cell=(0, 7), aoi=(4, 4), battery=(5, 5))  # slack 1: N is infeasible
    assert model.slack(state) == 1 and model.why_infeasible(state, model.encode_action("N", 0))
    assert model.action_label(policy.act(state)) == ["E", 0]


# --- random walk ----------------------------------------------------------------------------------


def test_random_walk_is_reproducible_by_seed():
    model = paper("paper-4-tau30")
    assert run_episode(model, RandomWalkPolicy(), seed=3) == run_episode(model, RandomWalkPolicy(), seed=3)
    assert (
        run_episode(model, RandomWalkPolicy(), seed=3)[1] != run_episode(model, RandomWalkPolicy(), seed=4)[1]
    )


def test_random_walk_draws_every_feasible_action_and_nothing_else():
    model = paper("paper-2")
    policy = RandomWalkPolicy()
    policy.reset(model, seed=0)
    state = State(slot=2, cell=(2, 9), aoi=(2, 2), battery=(5, 5))
    drawn = {policy.act(state) for _ in range(2000)}
    assert drawn == set(model.feasible_actions(state))
    assert len(drawn) == 5 * 2  # slack 3: every move; nobody or node 1 (e_T = 2; node 2's is 38)


# --- the solvers as policies ----------------------------------------------------------------------


def test_exact_policy_plays_the_optimal_schedule():
    model = paper("paper-2")
    g, actions = run_episode(model, ExactPolicy())
    assert g == 82
    assert actions == solve_exact(model).actions


def test_beam_policy_plays_the_beam_schedule():
    assert run_episode(paper("paper-1-y8"), BeamPolicy())[0] == 22


def test_exact_policy_plans_again_after_the_flight_deviates():
    model = paper("paper-2")
    policy = ExactPolicy()
    policy.reset(model)
    first = model.initial_state()
    assert model.action_label(policy.act(first)) == ["N", 0]
    state, cost = model.step(first, model.encode_action("I", 0))  # the UAV held position instead
    states, total = [first, state], cost
    while not model.done(state):
        state, cost = model.step(state, policy.act(state))
        states.append(state)
        total += cost
    assert states[-1].cell == (10, 5)
    assert total == pytest.approx(1.0 + exhaustive_cost_to_go(model)(states[1]), abs=1e-12)
    assert policy.states[0] == states[1]  # the schedule now played starts where the UAV was


# --- properties of every policy -------------------------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.integers(0, 2**16))
def test_no_policy_takes_an_infeasible_action_and_every_episode_ends_at_the_final_cell(scenario, seed):
    model = Model(scenario)
    for policy in all_policies():
        _, actions = run_episode(model, policy, seed=seed)  # checked steps raise if infeasible
        states, _ = model.rollout(actions)
        assert len(actions) == model.tau
        assert states[-1].cell == scenario.final


@pytest.mark.parametrize("name", ["paper-1-y7", "paper-2", "paper-4-tau10", "paper-4-tau20"])
def test_every_policy_lies_within_theorem_1_on_the_papers_identical_nodes(name):
    model = paper(name)
    lo, hi = theorem1_bounds(model.num_nodes, model.tau, 50)
    gs = [run_episode(model, p, seed=s)[0] for p in all_policies() for s in range(3)]
    assert all(lo - 1e-9 <= g <= hi + 1e-9 for g in gs)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(identical=True), st.integers(0, 2**16))
def test_every_policy_lies_within_theorem_1_for_identical_nodes(scenario, seed):
    model = Model(scenario)
    lo, hi = theorem1_bounds(model.num_nodes, model.tau, int(model.aoi_max[0]))
    for policy in all_policies():
        g, _ = run_episode(model, policy, seed=seed)
        assert lo - 1e-9 <= g <= hi + 1e-9


def test_random_walk_mean_lies_within_theorem_1():
    model = paper("paper-4-tau30")
    lo, hi = theorem1_bounds(3, 30, 50)
    mean = np.mean([run_episode(model, RandomWalkPolicy(), seed=s)[0] for s in range(200)])
    assert lo <= mean <= hi
