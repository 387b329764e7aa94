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
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from twin.model import IDLE, MOVES, Model, State

DEFAULT_BEAM_WIDTH = 3000
# Beyond this many states in one slot the exact search gives up (memory grows with it).
EXACT_STATE_LIMIT = 3_000_000
# Size of one slot's table of the relaxed problem (cells x capped AoI vectors): a few ms per slot.
RELAXED_TABLE_ENTRIES = 150_000
# The dual price mu (cost units per quantum): a golden-section search for one common price over
# 2^-12 .. 2^6 in this many evaluations; then node by node, factors 2^(1/2) down to 2^(1/16);
# then tables at these multiples of the prices too.
DUAL_SEARCH_LOG2 = (-12.0, 6.0)
DUAL_SEARCH_STEPS = 7
DUAL_NODE_STEP_LOG2 = 0.5
DUAL_NODE_STEP_MIN_LOG2 = 1.0 / 16
DUAL_SPREAD = (0.7, 1.4)
# Float tolerance for costs with irrational weights; stored float32 tables are kept below the truth
# by this much plus 2^-20 of their value (float32 rounds within 2^-24).
FLOAT_RTOL = 1e-9
TABLE_MARGIN = 1e-3
_NEVER = 1 << 40  # an offset beyond any horizon: the node cannot be updated again
# Dominance test: a state is tested against this many of its cell's cheapest undominated states,
# and this many of those just cheaper than it, in blocks of this many states.
DOMINANCE_CHEAPEST = 64
DOMINANCE_RECENT = 256
DOMINANCE_BLOCK = 128


class SolverTimeout(RuntimeError):
    """A search ran past its time limit, or the exact one outgrew its memory: no result is given."""


class _Expired(Exception):
    """The deadline passed (turned into a SolverTimeout naming the search and its limit)."""


@dataclass(frozen=True)
class Solution:
    """A schedule from `state.slot` to tau and its G over those slots (the whole episode's G from s(1))."""

    sum_aoi: float
    actions: list[int]  # one per slot, (I, 0) after arrival
    method: str  # "exact" or "beam"
    optimal: bool  # proved optimal
    seconds: float
    states_expanded: int


