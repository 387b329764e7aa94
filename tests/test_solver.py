"""The exact solver and the beam search: known optima, agreement with a plain exhaustive DP, bounds."""

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.policies.base import run_episode
from planner.policies.baselines import DistancePolicy, RandomWalkPolicy
from planner.search.bounds import LowerBound, cost_units
from planner.search.solver import EXACT_SEARCH_ENTRIES, SolverTimeout, solve, solve_beam, solve_exact
from twin.model import Model, State, theorem1_bounds
from twin.scenario import load_scenario, scenario_from_dict


def exhaustive_cost_to_go(model: Model):
    """V(s): the least sum of c(k), k = s.slot..tau, over every feasible schedule (no pruning)."""

    @functools.cache
    def value(state: State) -> float:
        if model.done(state):
            return 0.0
        if model.arrived(state):
            return model.tail_cost(state)
        return min(
            cost + value(nxt)
            for nxt, cost in (model.step(state, a, check=False) for a in model.feasible_actions(state))
        )

    return value


def reachable_states(model: Model) -> list[State]:
    seen, frontier = {model.initial_state()}, [model.initial_state()]
    while frontier:
        state = frontier.pop()
        if model.done(state) or model.arrived(state):
            continue
        for action in model.feasible_actions(state):
            nxt, _ = model.step(state, action)
            if nxt not in seen:
                seen.add(nxt)
                frontier.append(nxt)
    return sorted(seen, key=lambda s: (s.slot, s.cell, s.aoi, s.battery))


@st.composite
def small_scenarios(draw):
    """Grids of 3..5 cells a side, 1..3 nodes, tau <= 8; weights equal, or not and irrational."""
    g = draw(st.integers(3, 5))
    cell = st.tuples(st.integers(0, g - 1), st.integers(0, g - 1)).map(list)
    start, final = draw(cell), draw(cell)
    distance = abs(start[0] - final[0]) + abs(start[1] - final[1])
    m = draw(st.integers(1, 3))
    nodes = [
        {"cell": draw(cell), "battery_quanta": draw(st.integers(0, 8)), "aoi_max": draw(st.integers(1, 7))}
        for _ in range(m)
    ]
    if draw(st.booleans()):
        for node in nodes:
            node["weight"] = draw(st.sampled_from([0.5, 1.0, 2.0, 0.1 * np.pi]))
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


# --- the paper's instances ------------------------------------------------------------------------


@pytest.mark.parametrize("y, optimum", [(5, 14), (6, 15), (7, 18), (8, 22), (9, 30), (10, 31)])
def test_scenario_1_exact_optima(y, optimum):
    model = Model(load_scenario(f"paper-1-y{y}"))
    solution = solve_exact(model)
    assert (solution.sum_aoi, solution.method, solution.optimal) == (optimum, "exact", True)
    assert len(solution.actions) == model.tau
    assert model.sum_aoi(solution.actions) == optimum


def test_scenario_2_exact_optimum_is_82():
    solution = solve_exact(Model(load_scenario("paper-2")))
    assert (solution.sum_aoi, solution.optimal) == (82, True)


def test_scenario_2_optimal_route_updates_node_1_from_2_8_and_node_2_from_8_8():
    model = Model(load_scenario("paper-2"))
    actions = solve_exact(model).actions
    states, _ = model.rollout(actions)
    schedules = [
        (model.decode_action(a)[1], s.cell) for s, a in zip(states, actions) if model.decode_action(a)[1]
    ]
    assert schedules == [(1, (2, 8)), (2, (8, 8))]
    assert [s.cell for s in states[:4]] == [(0, 5), (0, 6), (0, 7), (0, 8)]
    assert states[-1].cell == (10, 5)


def test_scenario_4_tau_20_exact_optimum():
    model = Model(load_scenario("paper-4-tau20"))
    solution = solve_exact(model, time_limit_s=120)
    assert solution.optimal
    assert solution.sum_aoi == pytest.approx(158 / 3, abs=1e-12)


