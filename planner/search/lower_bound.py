"""Certified lower bounds on the optimum of G (eq. 7): `certified_lower_bound`.

A lower bound is certified when no schedule of the scenario can have a smaller G. Three sources,
each sound, the largest wins:
- "relaxation": `LowerBound` (planner/search/bounds.py) at the children of s(1): the rank
  relaxation (one update per slot, energy-reachable updates per node) and the Lagrangian dual of
  the batteries (eq. 5) solved as a DP over cells and capped AoI; the per-node relaxation
  (`NodeBound`, planner/search/lower_bound_nodes.py: each node alone with the UAV, battery and
  AoI exact); the dual again at s(1) with a wider AoI cap;
- "search": the exact search (planner/search/solver.py) run for a state budget. Every schedule
  passes through a state of each slot it reaches, or through one that dominates it, or was pruned
  because cost so far + bound >= the best G known, or arrived earlier; so at each slot
  min(best G closed so far, min over the slot's states of cost so far + bound) bounds the optimum,
  and the bound is the largest over the slots the search reached;
- "exact": the search finished: the value is the optimum itself (and `optimum` its schedule).
The gap of a plan with G is (G - value) / value.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from planner.search.bounds import RELAXED_TABLE_ENTRIES, LowerBound, _Expired, cost_units
from planner.search.lower_bound_nodes import NODE_TABLES_KEPT, NodeBound
from planner.search.solver import (
    DEFAULT_BEAM_WIDTH,
    EXACT_STATE_LIMIT,
    Solution,
    SolverTimeout,
    _Search,
    _sum_aoi_from,
    _two_beams,
    _upper_units,
)
from twin.model import Model, State

# States the exact search may expand before it stops and reports its frontier bound: a few minutes
# on one core for the paper's instances.
DEFAULT_STATE_BUDGET = 2_000_000
# Entries of the one-slot table of the wider dual relaxation at the root (AoI capped at 27 for the
# paper's 3 nodes on 121 cells, against 11 in the search's tables; seconds to a minute at tau =
# 100). Measured: paper-4-tau100 490.1 at 150k entries, 553.2 at 500k and at 2M (the cap no
# longer binds there); paper-3-e32 735.1 at 600k, 794.2 at 2.5M (ages grow long where batteries bind).
WIDE_TABLE_ENTRIES = 2_500_000
# Tables the wide relaxation solves climbing node by node from its best common price, after the
# 7 of that price's search, from factors 2^(1/4). Measured on paper-3-e32 at 2.5M entries: 794.22
# at the common price, 800.69 after 5 more tables from 2^(1/4), 795.20 from 2^(1/2); the prices
# of a narrower table are no start (630.66 there).
WIDE_EVALUATIONS = 5
WIDE_FIRST_STEP_LOG2 = 0.25
# Steps of the cutting-plane ascent of the wide dual's prices (`LowerBound.add_dual`'s
# bundle_steps) that the offline certified table asks for in place of the climb (`wide_bundle_steps`;
# 0, the default, keeps the climb). Measured on paper-4-tau80 at 2.5M entries: 409.53 after the
# climb's 5 tables, 413.42 after 14 steps (no further rise to 20: the dual's optimum), 3-5 s a table.
OFFLINE_BUNDLE_STEPS = 20
# The wide dual once more with one node's battery exact (`battery_entries`, offline only): the
# entries of its one-slot table and the factor on that node's price. Measured on paper-4-tau80 at
# the cutting-plane prices (413.42), node 2 exact at AoI cap 18 (71M entries): 414.37 with its
# price x 0.6, 414.38 x 0.3; 190-200 s each at load 3.
OFFLINE_BATTERY_ENTRIES = 72_000_000
BATTERY_PRICE_FACTOR = 0.5
# Entries of the one-slot tables of the search's dual bound that the offline certified table asks
# for (`search_entries`, with an upper bound given; the default is the searches' own
# RELAXED_TABLE_ENTRIES). Measured on paper-4-tau50 from 214.33: search bound 202.67 at 150k
# entries (AoI cap 11), 206.67 at 700k (cap 18) after 4.36M states, 206 s at load 5.
OFFLINE_SEARCH_ENTRIES = 700_000
# Relative margin taken off bounds computed in floating point (irrational weights).
FLOAT_MARGIN = 1e-9


@dataclass(frozen=True)
class LowerBoundResult:
    """A certified lower bound on G from `state` (default s(1)) and how it was obtained."""

    value: float  # no schedule has a smaller G
    method: str  # "exact", "search" or "relaxation" (see the module docstring)
    seconds: float
    states_expanded: int
    optimum: Solution | None  # the optimal schedule, when method is "exact"
    best: Solution | None  # the best schedule the searches found (None if an upper_bound pruned all)


def gap(sum_aoi: float, lower_bound: float) -> float:
    """(G - lower bound) / lower bound: how far above a certified bound a plan can be at most."""
    if lower_bound <= 0:
        return math.inf if sum_aoi > lower_bound else 0.0
    return max(0.0, (sum_aoi - lower_bound) / lower_bound)


def meets(sum_aoi: float, lower_bound: float) -> bool:
    """Whether a plan's G equals the certified bound (up to float rounding): it is optimal."""
    return sum_aoi <= lower_bound + 1e-9 * max(1.0, abs(lower_bound))


