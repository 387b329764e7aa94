"""The exact optimum of G (eq. 7) by forward dynamic programming, and a beam search for large instances.

Both expand the twin's states slot by slot from a start state, over A(s(n)) only, and both
- merge identical states (same slot, cell, AoIs and batteries), keeping the cheapest;
- drop dominated states: among states of one slot and cell, a state with batteries all <=, AoIs all
  >= and cost so far >= another's can do no better (eq. 6 is monotone in the AoI, and more battery
  only adds feasible actions, eq. 5);
- close a state on arrival at L_f with `Model.tail_cost` (the rest is deterministic);
- prune by bound: cost so far + an admissible lower bound on the cost to go >= the best G known
  (`LowerBound`).
The exact search starts from the beam searches' G (or a given bound) and prunes only what provably
cannot beat it, so what it returns is optimal; past its time limit it raises `SolverTimeout`. The
beam search keeps the `width` states of each slot with the least cost + lower bound; it runs twice,
ranked by the cheap rank bound and then by the full bound, and keeps the better schedule.

Costs are kept in integer units when the weights lambda_m are small rationals (always for the
presets: lambda = 1/M), so ties are exact; G itself is recomputed from the actions with the model.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.search.bounds import FLOAT_RTOL, RELAXED_TABLE_ENTRIES, LowerBound, _check, _Expired, cost_units
from planner.search.lower_bound_nodes import NODE_TABLES_KEPT, NodeBound
from twin.model import IDLE, MOVES, Model, State

DEFAULT_BEAM_WIDTH = 3000
# Beyond this many states in one slot the exact search gives up (memory grows with it).
EXACT_STATE_LIMIT = 3_000_000
# One slot's table of the dual bound for exact searches over long horizons (`table_entries`): AoI
# capped at 18 for the paper's 3 nodes on 121 cells, against 11 at RELAXED_TABLE_ENTRIES. Pruned by
# the stored plans, it proves paper-4-tau50 (209; 5.2M states, 112 s) and tau60 (273.33; 18.8M
# states, 656 s), where the narrower tables pass 3M states in one slot (load 2-3); tau70 took
# 2,500,000 (cap 27: 342.33, 45.1M states, 2,020 s), and so did tau80 (416, 11.7M states, 692 s).
EXACT_SEARCH_ENTRIES = 700_000
# The per-node bound's tables kept for the searches (`add_node_bound`), in entries of 4 bytes: twice
# the lower-bound module's NODE_TABLES_KEPT, so that paper-3-e64 (117M entries, 470 MB) has them too
# (its beam ranked by them: 712.33 at width 4000, against 751 from auto's 40 s without).
NODE_BOUND_KEPT = 2 * NODE_TABLES_KEPT


# and this many of those just cheaper than it, in blocks of this many states.
DOMINANCE_CHEAPEST = 64
DOMINANCE_RECENT = 256
DOMINANCE_BLOCK = 128


class SolverTimeout(RuntimeError):
    """A search ran past its time limit, or the exact one outgrew its memory: no result is given."""


@dataclass(frozen=True)
class Solution:
    """A schedule from `state.slot` to tau and its G over those slots (the whole episode's G from s(1))."""

    sum_aoi: float
    actions: list[int]  # one per slot, (I, 0) after arrival
    method: str  # "exact" or "beam"
    optimal: bool  # proved optimal
    seconds: float
    states_expanded: int


def _row_keys(columns: list[np.ndarray], sizes: list[int], room: int) -> np.ndarray:
    """One int64 per row, equal exactly when the rows are, below 2^62 / `room` (mixed radix, or
    dense ranks when that would be too wide)."""
    if math.prod(sizes) * room < (1 << 62):
        key = np.zeros(len(columns[0]), dtype=np.int64)
        for col, size in zip(columns, sizes):
            key = key * size + col
        return key
    return np.unique(np.stack(columns, axis=1), axis=0, return_inverse=True)[1].reshape(-1)


def _undominated(points: np.ndarray, deadline: float | None) -> np.ndarray:
    """Mask of the rows that no undominated row among the `DOMINANCE_CHEAPEST` cheapest and the
    `DOMINANCE_RECENT` last before them in cost order is <= in every column (the last column is
    the cost; rows are distinct). Sound, as only dominated rows are dropped; a state is nearly
    always dominated by one a little cheaper, so this catches nearly all at a fraction of the pairs."""
    # Order by cost, then by the sum of the others: a row can only be dominated by an earlier one.
    order = np.lexsort((points[:, :-1].sum(axis=1), points[:, -1]))
    columns = np.ascontiguousarray(points[order].T)  # (d, n): one contiguous row per column
    d, n = columns.shape
    keep = np.ones(n, dtype=bool)
    kept = columns[:, :0]
    for start in range(0, n, DOMINANCE_BLOCK):
        _check(deadline)
        rows = columns[:, start : start + DOMINANCE_BLOCK]
        if kept.shape[1] > DOMINANCE_CHEAPEST + DOMINANCE_RECENT:
            kept = np.concatenate([kept[:, :DOMINANCE_CHEAPEST], kept[:, -DOMINANCE_RECENT:]], axis=1)
        below = kept[0][None, :] <= rows[0][:, None]
        inner = np.tri(rows.shape[1], k=-1, dtype=bool) & (rows[0][None, :] <= rows[0][:, None])
        for c in range(1, d):
            below &= kept[c][None, :] <= rows[c][:, None]
            inner &= rows[c][None, :] <= rows[c][:, None]
        hit = below.any(axis=1) | inner.any(axis=1)
        keep[start : start + rows.shape[1]] = ~hit
        kept = np.concatenate([kept, rows[:, ~hit]], axis=1)
    mask = np.zeros(n, dtype=bool)
    mask[order] = keep
    return mask


def backtrack_actions(
    model: Model,
    root_slot: int,
    layers: list[tuple[np.ndarray, np.ndarray]],
    depth: int,
    index: int,
    action: int,
) -> list[int]:
    """The schedule from slot `root_slot` to a closed state: its last `action`, taken from state
    `index` of layer `depth`, back through `layers` (per slot after the root: the parent index and
    action of each state kept), then (I, 0) to tau."""
    actions = [action]
    for parents, moves in reversed(layers[:depth]):
        actions.append(int(moves[index]))
        index = int(parents[index])
    actions.reverse()
    return actions + [model.encode_action("I", 0)] * (model.tau - root_slot + 1 - len(actions))


@dataclass
class _Search:
    """One forward pass from `root`; `width` None means no truncation (the exact search)."""

    model: Model
    root: State
    bound: LowerBound
    width: int | None
    best_cost: float  # states that cannot get below this are pruned
    deadline: float | None
    state_budget: int | None = None  # the exact search gives up past this many states expanded
    # called with (slot, cost + bound of the states kept, best_cost, their count) for each slot
    on_layer: Callable[[int, np.ndarray, float, int], None] | None = None

    def run(self) -> tuple[list[int] | None, float, bool, int]:
        """(actions or None if nothing beat best_cost, their cost, no state dropped by width, expanded)."""
        model, m = self.model, self.model.num_nodes
        weights = self.bound.weights
        tol = (
            0
            if self.bound.integral or math.isinf(self.best_cost)
            else FLOAT_RTOL * max(1.0, abs(self.best_cost))
        )
        cell = np.array([model.cell_index(self.root.cell)])
        aoi = np.array([self.root.aoi], dtype=np.int64)
        battery = np.array([self.root.battery], dtype=np.int64)
        cost = np.zeros(1, dtype=weights.dtype)
        layers = []  # per slot after the root: (parent index, action) of each kept state
        best = None  # (layer count, parent index, action) of the best closed state
        complete = True
        expanded = 0
        amax = model.aoi_max[None, :]
        nodes = np.arange(m)
        is_idle = np.arange(len(MOVES)) == IDLE
        outcome_sizes = [int(a) + 1 for a in model.aoi_max] + [int(e) + 1 for e in model.battery_max]
        for slot in range(self.root.slot, model.tau + 1):
            _check(self.deadline)
            expanded += len(cell)
            if self.state_budget is not None and expanded > self.state_budget:
                raise SolverTimeout(f"the exact search would expand more than {self.state_budget:,} states")
            quanta = model.transmit_quanta[cell]
            slot_cost = cost + aoi @ weights  # eq. (7): c(n) from A_m(n)
            # the M + 1 schedules of each state: w = 0 (nobody) or node w
            sched_aoi = np.repeat(np.minimum(aoi + 1, amax)[:, None, :], m + 1, axis=1)  # eq. (6)
            sched_battery = np.repeat(battery[:, None, :], m + 1, axis=1)
            sched_aoi[:, nodes + 1, nodes] = 1
            sched_battery[:, nodes + 1, nodes] -= quanta  # eq. (5)
            sched_ok = np.concatenate([np.ones((len(cell), 1), bool), battery >= quanta], axis=1)
            # moves off the grid that merely stay are dropped in favour of I
            nxt = model.next_cell[cell]
            move_ok = model.move_feasible[slot, cell] & ((nxt != cell[:, None]) | is_idle)
            parent, w, v = np.nonzero(sched_ok[:, :, None] & move_ok[:, None, :])
            child_cell = nxt[parent, v]
            arrived = child_cell == model.final_index
            if arrived.any():
                idx = np.flatnonzero(arrived)
                after = sched_aoi[parent[idx], w[idx]]
                total = slot_cost[parent[idx]]
                for j in range(m):  # the rest is deterministic: nothing is scheduled after arrival
                    total = total + weights[j] * model.aoi_run_total[j, after[:, j], model.tau - slot]
                k = int(np.argmin(total))
                if total[k] < self.best_cost:
                    self.best_cost = total[k]
                    best = (len(layers), int(parent[idx[k]]), int(v[idx[k]] * (m + 1) + w[idx[k]]))
            if slot == model.tau:
                break
            go = np.flatnonzero(~arrived)
            parent, w, v, child_cell = parent[go], w[go], v[go], child_cell[go]
            # merge identical states: parents are in cost order, so a stable sort puts the
            # cheapest copy first
            flat = sched_aoi.reshape(-1, m), sched_battery.reshape(-1, m)
            outcome = _row_keys(list(flat[0].T) + list(flat[1].T), outcome_sizes, model.num_cells)
            key = child_cell * (int(outcome.max()) + 1) + outcome[parent * (m + 1) + w]
            order = np.argsort(key, kind="stable")
            first = np.ones(len(order), dtype=bool)
            first[1:] = key[order[1:]] != key[order[:-1]]
            pick = order[first]
            parent, w, v, child_cell = parent[pick], w[pick], v[pick], child_cell[pick]
            child_aoi, child_battery = sched_aoi[parent, w], sched_battery[parent, w]
            child_cost = slot_cost[parent]
            # prune by bound: cost so far + lower bound on the cost to go must beat the best known
            score = child_cost + self.bound(slot + 1, child_cell, child_aoi, child_battery)
            pick = np.flatnonzero(score < self.best_cost + tol)
            if self.on_layer is not None:
                self.on_layer(slot + 1, score[pick], self.best_cost, len(pick))
            if self.width is None and len(pick) > EXACT_STATE_LIMIT:
                raise SolverTimeout(
                    f"the exact search would need more than {EXACT_STATE_LIMIT:,} "
                    f"states in slot {slot + 1}: the instance is too large for it"
                )
            if self.width is not None and len(pick) > 2 * self.width:
                pick = pick[np.argsort(score[pick], kind="stable")[: 2 * self.width]]
                complete = False
            pick = self._drop_dominated(pick, child_cell, child_aoi, child_battery, child_cost)
            if self.width is not None and len(pick) > self.width:
                pick = pick[np.argsort(score[pick], kind="stable")[: self.width]]
                complete = False
            # in the order of the cost through the next slot, which the next merge relies on
            pick = pick[np.argsort(child_cost[pick] + child_aoi[pick] @ weights, kind="stable")]
            layers.append((parent[pick], v[pick] * (m + 1) + w[pick]))
            cell, aoi, battery, cost = (
                child_cell[pick],
                child_aoi[pick],
                child_battery[pick],
                child_cost[pick],
            )
            if len(cell) == 0:
                break
        if best is None:
            return None, self.best_cost, complete, expanded
        return backtrack_actions(model, self.root.slot, layers, *best), self.best_cost, complete, expanded

    def _drop_dominated(self, pick, cell, aoi, battery, cost) -> np.ndarray:
        """`pick` without the states dominated by another of the same cell."""
        pick = pick[np.argsort(cell[pick], kind="stable")]
        cells = cell[pick]
        points = np.concatenate([aoi[pick], -battery[pick], cost[pick, None]], axis=1)
        if points.dtype.kind == "i" and np.abs(points).max(initial=0) < (1 << 31):
            points = points.astype(np.int32)  # halves the memory the comparisons stream through
        bounds = np.flatnonzero(np.diff(cells)) + 1
        keep = np.ones(len(pick), dtype=bool)
        for lo, hi in zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [len(pick)]])):
            if hi - lo > 1:
                keep[lo:hi] = _undominated(points[lo:hi], self.deadline)
        return pick[keep]