def test_wider_dual_tables_prune_to_the_optimum_from_the_optimum_itself():
    """The search's tables at EXACT_SEARCH_ENTRIES (AoI cap 18, not 11) are a bound like the narrow
    ones: pruned by the optimum itself (any state of the optimal schedule bounded above its cost
    would be cut), the search still ends at paper-4-tau10's 62 / 3."""
    model = Model(load_scenario("paper-4-tau10"))
    solution = solve_exact(model, upper_bound=62 / 3, table_entries=EXACT_SEARCH_ENTRIES)
    assert solution.optimal and solution.sum_aoi == pytest.approx(62 / 3, abs=1e-12)
    assert model.sum_aoi(solution.actions) == pytest.approx(62 / 3, abs=1e-12)


def test_beam_search_is_exact_when_the_width_never_binds():
    solution = solve_beam(Model(load_scenario("paper-2")))
    assert (solution.sum_aoi, solution.method, solution.optimal) == (82, "beam", True)


def test_a_narrow_beam_lies_between_the_optimum_and_the_baselines():
    model = Model(load_scenario("paper-4-tau20"))
    beam = solve_beam(model, width=50)
    distance_g, _ = run_episode(model, DistancePolicy())
    random_g = np.mean([run_episode(model, RandomWalkPolicy(), seed=s)[0] for s in range(50)])
    assert not beam.optimal
    assert 158 / 3 - 1e-9 <= beam.sum_aoi <= min(distance_g, random_g)
    assert model.sum_aoi(beam.actions) == beam.sum_aoi


def test_exact_search_past_its_time_limit_raises():
    with pytest.raises(SolverTimeout, match="time limit"):
        solve_exact(Model(load_scenario("paper-4-tau100")), time_limit_s=0.2)


def test_solve_dispatches_by_method_and_rejects_unknown_ones():
    model = Model(load_scenario("paper-1-y5"))
    assert solve(model, "beam").method == "beam"
    assert solve(model).sum_aoi == 14
    with pytest.raises(ValueError, match="unknown method 'dp': use one of exact, beam"):
        solve(model, "dp")


def test_an_upper_bound_below_the_optimum_is_reported():
    with pytest.raises(ValueError, match="no schedule has G <= 13"):
        solve_exact(Model(load_scenario("paper-1-y5")), upper_bound=13)


def test_an_upper_bound_equal_to_the_optimum_still_finds_it():
    solution = solve_exact(Model(load_scenario("paper-2")), upper_bound=82)
    assert (solution.sum_aoi, solution.optimal) == (82, True)


def test_a_solution_from_an_arrived_state_stays_and_counts_the_tail():
    model = Model(load_scenario("paper-2"))
    state = State(slot=13, cell=(10, 5), aoi=(3, 7), battery=(0, 5))
    solution = solve_exact(model, state)
    assert solution.actions == [model.encode_action("I", 0)] * 4
    assert solution.sum_aoi == model.tail_cost(state) == ((3 + 4 + 5 + 6) + (7 + 8 + 9 + 10)) / 2


def test_costs_are_integral_units_for_rational_weights():
    model = Model(load_scenario("paper-4-tau10"))
    assert cost_units(model) == ((1, 1, 1), pytest.approx(1 / 3), True)


# --- agreement with a plain exhaustive DP -----------------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios())
def test_exact_solver_agrees_with_exhaustive_dp(scenario):
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    solution = solve_exact(model)
    assert solution.optimal
    assert solution.sum_aoi == pytest.approx(optimum, rel=1e-9, abs=1e-9)
    assert model.sum_aoi(solution.actions) == solution.sum_aoi


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.sampled_from([{"beam_width": 1}, {"beam_width": 3}, "tie"]))
def test_branch_and_bound_agrees_with_exhaustive_dp(scenario, options):
    """A one- or three-state beam leaves the branch and bound to do the work; so does a bound tie."""
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    options = {"upper_bound": optimum} if options == "tie" else options
    assert solve_exact(model, **options).sum_aoi == pytest.approx(optimum, rel=1e-9, abs=1e-9)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.randoms(use_true_random=False))