class _Stop(Exception):
    """The state budget or the time limit was reached: the bound so far stands."""


def _root_relaxation(model: Model, state: State, bound: LowerBound) -> float:
    """c(state) + the least over the feasible actions of the next state's bound (cost units)."""
    here = float(np.asarray(state.aoi) @ bound.weights)
    best = math.inf
    children = []
    for action in model.feasible_actions(state):
        child, _ = model.step(state, action, check=False)
        if model.arrived(child) or model.done(child):
            best = min(best, here + _tail_units(model, child, bound))
        else:
            children.append(child)
    if children:
        cells = np.array([model.cell_index(c.cell) for c in children])
        aois = np.array([c.aoi for c in children], dtype=np.int64)
        batteries = np.array([c.battery for c in children], dtype=np.int64)
        values = bound(children[0].slot, cells, aois, batteries)
        best = min(best, here + float(np.min(values)))
    return best


def _tail_units(model: Model, state: State, bound: LowerBound) -> float:
    """The deterministic rest after arrival (Model.tail_cost) in cost units."""
    if state.slot > model.tau:
        return 0.0
    return float(
        sum(
            bound.weights[j] * model.aoi_run_total[j, a, model.tau - state.slot + 1]
            for j, a in enumerate(state.aoi)
        )
    )