def _sum_aoi_from(model: Model, state: State, actions: list[int]) -> float:
    """G over slots state.slot..tau of `actions` played from `state` (checked), from integer AoI sums."""
    if state == model.initial_state():
        return model.sum_aoi(actions)
    states, _ = model.rollout(actions, state)
    totals = [0] * model.num_nodes
    for s in states[:-1]:
        for j, a in enumerate(s.aoi):
            totals[j] += a
    return sum(float(w) * t for w, t in zip(model.weights, totals))


def _trivial(model: Model, state: State, method: str, started: float) -> Solution | None:
    """The solution when nothing is left to decide (episode over, or arrived at L_f)."""
    if not (model.done(state) or model.arrived(state)):
        return None
    actions = [model.encode_action("I", 0)] * (model.tau - state.slot + 1)
    return Solution(
        _sum_aoi_from(model, state, actions), actions, method, True, time.perf_counter() - started, 0
    )


def _upper_units(upper_bound: float, unit: float, integral: bool) -> float:
    """A given bound on G in cost units, loosened just enough that a schedule with G = bound survives."""
    if integral:
        return math.floor(upper_bound / unit + 1e-9) + 1
    return upper_bound / unit * (1.0 + FLOAT_RTOL) + FLOAT_RTOL


def _two_beams(
    model: Model,
    state: State,
    bound: LowerBound,
    width: int,
    best: float,
    deadline: float | None,
    refine: bool,
    table_entries: int = RELAXED_TABLE_ENTRIES,
) -> tuple[list[int] | None, float, bool, int]:
    """Beam searches ranked by the rank bound alone, then (unless that one never dropped a state)
    with the dual bound too (tables of `table_entries` a slot), pruned by the first's G: neither
    ranking wins on every instance."""
    actions, best, complete, expanded = _Search(model, state, bound, width, best, deadline).run()
    if complete:
        return actions, best, True, expanded
    bound.add_dual(state, deadline, refine, table_entries=table_entries)
    better, best, _, more = _Search(model, state, bound, width, best, deadline).run()
    return (actions if better is None else better), best, False, expanded + more