def test_exact_solver_from_any_reachable_state_agrees_with_exhaustive_dp(scenario, rng):
    model = Model(scenario)
    value = exhaustive_cost_to_go(model)
    state = rng.choice(reachable_states(model))
    solution = solve_exact(model, state, beam_width=2)
    assert len(solution.actions) == model.tau - state.slot + 1
    assert solution.sum_aoi == pytest.approx(value(state), rel=1e-9, abs=1e-9)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios())
def test_lower_bound_never_exceeds_the_cost_to_go(scenario):
    model = Model(scenario)
    value = exhaustive_cost_to_go(model)
    weights, unit, _ = cost_units(model)
    bound = LowerBound(model, weights)
    bound.add_dual(model.initial_state(), refine=True)
    states = [s for s in reachable_states(model) if s.slot >= 2 and not (model.done(s) or model.arrived(s))]
    for slot in sorted({s.slot for s in states}):
        group = [s for s in states if s.slot == slot]
        at = (
            slot,
            np.array([model.cell_index(s.cell) for s in group]),
            np.array([s.aoi for s in group]),
            np.array([s.battery for s in group]),
        )
        truth = np.array([value(s) for s in group])
        assert np.all(bound(*at) * unit <= truth + 1e-9)
        assert np.all(bound.rank(*at) * unit <= truth + 1e-9)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.integers(1, 4))
def test_beam_lies_between_the_optimum_and_the_no_update_cost(scenario, width):
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    beam = solve_beam(model, width=width)
    assert beam.sum_aoi >= optimum - 1e-9
    assert beam.sum_aoi == model.sum_aoi(beam.actions)
    if beam.optimal:
        assert beam.sum_aoi == pytest.approx(optimum, rel=1e-9, abs=1e-9)


# --- Theorem 1 --------------------------------------------------------------------------------------


def unbound_scenario(m: int, tau: int) -> Model:
    """Identical nodes whose batteries pay e_T from anywhere for every slot (e_T <= 33 on a 5 x 5
    grid), so neither energy nor distance binds."""
    return Model(
        scenario_from_dict(
            {
                "grid_size": 5,
                "cell_size_m": 100,
                "height_m": 100,
                "start": [0, 2],
                "final": [4, 2],
                "tau": tau,
                "nodes": [
                    {"cell": [2, 4 - 2 * j], "battery_quanta": 33 * tau, "aoi_max": 50} for j in range(m)
                ],
            }
        )
    )


@pytest.mark.parametrize("m, tau", [(1, 6), (2, 6), (3, 6), (3, 8)])
def test_exact_optimum_reaches_the_theorem_1_minimum_when_nothing_binds(m, tau):
    model = unbound_scenario(m, tau)
    assert solve_exact(model).sum_aoi == pytest.approx(theorem1_bounds(m, tau, 50)[0], abs=1e-12)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios())
def test_the_exact_search_with_a_handed_in_bound_and_the_per_node_bound_keeps_the_optimum(scenario):
    from planner.search.auto import fallback_plan
    from planner.search.solver import add_node_bound

    model = Model(scenario)
    start = model.initial_state()
    optimum = solve_exact(model).sum_aoi
    weights, _, _ = cost_units(model)
    bound = LowerBound(model, weights)
    bound.add_dual(start, None)
    add_node_bound(model, start, bound, None)  # only where some battery is below the slots left
    if int(model.battery_max.min()) >= model.tau:
        assert not bound.extra
    upper = model.sum_aoi(fallback_plan(model, start))
    found = solve_exact(model, upper_bound=upper, bound=bound)
    assert found.sum_aoi == pytest.approx(optimum)
    assert model.sum_aoi(found.actions) == pytest.approx(optimum)