def certified_lower_bound(
    model: Model,
    state: State | None = None,
    *,
    time_limit_s: float | None = None,
    state_budget: int | None = DEFAULT_STATE_BUDGET,
    upper_bound: float | None = None,
    beam_width: int = DEFAULT_BEAM_WIDTH,
    wide_relaxation: bool = True,
    relaxations: bool = True,
    wide_entries: int = WIDE_TABLE_ENTRIES,
    wide_bundle_steps: int = 0,
    search_entries: int = RELAXED_TABLE_ENTRIES,
    battery_entries: int = 0,
) -> LowerBoundResult:
    """A certified lower bound on the least G from `state` (default s(1)): no schedule is better.

    Runs the beam searches of `beam_width` for an incumbent (or takes `upper_bound`, the G of a
    schedule known to exist), builds `LowerBound` with its dual tables, then the exact search,
    which stops after `state_budget` states expanded (None: no budget), when one slot would need
    more than EXACT_STATE_LIMIT states, or at `time_limit_s` (None: none), keeping the best bound
    of the slots it reached (module docstring). When it stopped, with `wide_relaxation`, the dual
    relaxation at the root once more with `wide_entries` (a larger AoI cap): the best common
    price, then WIDE_EVALUATIONS tables of the node-by-node climb, or with `wide_bundle_steps` > 0
    that many steps of the cutting-plane ascent instead (tighter, slower: the offline table's).
    With `upper_bound`, the search's dual tables have `search_entries` entries a slot (a larger AoI
    cap: a tighter search bound, memory tau x 3 tables x 4 bytes each). `battery_entries` > 0: after
    the wide dual, the dual once more with the battery of the node of the highest price kept exact
    in the DP (`LowerBound.battery_dual`, tables of that many entries, its price times
    BATTERY_PRICE_FACTOR): minutes at the paper's sizes.
    `relaxations` False keeps only the rank relaxation when `upper_bound` is given (no dual, no
    per-node tables: instant, and weak). Deterministic for a given budget when no time limit
    stops it. `value` is in units of G; when the search finishes, method is "exact" and `value`
    is the optimum (found by this search, or `upper_bound` itself when nothing beat it)."""
    started = time.perf_counter()
    state = state or model.initial_state()
    deadline = None if time_limit_s is None else started + time_limit_s
    weights, unit, integral = cost_units(model)
    if model.done(state) or model.arrived(state):
        actions = [model.encode_action("I", 0)] * (model.tau - state.slot + 1)
        g = _sum_aoi_from(model, state, actions)
        solution = Solution(g, actions, "exact", True, time.perf_counter() - started, 0)
        return LowerBoundResult(g, "exact", solution.seconds, 0, solution, solution)
    bound = LowerBound(model, weights)
    best_value = _root_relaxation(model, state, bound)
    method = "relaxation"
    expanded = 0
    incumbent: Solution | None = None

    def result(value_units: float, how: str, optimum: Solution | None = None) -> LowerBoundResult:
        if integral and math.isfinite(value_units):  # every G is a whole number of cost units
            value_units = math.ceil(value_units - 1e-6)
        value = value_units * unit
        if not integral:
            value -= FLOAT_MARGIN * max(1.0, abs(value))
        if how == "exact":  # the optimum itself, G recomputed from its schedule (or the given bound)
            value = optimum.sum_aoi if optimum is not None else upper_bound
        if incumbent is not None:  # a bound above an existing schedule's G is impossible
            value = min(value, incumbent.sum_aoi)
        if upper_bound is not None:
            value = min(value, upper_bound)
        return LowerBoundResult(value, how, time.perf_counter() - started, expanded, optimum, incumbent)

    def solution(actions: list[int], how: str) -> Solution:
        g = _sum_aoi_from(model, state, actions)
        return Solution(g, actions, how, how == "exact", time.perf_counter() - started, expanded)

    try:
        if upper_bound is None:
            actions, best_units, complete, expanded = _two_beams(
                model, state, bound, beam_width, math.inf, deadline, refine=True
            )
            incumbent = solution(actions, "exact" if complete else "beam")
            if complete:  # the width never bound: the beam search was exhaustive
                return result(best_units, "exact", incumbent)
        else:
            if relaxations:
                bound.add_dual(state, deadline, refine=True, table_entries=search_entries)
            best_units = _upper_units(upper_bound, unit, integral)
    except _Expired:
        return result(best_value, method)
    best_value = max(best_value, _root_relaxation(model, state, bound))
    if relaxations and NodeBound.fits(
        model
    ):  # the per-node relaxation, and in the search where its tables fit
        nodes = NodeBound(model, bound.weights)
        keep = nodes.kept_entries(state.slot) <= NODE_TABLES_KEPT
        try:
            nodes.solve(state.slot, deadline, keep)
        except _Expired:
            return result(best_value, method)
        root = nodes(
            state.slot,
            np.array([model.cell_index(state.cell)]),
            np.array([state.aoi], dtype=np.int64),
            np.array([state.battery], dtype=np.int64),
        )
        best_value = max(best_value, float(root[0]))
        if keep:
            bound.extra.append(nodes)
    frontier = [best_value]

    def on_layer(slot: int, scores: np.ndarray, best_cost: float, states: int) -> None:
        layer = min(float(best_cost), float(scores.min()) if len(scores) else math.inf)
        frontier[0] = max(frontier[0], layer)
        if state_budget is not None and expanded + search_expanded[0] + states > state_budget:
            raise _Stop
        if states > EXACT_STATE_LIMIT or (deadline is not None and time.perf_counter() > deadline):
            raise _Stop
        search_expanded[0] += states

    search_expanded = [0]
    search = _Search(model, state, bound, None, best_units, deadline, on_layer=on_layer)
    try:
        actions, final_units, _, more = search.run()
    except (_Stop, _Expired, SolverTimeout):
        expanded += search_expanded[0]
        stopped = min(frontier[0], search.best_cost)
        wide = -math.inf
        try:  # the dual relaxation again with a larger AoI cap, at the root only
            if wide_relaxation:
                wide_bound = LowerBound(model, weights)
                wide = wide_bound.add_dual(
                    state,
                    deadline,
                    table_entries=wide_entries,
                    refine=True,
                    keep=False,
                    evaluations=WIDE_EVALUATIONS,
                    first_step_log2=WIDE_FIRST_STEP_LOG2,
                    bundle_steps=wide_bundle_steps,
                )
                prices = wide_bound.root_prices
                if battery_entries > 0 and prices is not None and model.num_nodes > 1:
                    node = int(np.argmax(prices))  # the dearest battery, kept exact
                    trial = prices.copy()
                    trial[node] *= BATTERY_PRICE_FACTOR
                    wide = max(wide, wide_bound.battery_dual(state, node, trial, battery_entries, deadline))
        except _Expired:
            pass
        if wide > stopped:
            return result(min(wide, search.best_cost), "relaxation")
        return result(stopped, "search")
    expanded += more
    if actions is not None:
        incumbent = solution(actions, "exact")
        return result(final_units, "exact", incumbent)
    if incumbent is not None:  # nothing beat the beam searches' schedule: it was optimal
        incumbent = Solution(incumbent.sum_aoi, incumbent.actions, "exact", True, incumbent.seconds, expanded)
        return result(final_units, "exact", incumbent)
    return result(final_units, "exact")  # nothing beat upper_bound: it is the optimum


