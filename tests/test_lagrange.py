"""The Lagrangian primal heuristic: the relaxed DP's route is its optimum, and the repair is feasible."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_baselines import small_scenarios

from planner.search.bounds import cost_units
from planner.search.lagrange import drop_overspent, lagrange_plans, relaxed_plan, relaxed_problem
from planner.search.local import route_cells
from twin.model import Model


def priced_cost(model: Model, actions: list[int], mu: np.ndarray) -> float:
    """The relaxed cost of `actions` in cost units: eq. (7) with no battery check, each update
    charged mu * e_T (the AoI is not capped: these grids' aoi_max lie below the relaxation's cap)."""
    weights, _, _ = cost_units(model)
    state, total = model.initial_state(), 0.0
    for action in actions:
        total += float(np.dot(weights, state.aoi))
        _, node = model.decode_action(action)
        if node:
            total += mu[node - 1] * model.transmit_quanta[model.cell_index(state.cell), node - 1]
        state, _ = model.step(state, action, check=False)
    return total


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.lists(st.floats(0.0, 4.0), min_size=3, max_size=3))
def test_the_relaxed_plan_costs_the_tables_value_and_its_repairs_are_feasible_on_its_route(scenario, prices):
    model = Model(scenario)
    mu = np.array(prices[: model.num_nodes])
    root = model.initial_state()
    relaxed = relaxed_problem(model)
    assert (relaxed.caps == model.aoi_max).all()  # no cap: the relaxed cost is priced_cost
    actions = relaxed_plan(model, relaxed, mu, root)
    assert len(actions) == model.tau
    table = relaxed.solve(mu, root.slot, None, keep=False)[0]
    optimum = float(relaxed.lookup(table, np.array([model.cell_index(root.cell)]), np.array([root.aoi]))[0])
    # the forward pass follows the backward DP: its plan is the relaxed optimum (tables kept just below)
    assert priced_cost(model, actions, mu) == pytest.approx(optimum, rel=1e-4, abs=2e-3)
    route = route_cells(model, root, actions)
    dropped = drop_overspent(model, root, actions)
    model.sum_aoi(dropped)  # a checked replay: raises if a battery is overspent
    assert (route_cells(model, root, dropped) == route).all()
    plan = next(lagrange_plans(model, [mu]))
    assert plan.sum_aoi == pytest.approx(model.sum_aoi(plan.actions))  # feasible, its G as replayed
    assert plan.sum_aoi <= model.sum_aoi(dropped) + 1e-9
    assert (route_cells(model, root, plan.actions) == route).all()
