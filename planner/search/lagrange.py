"""A Lagrangian primal heuristic: plans from the routes of the dual relaxation (`bounds._RelaxedProblem`).

At prices mu per battery quantum, the relaxed DP (no batteries, AoI capped, each update charged
mu * e_T) is solved exactly backwards; its cheapest route from the root (cells and schedule, a
forward pass through the tables) costs close to the optimum at the dual's optimal prices but may
spend more quanta than a battery holds. `relaxed_plan` extracts it; `schedule_on_route` repairs it:
the UAV's route (its cells per slot) is kept and the schedule re-solved over the twin itself (the
search of `planner.search.solver` in the corridor of radius 0 around the route), which respects
every battery. Prices around the dual optimum (`price_family`) give a family of routes, each repaired
and then polished by the local search (`planner.search.local.improve`) in benchmarks/best_plans.py
--lagrange. Measured (7 prices, 20-30 s of local search each, load 4-6): paper-4-tau50 214 -> 210.33,
tau60 284.67 -> 275.67, tau70 348.33 -> 346, tau80 449.67 -> 423.33 (418 after a further 60 s of
local search), tau90 518.67 -> 503.67; tau100 only 602 against the stored 599 (repaired G 657-840,
from tau90's best prices; 627-659 from its own dual's); a larger AoI cap (35, --route-entries 5300000)
gives the same routes there (682.33 -> 602, 664.67 -> 620.67), so the cap is not what limits it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from planner.search.bounds import LowerBound, _RelaxedProblem, cost_units
from planner.search.local import corridor_model, route_cells
from planner.search.rows import RowBound
from planner.search.solver import _Search, _sum_aoi_from
from twin.model import IDLE, Model, State

# One slot's table of the relaxed DP (cells x capped AoI) for the routes: the tables of all slots are
# kept for the forward pass, tau x this x 4 bytes (paper-4-tau100: cap 27, 1 GB). A small cap lets the
# relaxed route leave a node unvisited for free past it (paper-4-tau50, cap 16: repaired G 259-309).
ROUTE_TABLE_ENTRIES = 2_500_000
# The prices: the root dual's cutting-plane ascent at this table size (cap 16: paper-4-tau50 in 16 s,
# prices within 2% of those at 2_500_000, which take 82 s).
PRICE_TABLE_ENTRIES = 400_000
PRICE_BUNDLE_STEPS = 20
# States per slot of the schedule's search on a fixed route (only AoI and batteries vary).
SCHEDULE_WIDTH = 400


@dataclass
class LagrangePlan:
    prices: np.ndarray  # mu per node, cost units per quantum
    relaxed_actions: list[int]  # the relaxed DP's route and schedule (may overspend a battery)
    actions: list[int]  # the repaired plan: feasible in the twin
    sum_aoi: float  # G of `actions` from the root


def relaxed_problem(model: Model, table_entries: int = ROUTE_TABLE_ENTRIES) -> _RelaxedProblem:
    """The relaxed problem with the AoI cap that makes one slot's table `table_entries` entries."""
    weights, _, _ = cost_units(model)
    cap = max(2, int((table_entries / model.num_cells) ** (1.0 / model.num_nodes)))
    return _RelaxedProblem(model, np.asarray(weights), np.minimum(model.aoi_max, cap))


def relaxed_plan(model: Model, relaxed: _RelaxedProblem, mu: np.ndarray, root: State) -> list[int]:
    """The relaxed DP's cheapest actions from `root` at prices `mu`: each slot the move and update of
    least price + next value (`_RelaxedProblem.route`), padded with (I, 0) after arrival.
    Batteries are not checked: the plan may overspend them."""
    tables = relaxed.solve(mu, root.slot, None, keep=True)
    m = model.num_nodes
    steps, arrived = relaxed.route(mu, tables, root)
    actions = [v * (m + 1) + w for _, v, w in steps]
    if arrived:  # (I, 0) to the end
        actions += [IDLE * (m + 1)] * (model.tau - root.slot + 1 - len(actions))
    return actions