def _solve(model: Model, state: State | None, method: str, time_limit_s: float | None, search) -> Solution:
    """The frame of both solvers: the trivial cases, the deadline, the timeout, G from the actions.

    `search(state, deadline)` returns (actions, optimal, states expanded)."""
    started = time.perf_counter()
    state = state or model.initial_state()
    trivial = _trivial(model, state, method, started)
    if trivial is not None:
        return trivial
    deadline = None if time_limit_s is None else started + time_limit_s
    try:
        actions, optimal, expanded = search(state, deadline)
    except _Expired:
        raise SolverTimeout(f"the {method} search ran past its time limit of {time_limit_s:g} s") from None
    return Solution(
        _sum_aoi_from(model, state, actions),
        actions,
        method,
        optimal,
        time.perf_counter() - started,
        expanded,
    )


def solve_beam(
    model: Model,
    state: State | None = None,
    *,
    width: int = DEFAULT_BEAM_WIDTH,
    time_limit_s: float | None = None,
    upper_bound: float | None = None,
) -> Solution:
    """Beam search: the best schedule found keeping `width` states per slot (optimal=True only when
    no state was ever dropped for width, which makes it the exact search). Raises SolverTimeout
    past `time_limit_s`; `upper_bound`: only schedules with G <= it are sought."""
    if width < 1:
        raise ValueError(f"the beam width must be at least 1, got {width}")

    def search(state: State, deadline: float | None) -> tuple[list[int], bool, int]:
        weights, unit, integral = cost_units(model)
        best = math.inf if upper_bound is None else _upper_units(upper_bound, unit, integral)
        actions, _, complete, expanded = _two_beams(
            model, state, LowerBound(model, weights), width, best, deadline, refine=False
        )
        if actions is None:
            raise ValueError(f"no schedule has G <= {upper_bound}")
        return actions, complete, expanded

    return _solve(model, state, "beam", time_limit_s, search)


