"""Local search around a plan: the DP re-solves a corridor of cells around the plan's route.

A neighbourhood of a plan is the twin restricted to a corridor: in slots lo..hi the UAV may be in
any cell within `radius` (Manhattan) of the plan's cell in that slot, elsewhere only in the plan's
cell; the schedule (who sends when) is free in every slot. The plan itself lies in the corridor, so
the search (`_Search` of `planner.search.solver`, on a copy of the model whose `move_feasible` is
masked) pruned by the plan's G returns a strictly better plan or nothing: the result only improves.
The bound of the whole twin stays admissible in a corridor (a corridor only removes choices).

A restart (a perturbation move) keeps the plan up to slot lo and re-plans the rest with the beam
search over the whole twin from the plan's state there, pruned by the best G less the prefix's cost:
the beam's width goes to plans that leave the route in any slot from lo on, and again only a strictly
better plan is returned (benchmarks/best_plans.py --restarts found four better plans this way, with
auto from a deviated state).

`improve` cycles windows (whole route at radius 0, i.e. the schedule alone; sliding windows of radius
1; restarts from late slots, the cheapest, to early ones; windows of radius 2 and 3) until a cycle
brings nothing (with a budget left, the cycle again at doubled widths, up to MAX_SCALE times), the
deadline passes or the state budget is spent. Every move is deterministic.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.search.bounds import LowerBound, _Expired, cost_units
from planner.search.rows import RowBound
from planner.search.solver import SolverTimeout, _Search, _sum_aoi_from
from twin.model import Model, State

# States kept per slot in a corridor search: a corridor holds few cells, so few states suffice.
CORRIDOR_WIDTH = 400
# Windows of this share of the slots left, slid by half their length; radius 1, 2, 3. The cheapest
# first: the whole rest first spent auto's 3 s left on paper-3-e32 in one window (822, where the old
# quarter-then-half order gave 820.33); last, it still finds paper-5-k3's 572.67 -> 568.33, which no
# quarter or half window found (auto 10 s, load 2.5-3.0: e32 821, k1 271, k3 568.33)
WINDOW_FRACTIONS = (0.25, 0.5, 1.0)
RADII = (1, 2, 3)
# Restarts: the beam over the whole twin from the plan's state in slot lo, pruned by the best G, from
# SUFFIX_STARTS slots spread over the rest (the latest first), of this width (times the scale).
SUFFIX_STARTS = 8
SUFFIX_WIDTH = 400
# After a fruitless cycle with a deadline or state budget left, the cycle again at twice the widths,
# up to this multiple (corridors and restarts of 6400 states); the corridors widen with the restarts
# (paper-5-k3: 572.67 -> 568.33 by corridors of 800 states, none of 400)
MAX_SCALE = 16


@dataclass
class LocalResult:
    actions: list[int]
    sum_aoi: float
    improvements: int
    searches: int
    states_expanded: int
    budget_spent: bool  # stopped by the deadline or the state budget, not by a fruitless cycle


def route_cells(model: Model, state: State, actions: list[int]) -> np.ndarray:
    """The plan's cell index in slots state.slot..tau + 1 (index 0 is state.slot)."""
    cells = [model.cell_index(state.cell)]
    for action in actions:
        move, _ = model.decode_action(action)
        cells.append(int(model.next_cell[cells[-1], move]))
    return np.array(cells[: model.tau - state.slot + 2])


def corridor_model(model: Model, first_slot: int, route: np.ndarray, lo: int, hi: int, radius: int) -> Model:
    """A shallow copy of `model` whose moves stay in the corridor (see the module's docstring)."""
    allowed = np.zeros((model.tau + 2, model.num_cells), dtype=bool)
    for k, cell in enumerate(route):
        slot = first_slot + k
        r = radius if lo <= slot <= hi else 0
        near = np.abs(model.cell_x - model.cell_x[cell]) + np.abs(model.cell_y - model.cell_y[cell])
        allowed[slot] = near <= r
    restricted = copy.copy(model)
    # move_feasible[n, c, v]: the cell after the move, in slot n + 1, must be in the corridor
    after = allowed[np.minimum(np.arange(model.tau + 2) + 1, model.tau + 1)]
    restricted.move_feasible = model.move_feasible & after[:, model.next_cell]
    return restricted