def cost_units(model: Model) -> tuple[tuple, float, bool]:
    """(per-node weights in cost units, G per cost unit, integral): integers when lambda_m are rationals."""
    fractions = [Fraction(w).limit_denominator(1_000_000) for w in model.weights]
    if all(math.isclose(float(f), w, rel_tol=1e-12) for f, w in zip(fractions, model.weights)):
        scale = math.lcm(*(f.denominator for f in fractions))
        ints = [int(f * scale) for f in fractions]
        common = math.gcd(*ints)
        ints = [i // common for i in ints]
        return tuple(ints), float(model.weights[0]) / ints[0], True
    return tuple(float(w) for w in model.weights), 1.0, False


class LowerBound:
    """An admissible lower bound on the cost to go sum_{k=n..tau} c(k) from states of slot n >= 2.

    The larger of two relaxations, both in cost units (`cost_units`):
    - rank: in each future slot at most one node is updated, so the nodes updated since slot n have
      distinct ages >= 1 (the heaviest take the smallest); a node cannot be updated before the UAV
      can reach a cell whose e_T its battery pays (and from which L_f is still reachable), and
      until then it ages by eq. (6).
    - dual (after `add_dual`): the problem without batteries, with AoI capped at K, charging each
      update mu * e_T; minus mu times the quanta left (Lagrangian relaxation of eq. 5). Solved
      backwards once into one table per slot; mu is chosen to maximise the bound at the start.
    """

    def __init__(self, model: Model, weights: tuple):
        self.model = model
        self.m = m = model.num_nodes
        self.tau = model.tau
        self.weights = np.asarray(weights)
        self.integral = self.weights.dtype.kind == "i"
        self.quanta = model.transmit_quanta
        self.run_total = model.aoi_run_total
        xs, ys = model.cell_x, model.cell_y
        self.cell_distance = np.abs(xs[:, None] - xs[None, :]) + np.abs(ys[:, None] - ys[None, :])
        # ranked[u, t]: sum over offsets 1..t of the least weighted sum of u distinct ages >= 1.
        smallest = np.sort(self.weights)
        aoi_floor = int(model.aoi_max.min())
        self.ranked = np.zeros((m + 1, self.tau + 1), dtype=self.weights.dtype)
        for u in range(1, m + 1):
            w_desc = smallest[:u][::-1]
            for t in range(1, self.tau + 1):
                ages = np.minimum(np.arange(1, u + 1), min(t + 1, aoi_floor))
                self.ranked[u, t] = self.ranked[u, t - 1] + (w_desc * ages).sum()
        self._reach_slot = None
        self._reach = None
        self.duals = []  # (mu, tables) of the dual relaxation

    # --- rank relaxation -------------------------------------------------------------------------
    def _earliest_update(self, slot: int) -> list[np.ndarray]:
        """Per node, [cell, battery] -> least offset of a slot in which an update could be sent."""
        if self._reach_slot == slot:
            return self._reach
        model = self.model
        remaining = self.tau - slot + 1
        dist = self.cell_distance
        usable = ((dist + model.distance_to_final[None, :] <= remaining) & (dist <= remaining - 2))
        usable[:, model.final_index] = False  # arrival ends data collection
        reach = []
        for j in range(self.m):
            order = np.argsort(self.quanta[:, j], kind="stable")
            d = np.where(usable[:, order], dist[:, order], _NEVER)
            best = np.minimum.accumulate(d, axis=1)
            levels = np.arange(int(model.battery_max[j]) + 1)
            idx = np.searchsorted(self.quanta[order, j], levels, side="right") - 1
            table = np.where(idx[None, :] >= 0, best[:, np.maximum(idx, 0)], _NEVER)
            reach.append(np.minimum(table, remaining - 1))
        self._reach_slot, self._reach = slot, reach
        return reach

    def rank(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray) -> np.ndarray:
        """The rank relaxation's bound for each state (rows of `aoi` and `battery`)."""
        remaining = self.tau - slot + 1
        reach = self._earliest_update(slot)
        delay = np.stack([reach[j][cell, battery[:, j]] for j in range(self.m)], axis=1)
        bound = np.zeros(len(cell), dtype=self.weights.dtype)
        for j in range(self.m):
            # eq. (6) ageing over offsets 0..delay, before the node can first be updated
            bound = bound + self.weights[j] * self.run_total[j, aoi[:, j], delay[:, j] + 1]
        delay = np.sort(delay, axis=1)
        ends = np.concatenate([delay[:, 1:], np.full((len(cell), 1), remaining - 1)], axis=1)
        for u in range(1, self.m + 1):
            start, end = delay[:, u - 1], ends[:, u - 1]
            span = end > start
            bound = bound + np.where(span, self.ranked[u, end] - self.ranked[u, start], 0)
        return bound

    # --- dual (Lagrangian) relaxation ------------------------------------------------------------
    def add_dual(self, root: State, deadline: float | None = None, refine: bool = False) -> None:
        """Build the dual tables for states after `root`, with mu maximising the bound at `root`:
        one price for all nodes; with `refine`, prices refined node by node, and more tables at
        prices around them (states deeper in the search may be bounded best by another)."""
        model = self.model
        cap = max(1, int(round((RELAXED_TABLE_ENTRIES / model.num_cells) ** (1.0 / self.m))))
        caps = np.minimum(model.aoi_max, cap)
        if int(np.prod(caps)) < 2:
            return
        relaxed = _RelaxedProblem(model, self.weights, caps)
        root_cell = np.array([model.cell_index(root.cell)])
        spare = np.asarray(root.battery, dtype=np.float64)

        def value(mu: np.ndarray) -> float:
            table = relaxed.solve(mu, root.slot, deadline, keep=False)[0]
            at_root = relaxed.lookup(table, root_cell, np.asarray(root.aoi)[None, :])
            return float(at_root[0]) - float(mu @ spare)

        # The dual function is concave in mu: golden-section search on log2 of a common price ...
        lo, hi = DUAL_SEARCH_LOG2
        ratio = (math.sqrt(5.0) - 1.0) / 2.0
        ones = np.ones(self.m)
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        fa, fb = value(2.0 ** a * ones), value(2.0 ** b * ones)
        for _ in range(DUAL_SEARCH_STEPS - 2):
            if fa >= fb:
                hi, b, fb = b, a, fa
                a = hi - ratio * (hi - lo)
                fa = value(2.0 ** a * ones)
            else:
                lo, a, fa = a, b, fb
                b = lo + ratio * (hi - lo)
                fb = value(2.0 ** b * ones)
        best, mu = max((fa, 2.0 ** a * ones), (fb, 2.0 ** b * ones), key=lambda f: f[0])
        # ... then multiplicative coordinate ascent, one node's price at a time.
        step = DUAL_NODE_STEP_LOG2 if refine and self.m > 1 else 0.0
        while step >= DUAL_NODE_STEP_MIN_LOG2:
            improved = False
            for j in range(self.m):
                for factor in (2.0 ** step, 2.0 ** -step):
                    trial = mu.copy()
                    trial[j] *= factor
                    f = value(trial)
                    if f > best + 1e-9:
                        best, mu, improved = f, trial, True
                        break
            if not improved:
                step /= 2
        self.relaxed, self.first_slot = relaxed, root.slot
        self.duals = [(mu * f, relaxed.solve(mu * f, root.slot, deadline, keep=True))
                      for f in ((1.0,) + DUAL_SPREAD if refine else (1.0,))]

    def dual_bound(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray
                   ) -> np.ndarray:
        """The dual relaxation's bound for each state, the best of its tables (float)."""
        relaxed = self.relaxed
        index = relaxed.index(cell, aoi)
        best = np.max([tables[slot - self.first_slot][index] - battery @ mu
                       for mu, tables in self.duals], axis=0)
        return best + relaxed.uncapped_excess(aoi)

    def __call__(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray
                 ) -> np.ndarray:
        """The bound for each state of slot `slot` (cell indices, AoI and battery rows)."""
        bound = self.rank(slot, cell, aoi, battery)
        if self.duals:
            dual = self.dual_bound(slot, cell, aoi, battery)
            dual = np.ceil(dual - 1e-6).astype(bound.dtype) if self.integral else dual
            bound = np.maximum(bound, dual)
        return bound


class _RelaxedProblem:
    """The twin without batteries, AoI capped at `caps` (eq. 6 commutes with the cap), e_T priced mu."""

    def __init__(self, model: Model, weights: np.ndarray, caps: np.ndarray):
        self.model = model
        self.weights = weights.astype(np.float64)
        self.caps = caps
        self.strides = np.array([int(np.prod(caps[j + 1:])) for j in range(len(caps))])
        size = int(np.prod(caps))
        ages = np.stack(np.unravel_index(np.arange(size), tuple(caps)), axis=1) + 1  # capped A_m
        self.slot_cost = ages @ self.weights
        self.ages = ages
        # next_index[w]: the capped AoI vector after scheduling w (0: nobody), eq. (6)
        self.next_index = []
        aged = np.minimum(ages + 1, caps[None, :])
        for w in range(len(caps) + 1):
            after = aged.copy()
            if w:
                after[:, w - 1] = 1
            self.next_index.append((after - 1) @ self.strides)
        self.allowed = model.transmit_quanta <= model.battery_max[None, :]

    def solve(self, mu: np.ndarray, first_slot: int, deadline: float | None, keep: bool
              ) -> list[np.ndarray]:
        """Tables V_n[cell, capped AoI index] for n = first_slot..tau (only n = first_slot unless
        `keep`), float32 kept below the truth."""
        model = self.model
        cells = model.num_cells
        value = np.full((cells + 1, len(self.slot_cost)), np.inf)  # row `cells`: out of reach
        value[model.final_index] = 0.0
        tail = np.zeros(len(self.slot_cost))
        price = np.where(self.allowed, mu[None, :] * model.transmit_quanta, np.inf)
        tables = []
        for slot in range(model.tau, first_slot - 1, -1):
            _check(deadline)
            neighbours = np.where(model.move_feasible[slot], model.next_cell, cells)
            nearest = value[neighbours[:, 0]]
            for v in range(1, len(MOVES)):
                np.minimum(nearest, value[neighbours[:, v]], out=nearest)
            best = np.take(nearest, self.next_index[0], axis=1)
            for w in range(1, len(self.caps) + 1):
                sent = np.take(nearest, self.next_index[w], axis=1)
                sent += price[:, w - 1, None]
                np.minimum(best, sent, out=best)
            best += self.slot_cost[None, :]
            value[:cells] = best
            tail += np.minimum(self.ages + (model.tau - slot), self.caps[None, :]) @ self.weights
            if slot >= 2:
                value[model.final_index] = tail
            if keep or slot == first_slot:
                # values are >= 0, so this is below by the margin and 2^-20 of the value
                tables.append((value[:cells] * (1.0 - 2.0 ** -20) - TABLE_MARGIN).astype(np.float32))
        return tables[::-1]

    def index(self, cell: np.ndarray, aoi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where states sit in the tables."""
        return cell, (np.minimum(aoi, self.caps[None, :]) - 1) @ self.strides

    def lookup(self, table: np.ndarray, cell: np.ndarray, aoi: np.ndarray) -> np.ndarray:
        return table[self.index(cell, aoi)].astype(np.float64)

    def uncapped_excess(self, aoi: np.ndarray) -> np.ndarray:
        """This slot's cost above the capped one: exact, since c(n) uses A_m(n) as it is."""
        return (aoi - np.minimum(aoi, self.caps[None, :])) @ self.weights


def _check(deadline: float | None) -> None:
    if deadline is not None and time.perf_counter() > deadline:
        raise _Expired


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
        rows = columns[:, start:start + DOMINANCE_BLOCK]
        if kept.shape[1] > DOMINANCE_CHEAPEST + DOMINANCE_RECENT:
            kept = np.concatenate([kept[:, :DOMINANCE_CHEAPEST], kept[:, -DOMINANCE_RECENT:]], axis=1)
        below = kept[0][None, :] <= rows[0][:, None]
        inner = np.tri(rows.shape[1], k=-1, dtype=bool) & (rows[0][None, :] <= rows[0][:, None])
        for c in range(1, d):
            below &= kept[c][None, :] <= rows[c][:, None]
            inner &= rows[c][None, :] <= rows[c][:, None]
        hit = below.any(axis=1) | inner.any(axis=1)
        keep[start:start + rows.shape[1]] = ~hit
        kept = np.concatenate([kept, rows[:, ~hit]], axis=1)
    mask = np.zeros(n, dtype=bool)
    mask[order] = keep
    return mask


@dataclass
class _Search:
    """One forward pass from `root`; `width` None means no truncation (the exact search)."""

    model: Model
    root: State
    bound: LowerBound
    width: int | None
    best_cost: float  # states that cannot get below this are pruned
    deadline: float | None

    def run(self) -> tuple[list[int] | None, float, bool, int]:
        """(actions or None if nothing beat best_cost, their cost, no state dropped by width, expanded)."""
        model, m = self.model, self.model.num_nodes
        weights = self.bound.weights
        tol = 0 if self.bound.integral or math.isinf(self.best_cost) else \
            FLOAT_RTOL * max(1.0, abs(self.best_cost))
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
            outcome = _row_keys(list(flat[0].T) + list(flat[1].T), outcome_sizes,
                                model.num_cells)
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
            if self.width is None and len(pick) > EXACT_STATE_LIMIT:
                raise SolverTimeout(f"the exact search would need more than {EXACT_STATE_LIMIT:,} "
                                    f"states in slot {slot + 1}: the instance is too large for it")
            if self.width is not None and len(pick) > 2 * self.width:
                pick = pick[np.argsort(score[pick], kind="stable")[:2 * self.width]]
                complete = False
            pick = self._drop_dominated(pick, child_cell, child_aoi, child_battery, child_cost)
            if self.width is not None and len(pick) > self.width:
                pick = pick[np.argsort(score[pick], kind="stable")[:self.width]]
                complete = False
            # in the order of the cost through the next slot, which the next merge relies on
            pick = pick[np.argsort(child_cost[pick] + child_aoi[pick] @ weights, kind="stable")]
            layers.append((parent[pick], v[pick] * (m + 1) + w[pick]))
            cell, aoi, battery, cost = (child_cell[pick], child_aoi[pick], child_battery[pick],
                                        child_cost[pick])
            if len(cell) == 0:
                break
        if best is None:
            return None, self.best_cost, complete, expanded
        return self._actions(layers, best), self.best_cost, complete, expanded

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

    def _actions(self, layers, best) -> list[int]:
        depth, index, action = best
        actions = [action]
        for parents, moves in reversed(layers[:depth]):
            actions.append(int(moves[index]))
            index = int(parents[index])
        actions.reverse()
        idle = self.model.encode_action("I", 0)
        return actions + [idle] * (self.model.tau - self.root.slot + 1 - len(actions))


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
    return Solution(_sum_aoi_from(model, state, actions), actions, method, True,
                    time.perf_counter() - started, 0)


def _upper_units(upper_bound: float, unit: float, integral: bool) -> float:
    """A given bound on G in cost units, loosened just enough that a schedule with G = bound survives."""
    if integral:
        return math.floor(upper_bound / unit + 1e-9) + 1
    return upper_bound / unit * (1.0 + FLOAT_RTOL) + FLOAT_RTOL


def _two_beams(model: Model, state: State, bound: LowerBound, width: int, best: float,
               deadline: float | None, refine: bool) -> tuple[list[int] | None, float, bool, int]:
    """Beam searches ranked by the rank bound alone, then (unless that one never dropped a state)
    with the dual bound too, pruned by the first's G: neither ranking wins on every instance."""
    actions, best, complete, expanded = _Search(model, state, bound, width, best, deadline).run()
    if complete:
        return actions, best, True, expanded
    bound.add_dual(state, deadline, refine)
    better, best, _, more = _Search(model, state, bound, width, best, deadline).run()
    return (actions if better is None else better), best, False, expanded + more


def _solve(model: Model, state: State | None, method: str, time_limit_s: float | None,
           search) -> Solution:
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
        raise SolverTimeout(f"the {method} search ran past its time limit of {time_limit_s:g} s") \
            from None
    return Solution(_sum_aoi_from(model, state, actions), actions, method, optimal,
                    time.perf_counter() - started, expanded)


def solve_beam(model: Model, state: State | None = None, *, width: int = DEFAULT_BEAM_WIDTH,
               time_limit_s: float | None = None, upper_bound: float | None = None) -> Solution:
    """Beam search: the best schedule found keeping `width` states per slot (optimal=True only when
    no state was ever dropped for width, which makes it the exact search). Raises SolverTimeout
    past `time_limit_s`; `upper_bound`: only schedules with G <= it are sought."""
    if width < 1:
        raise ValueError(f"the beam width must be at least 1, got {width}")

    def search(state: State, deadline: float | None) -> tuple[list[int], bool, int]:
        weights, unit, integral = cost_units(model)
        best = math.inf if upper_bound is None else _upper_units(upper_bound, unit, integral)
        actions, _, complete, expanded = _two_beams(model, state, LowerBound(model, weights),
                                                    width, best, deadline, refine=False)
        if actions is None:
            raise ValueError(f"no schedule has G <= {upper_bound}")
        return actions, complete, expanded

    return _solve(model, state, "beam", time_limit_s, search)


def solve_exact(model: Model, state: State | None = None, *, time_limit_s: float | None = None,
                upper_bound: float | None = None, beam_width: int = DEFAULT_BEAM_WIDTH) -> Solution:
    """The optimal schedule from `state` (default s(1)) by dynamic programming with dominance and
    bound pruning. Raises SolverTimeout past `time_limit_s`, or when one slot would need more than
    EXACT_STATE_LIMIT states. `upper_bound`: a G known to be achievable (default: the beam
    searches' of `beam_width`)."""
    def search(state: State, deadline: float | None) -> tuple[list[int], bool, int]:
        actions, expanded = _exact(model, state, upper_bound, beam_width, deadline)
        return actions, True, expanded

    return _solve(model, state, "exact", time_limit_s, search)


def solve_best_known(model: Model, exact_time_limit_s: float) -> Solution:
    """The exact optimum if it is proven within `exact_time_limit_s`, else the beam search's."""
    try:
        return solve_exact(model, time_limit_s=exact_time_limit_s)
    except SolverTimeout:
        return solve_beam(model)


def _exact(model: Model, state: State, upper_bound: float | None, beam_width: int,
           deadline: float | None) -> tuple[list[int], int]:
    """(optimal actions, states expanded) of `solve_exact`."""
    weights, unit, integral = cost_units(model)
    bound = LowerBound(model, weights)
    incumbent, expanded = None, 0
    if upper_bound is None:
        incumbent, best, complete, expanded = _two_beams(model, state, bound, beam_width, math.inf,
                                                         deadline, refine=True)
        if complete:  # the width never bound: that search was exhaustive
            return incumbent, expanded
    else:
        bound.add_dual(state, deadline, refine=True)
        best = _upper_units(upper_bound, unit, integral)
    actions, _, _, more = _Search(model, state, bound, None, best, deadline).run()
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