def drop_overspent(model: Model, root: State, actions: list[int]) -> list[int]:
    """`actions` with every update a battery cannot pay (eq. 5) replaced by nobody (w = 0), the move
    kept: a feasible plan on the same route (the relaxed plan's moves are feasible, as L_f stays
    reachable in the relaxed DP too)."""
    m = model.num_nodes
    state, repaired = root, []
    for action in actions:
        if model.why_infeasible(state, action) is not None:
            move, _ = model.decode_action(action)
            action = move * (m + 1)
        state, _ = model.step(state, action)
        repaired.append(action)
    return repaired


def schedule_on_route(
    model: Model,
    root: State,
    actions: list[int],
    width: int = SCHEDULE_WIDTH,
    bound: LowerBound | None = None,
) -> list[int] | None:
    """The best schedule the beam of `width` finds on the route of `actions` (its cells per slot from
    `root`, batteries ignored), every battery respected (the twin's own transitions, eq. 5): a
    feasible plan, or None if the search found none (only when the route itself is infeasible)."""
    weights, _, _ = cost_units(model)
    route = route_cells(model, root, actions)
    on_route = corridor_model(model, root.slot, route, root.slot, model.tau, 0)
    bound = bound or RowBound(model, weights)
    found, _, _, _ = _Search(on_route, root, bound, width, math.inf, None).run()
    return found


def price_family(
    mu: np.ndarray, spread: tuple[float, ...], rng: np.random.Generator, count: int
) -> Iterator[np.ndarray]:
    """`mu` itself, `mu` scaled by each factor of `spread`, then `count` random prices: each node's
    price times exp(N(0, 0.3^2)) (the relaxed routes change with the price ratios)."""
    yield mu.copy()
    for factor in spread:
        yield mu * factor
    for _ in range(count):
        yield mu * np.exp(rng.normal(0.0, 0.3, size=len(mu)))


def lagrange_plans(
    model: Model,
    prices: list[np.ndarray] | Iterator[np.ndarray],
    *,
    root: State | None = None,
    bound: LowerBound | None = None,
    table_entries: int = ROUTE_TABLE_ENTRIES,
    width: int = SCHEDULE_WIDTH,
) -> Iterator[LagrangePlan]:
    """For each price vector, the relaxed plan and its repair: the better of `drop_overspent` and
    `schedule_on_route` (ranked by `bound`: one with the dual tables ranks far better than the rank
    bound alone, paper-4-tau50 242.67 against 264.67 at mu*)."""
    root = root or model.initial_state()
    relaxed = relaxed_problem(model, table_entries)
    weights, _, _ = cost_units(model)
    bound = bound or RowBound(model, weights)
    for mu in prices:
        relaxed_actions = relaxed_plan(model, relaxed, np.asarray(mu, dtype=np.float64), root)
        dropped = drop_overspent(model, root, relaxed_actions)
        best, g = dropped, _sum_aoi_from(model, root, dropped)
        searched = schedule_on_route(model, root, relaxed_actions, width, bound)
        if searched is not None and _sum_aoi_from(model, root, searched) < g:
            best, g = searched, _sum_aoi_from(model, root, searched)
        yield LagrangePlan(np.asarray(mu), relaxed_actions, best, g)


def dual_prices(
    model: Model,
    root: State | None = None,
    table_entries: int = PRICE_TABLE_ENTRIES,
    bundle_steps: int = PRICE_BUNDLE_STEPS,
) -> tuple[np.ndarray, float]:
    """(the prices, the dual bound in cost units) of the root's dual, by the cutting-plane ascent."""
    root = root or model.initial_state()
    weights, _, _ = cost_units(model)
    bound = LowerBound(model, weights)
    value = bound.add_dual(
        root, refine=True, table_entries=table_entries, keep=False, bundle_steps=bundle_steps
    )
    assert bound.root_prices is not None
    return bound.root_prices, value