@dataclass(frozen=True)
class Certificate:
    """A plan's G against a certified lower bound: `optimal` only where they meet."""

    sum_aoi: float
    lower_bound: float
    gap: float  # (sum_aoi - lower_bound) / lower_bound
    optimal: bool
    method: str  # how the bound was obtained ("exact", "search", "relaxation")
    seconds: float


def certify(
    model: Model,
    sum_aoi: float,
    proven_optimal: bool = False,
    *,
    time_limit_s: float | None = None,
    state_budget: int | None = DEFAULT_STATE_BUDGET,
    wide_entries: int = WIDE_TABLE_ENTRIES,
    wide_bundle_steps: int = 0,
    search_entries: int = RELAXED_TABLE_ENTRIES,
    battery_entries: int = 0,
) -> Certificate:
    """The certified lower bound and gap of a plan with G `sum_aoi` from s(1) (a schedule proven
    optimal is its own bound); the search prunes by `sum_aoi`, so it proves the plan optimal when
    nothing can beat it."""
    if proven_optimal:
        return Certificate(sum_aoi, sum_aoi, 0.0, True, "exact", 0.0)
    found = certified_lower_bound(
        model,
        time_limit_s=time_limit_s,
        state_budget=state_budget,
        upper_bound=sum_aoi,
        wide_entries=wide_entries,
        wide_bundle_steps=wide_bundle_steps,
        search_entries=search_entries,
        battery_entries=battery_entries,
    )
    value = min(found.value, sum_aoi)
    return Certificate(
        sum_aoi, value, gap(sum_aoi, value), meets(sum_aoi, value), found.method, found.seconds
    )