def solve_exact(
    model: Model,
    state: State | None = None,
    *,
    time_limit_s: float | None = None,
    upper_bound: float | None = None,
    beam_width: int = DEFAULT_BEAM_WIDTH,
    state_budget: int | None = None,
    bound: LowerBound | None = None,
    table_entries: int = RELAXED_TABLE_ENTRIES,
) -> Solution:
    """The optimal schedule from `state` (default s(1)) by dynamic programming with dominance and
    bound pruning. Raises SolverTimeout past `time_limit_s`, when one slot would need more than
    EXACT_STATE_LIMIT states, or past `state_budget` states expanded by the exact pass (a limit
    that, unlike time, gives the same answer on every machine). `upper_bound`: a G known to be
    achievable (default: the beam searches' of `beam_width`). `bound`: a `LowerBound` from `state`
    whose dual tables are built already (with `upper_bound`: `auto` hands in its own, so the exact
    search spends its budget on states, not on tables: paper-4-tau30 proves 96 from 96.33 in 5,499
    states, and the tables took nearly all of its 31 s at load 6). `table_entries`: one slot's
    table of the dual bound that prunes (a larger AoI cap: a tighter bound, fewer states, tau x 3
    tables x 4 bytes each; EXACT_SEARCH_ENTRIES proves paper-4-tau50 and tau60)."""

    def search(state: State, deadline: float | None) -> tuple[list[int], bool, int]:
        actions, expanded = _exact(
            model, state, upper_bound, beam_width, deadline, state_budget, bound, table_entries
        )
        return actions, True, expanded

    return _solve(model, state, "exact", time_limit_s, search)