def _windows(
    first_slot: int,
    tau: int,
    scale: int = 1,
    starts: int = SUFFIX_STARTS,
    radii: tuple[int, ...] = RADII,
    fractions: tuple[float, ...] = WINDOW_FRACTIONS,
) -> list[tuple[int, int, int | None, int | None]]:
    """(lo, hi, radius, width) of one cycle: the schedule alone, the corridor windows of the first
    radius (the cheapest), the restarts from `starts` slots (latest first), then the windows of the
    other radii. radius None is a restart (the whole twin from lo, its beam of SUFFIX_WIDTH * scale);
    width None, a corridor (the caller's width * scale)."""
    span = tau - first_slot + 1
    found: list[tuple[int, int, int | None, int | None]] = [(first_slot, tau, 0, None)]
    # the latest first: the shortest are the cheapest (paper-5-k1: 0.07 s from slot 76)
    step = max(1, span // max(1, min(starts, span)))
    suffixes = [(lo, tau, None, SUFFIX_WIDTH * scale) for lo in range(first_slot, tau + 1, step)][
        : max(0, starts)
    ][::-1]
    for radius in radii:
        for fraction in fractions:
            length = max(4, int(round(span * fraction)))
            step = max(2, length // 2)
            for lo in range(first_slot, tau + 1, step):
                found.append((lo, min(tau, lo + length - 1), radius, None))
                if lo + length - 1 >= tau:
                    break
        if radius == radii[0]:
            found += suffixes
    if not radii:  # the schedule and the restarts alone
        found += suffixes
    return found


def _cost_units_of(states: list[State], weights: tuple) -> float:
    """The cost (eq. 7) of the slots of `states`, in cost units."""
    return float(sum(sum(w * a for w, a in zip(weights, s.aoi)) for s in states))


def _target(best: float, unit: float, integral: bool, prefix_units: float) -> float:
    """What the rest after a prefix of `prefix_units` must cost, in cost units, to beat `best`."""
    if integral:
        return round(best / unit) - prefix_units
    return (best / unit - prefix_units) * (1.0 - 1e-12)


def improve(
    model: Model,
    state: State,
    actions: list[int],
    *,
    deadline: float | None = None,
    state_budget: int | None = None,
    width: int = CORRIDOR_WIDTH,
    bound: LowerBound | None = None,
    progress: Callable[[float], None] | None = None,
    starts: int = SUFFIX_STARTS,
    radii: tuple[int, ...] = RADII,
    fractions: tuple[float, ...] = WINDOW_FRACTIONS,
    scale: int = 1,
    max_scale: int = MAX_SCALE,
) -> LocalResult:
    """`actions` (a feasible plan from `state`) improved by corridor searches (module docstring).
    `starts`, `radii`, `fractions`, `scale` (the first widths' multiple) and `max_scale` vary what it
    explores (benchmarks/best_plans.py --polish: the search is deterministic, so a second polish with
    the same ones from its own plan finds nothing)."""
    weights, unit, integral = cost_units(model)
    bound = bound or RowBound(model, weights)
    best = _sum_aoi_from(model, state, actions)
    improvements = searches = expanded = 0
    stale = 0  # windows tried since the last improvement
    # scale: the widths' multiple, doubled after each fruitless cycle while a budget is left
    while True:
        windows = _windows(state.slot, model.tau, scale, starts, radii, fractions)
        for lo, hi, radius, suffix_width in windows:
            if (deadline is not None and time.perf_counter() > deadline) or (
                state_budget is not None and expanded >= state_budget
            ):
                return LocalResult(actions, best, improvements, searches, expanded, True)
            route = route_cells(model, state, actions)
            # start the search at the window: the plan's prefix before it is kept as it is
            root, prefix, prefix_units = state, [], 0.0
            if lo > state.slot:
                prefix = actions[: lo - state.slot]
                states, _ = model.rollout(prefix, state)
                root = states[-1]
                if model.arrived(root) or model.done(root):
                    stale += 1
                    continue
                prefix_units = _cost_units_of(states[:-1], weights)
            if radius is None:  # a restart: the whole twin from the plan's state in slot lo
                restricted, search_width = model, suffix_width
            else:
                restricted = corridor_model(model, state.slot, route, lo, hi, radius)
                search_width = width * scale
            # the search from the window's root counts only the slots from lo: it must beat the best
            # G less the prefix's cost (the whole best G, as before, pruned far less)
            target = _target(best, unit, integral, prefix_units)
            left = None if state_budget is None else state_budget - expanded
            search = _Search(restricted, root, bound, search_width, target, deadline, state_budget=left)
            try:
                found, _, _, more = search.run()
            except (_Expired, SolverTimeout):  # past the deadline or the states left
                return LocalResult(actions, best, improvements, searches, expanded, True)
            searches += 1
            expanded += more
            if found is not None:
                candidate = prefix + found
                g = _sum_aoi_from(model, state, candidate)  # checked against the full model
                if g < best - 1e-9 * max(1.0, abs(best)):
                    actions, best = candidate, g
                    improvements += 1
                    stale = 0
                    if progress is not None:
                        progress(best)
                    continue
            stale += 1
            if stale >= len(windows):
                if (deadline is None and state_budget is None) or scale >= max_scale:
                    return LocalResult(actions, best, improvements, searches, expanded, False)
                # a budget is left: the same moves with wider beams (the DQN's plan is often the
                # incumbent, and the budget is there to improve it)
                scale, stale = 2 * scale, 0
                break
