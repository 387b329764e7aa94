"""Certified lower bounds: never above the optimum, the optimum when the search finishes, gaps."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_solver import exhaustive_cost_to_go, reachable_states, small_scenarios

from planner.policies.base import run_episode
from planner.policies.baselines import DistancePolicy
from planner.search.bounds import LowerBound, _RelaxedProblem, cost_units
from planner.search.lower_bound import certified_lower_bound, certify, gap, meets
from planner.search.lower_bound_nodes import NodeBound
from planner.search.solver import solve_beam, solve_exact
from twin.model import Model, State
from twin.scenario import load_scenario


def no_update_g(model: Model) -> float:
    """G of the distance-based policy: a schedule that exists, usually far from the optimum."""
    return run_episode(model, DistancePolicy())[0]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    small_scenarios(),
    st.sampled_from([0, 1, 5, 30, None]),
    st.booleans(),
    st.sampled_from([40, 2_500_000]),
    st.sampled_from([0, 4]),
    st.sampled_from([0, 100_000]),
)
def test_lower_bound_never_exceeds_the_exact_optimum(
    scenario, budget, pruned_by_poor_plan, wide_entries, bundle_steps, battery_entries
):
    """Every source (relaxation at budget 0, a search stopped after a few states, the finished
    search, the wide dual with its cap binding or not, its prices climbed or by cutting planes, one battery
    exact or not) is sound; a one-state beam and a poor incumbent leave the search real work to do."""
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    upper = no_update_g(model) if pruned_by_poor_plan else None
    found = certified_lower_bound(
        model,
        state_budget=budget,
        upper_bound=upper,
        beam_width=1,
        wide_entries=wide_entries,
        wide_bundle_steps=bundle_steps,
        battery_entries=battery_entries,
    )
    assert found.value <= optimum + 1e-9
    assert found.method in ("exact", "search", "relaxation")
    if found.method == "exact":
        assert found.value == pytest.approx(optimum, rel=1e-9, abs=1e-9)
    if found.best is not None:
        assert found.best.sum_aoi >= optimum - 1e-9
        assert model.sum_aoi(model.complete(found.best.actions)) == pytest.approx(found.best.sum_aoi)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios())
def test_unbounded_search_finds_the_optimum_and_its_schedule(scenario):
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    found = certified_lower_bound(model, state_budget=None, beam_width=1)
    assert found.method == "exact"
    assert found.value == pytest.approx(optimum, rel=1e-9, abs=1e-9)
    assert found.optimum is not None and found.optimum.optimal
    assert model.sum_aoi(model.complete(found.optimum.actions)) == pytest.approx(optimum, abs=1e-9)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios())
def test_certify_calls_a_plan_optimal_only_where_it_meets_the_bound(scenario):
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    poor = no_update_g(model)
    cert = certify(model, poor, state_budget=None)
    assert cert.lower_bound == pytest.approx(optimum, rel=1e-9, abs=1e-9)
    assert cert.optimal == math.isclose(poor, optimum, rel_tol=1e-9, abs_tol=1e-9)
    assert cert.gap == pytest.approx(gap(poor, cert.lower_bound))
    assert cert.gap >= 0


def test_gap_and_meets():
    assert gap(110.0, 100.0) == pytest.approx(0.10)
    assert gap(100.0, 100.0) == 0.0
    assert meets(96.0, 96.0) and not meets(97.0, 96.0)
    assert gap(1.0, 0.0) == math.inf


def test_paper_2_bound_is_its_optimum_82():
    found = certified_lower_bound(Model(load_scenario("paper-2")))
    assert (found.value, found.method) == (82, "exact")


def test_scenario_4_tau_20_stopped_search_bounds_below_the_optimum_158_thirds():
    """A budget too small to finish: the frontier bound is below the optimum, and grows with the budget."""
    model = Model(load_scenario("paper-4-tau20"))
    optimum = 158 / 3  # proven by test_solver's test_scenario_4_tau_20_exact_optimum
    beam = solve_beam(model, width=20).sum_aoi
    small = certified_lower_bound(model, state_budget=200, upper_bound=beam)
    # the wide root dual does not depend on the budget: `small` being "search" shows it no higher
    # than small.value <= larger.value, so the larger run skips it (10-16 s at load 5)
    larger = certified_lower_bound(model, state_budget=5_000, upper_bound=beam, wide_relaxation=False)
    assert small.method == "search" and larger.method in ("search", "exact")
    assert small.value <= larger.value <= optimum + 1e-9
    assert small.value > 0.9 * optimum  # the dual relaxation alone is within 10% here


def test_a_state_after_arrival_is_its_own_bound():
    model = Model(load_scenario("paper-2"))
    actions = solve_exact(model).actions
    states, _ = model.rollout(actions)
    arrived: State = next(s for s in states if model.arrived(s))
    found = certified_lower_bound(model, arrived)
    assert found.method == "exact"
    assert found.value == pytest.approx(model.tail_cost(arrived))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios())
def test_per_node_relaxation_never_exceeds_the_cost_to_go_of_any_reachable_state(scenario):
    model = Model(scenario)
    value = exhaustive_cost_to_go(model)
    weights, unit, _ = cost_units(model)
    nodes = NodeBound(model, np.asarray(weights))
    nodes.solve(1)
    states = [s for s in reachable_states(model) if not (model.done(s) or model.arrived(s))]
    for s in states:
        at = nodes(s.slot, np.array([model.cell_index(s.cell)]), np.array([s.aoi]), np.array([s.battery]))
        assert at[0] * unit <= value(s) + 1e-9


def test_per_node_relaxation_is_the_optimum_with_one_node():
    """With one node nothing is relaxed: the per-node DP is the exact optimum (paper-1)."""
    model = Model(load_scenario("paper-1-y7"))
    weights, unit, _ = cost_units(model)
    nodes = NodeBound(model, np.asarray(weights))
    nodes.solve(1, keep=False)
    root = model.initial_state()
    at = nodes(1, np.array([model.cell_index(root.cell)]), np.array([root.aoi]), np.array([root.battery]))
    assert at[0] * unit == solve_exact(model).sum_aoi == 18


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.integers(20, 400), st.integers(0, 4), st.sampled_from([0.25, 0.5]))
def test_dual_climb_stopped_after_some_tables_is_sound_and_grows_with_them(
    scenario, entries, evaluations, step
):
    """The root dual with its node-by-node climb cut after a few tables (as the wide relaxation
    runs): never above the optimum, and no weaker with more tables."""
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    weights, unit, _ = cost_units(model)
    root = model.initial_state()

    def dual(tables: int | None) -> float:
        found = LowerBound(model, weights).add_dual(
            root, refine=True, table_entries=entries, keep=False, evaluations=tables, first_step_log2=step
        )
        return found * unit

    fewer, more, unlimited = dual(evaluations), dual(evaluations + 2), dual(None)
    assert fewer <= more <= unlimited <= optimum + 1e-6 * max(1.0, optimum)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.integers(20, 400), st.integers(1, 8))
def test_dual_by_cutting_planes_is_sound_and_no_weaker_than_its_common_price(scenario, entries, steps):
    """The root dual with its prices from the cutting-plane ascent (the offline table's): never
    above the optimum, and at least the common price it starts from."""
    model = Model(scenario)
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    weights, unit, _ = cost_units(model)
    root = model.initial_state()

    def dual(**how) -> float:
        return (
            LowerBound(model, weights).add_dual(root, refine=True, table_entries=entries, keep=False, **how)
            * unit
        )

    common, ascent = dual(evaluations=0), dual(bundle_steps=steps)
    assert common - 1e-9 <= ascent <= optimum + 1e-6 * max(1.0, optimum)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.lists(st.floats(0.0, 8.0), min_size=6, max_size=6))
def test_route_quanta_is_a_supergradient_of_the_dual(scenario, prices):
    """f(mu') <= f(mu) + (quanta spent on mu's route - quanta left) . (mu' - mu): the cut the
    ascent builds its model from holds at other prices."""
    model = Model(scenario)
    weights, _, _ = cost_units(model)
    bound = LowerBound(model, weights)
    root = model.initial_state()
    caps = np.minimum(model.aoi_max, 4)
    relaxed = _RelaxedProblem(model, bound.weights, caps)
    cell = np.array([model.cell_index(root.cell)])
    spare = np.asarray(root.battery, dtype=np.float64)
    m = model.num_nodes
    mu, other = np.array(prices[:m]), np.array(prices[3 : 3 + m])

    def dual(p: np.ndarray) -> tuple[float, list]:
        tables = relaxed.solve(p, 1, None, keep=True)
        return float(relaxed.lookup(tables[0], cell, np.asarray(root.aoi)[None, :])[0]) - p @ spare, tables

    at, tables = dual(mu)
    slope = relaxed.route_quanta(mu, tables, root) - spare
    assert dual(other)[0] <= at + slope @ (other - mu) + 1e-2


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.integers(0, 2), st.lists(st.floats(0.0, 4.0), min_size=3, max_size=3))
def test_dual_with_one_battery_exact_is_sound_and_exact_for_one_node(scenario, node, prices):
    """The root dual with one node's battery kept in the DP, at any prices: never above the
    optimum; with one node, no price and no cap nothing is relaxed, so it is the optimum."""
    model = Model(scenario)
    node = node % model.num_nodes
    optimum = exhaustive_cost_to_go(model)(model.initial_state())
    weights, unit, _ = cost_units(model)
    bound = LowerBound(model, weights)
    root = model.initial_state()
    mu = np.array(prices[: model.num_nodes])
    found = bound.battery_dual(root, node, mu, table_entries=10**6) * unit
    assert found <= optimum + 1e-6 * max(1.0, optimum)
    if model.num_nodes == 1:
        exact = bound.battery_dual(root, 0, np.zeros(1), table_entries=10**6) * unit
        assert exact == pytest.approx(optimum, rel=1e-5, abs=1e-2)