def solve_best_known(model: Model, exact_time_limit_s: float) -> Solution:
    """The exact optimum if it is proven within `exact_time_limit_s`, else the beam search's."""
    try:
        return solve_exact(model, time_limit_s=exact_time_limit_s)
    except SolverTimeout:
        return solve_beam(model)


def add_node_bound(model: Model, state: State, bound: LowerBound, deadline: float | None) -> None:
    """Add the per-node relaxation (`NodeBound`) to `bound` where the batteries bind (some e_max
    below the slots left: no node can send every slot) and its tables fit. Elsewhere it is weak and
    its tables cost more than it prunes (paper-4-tau30: 5,194 states instead of 5,499, 46 s instead
    of 31.5 s at load 6)."""
    if not NodeBound.fits(model) or model.battery_max.min() >= model.tau - state.slot + 1:
        return
    nodes = NodeBound(model, bound.weights)
    if nodes.kept_entries(state.slot) > NODE_BOUND_KEPT:
        return
    nodes.solve(state.slot, deadline, keep=True)
    bound.extra.append(nodes)


def _exact(
    model: Model,
    state: State,
    upper_bound: float | None,
    beam_width: int,
    deadline: float | None,
    state_budget: int | None = None,
    given_bound: LowerBound | None = None,
    table_entries: int = RELAXED_TABLE_ENTRIES,
) -> tuple[list[int], int]:
    """(optimal actions, states expanded) of `solve_exact`."""
    weights, unit, integral = cost_units(model)
    bound = LowerBound(model, weights) if given_bound is None or upper_bound is None else given_bound
    incumbent, expanded = None, 0
    if upper_bound is None:
        incumbent, best, complete, expanded = _two_beams(
            model, state, bound, beam_width, math.inf, deadline, refine=True, table_entries=table_entries
        )
        if complete:  # the width never bound: that search was exhaustive
            return incumbent, expanded
    else:
        if bound is not given_bound:
            bound.add_dual(state, deadline, refine=True, table_entries=table_entries)
        best = _upper_units(upper_bound, unit, integral)
    if bound is not given_bound:
        add_node_bound(model, state, bound, deadline)
    actions, _, _, more = _Search(model, state, bound, None, best, deadline, state_budget).run()
    if actions is None:  # nothing beat the beam searches' schedule: it was optimal
        actions = incumbent
    if actions is None:
        raise ValueError(f"no schedule has G <= {upper_bound}")
    return actions, expanded + more


def solve(model: Model, method: str = "exact", state: State | None = None, **options) -> Solution:
    """`solve_exact` or `solve_beam` by name."""
    solvers = {"exact": solve_exact, "beam": solve_beam}
    if method not in solvers:
        raise ValueError(f"unknown method {method!r}: use one of {', '.join(solvers)}")
    return solvers[method](model, state, **options)
