"""Admissible lower bounds on the cost to go, used to prune and rank the searches (`LowerBound`)."""

from __future__ import annotations

import math
import time
from fractions import Fraction

import numpy as np

from twin.model import MOVES, Model, State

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
# The prices' cutting-plane ascent (`add_dual(bundle_steps=...)`): each table's route gives a
# supergradient of the dual (quanta used - quanta left); the next prices maximise the cuts' model on
# a grid of this many points per node over prices x (1 +- delta), delta halved when a step does not
# improve, from BUNDLE_FIRST_DELTA down to BUNDLE_MIN_DELTA. Only up to BUNDLE_MAX_NODES prices
# (the grid has BUNDLE_GRID^M points).
BUNDLE_GRID = 25
BUNDLE_FIRST_DELTA = 0.5
BUNDLE_MIN_DELTA = 1.0 / 512
BUNDLE_MAX_NODES = 3
# Float tolerance for costs with irrational weights; stored float32 tables are kept below the truth
# by this much plus 2^-20 of their value (float32 rounds within 2^-24).
FLOAT_RTOL = 1e-9
TABLE_MARGIN = 1e-3
_NEVER = 1 << 40  # an offset beyond any horizon: the node cannot be updated again


class _OutOfEvaluations(Exception):
    """`add_dual` solved as many tables as it was given: the best price so far stands."""


class _Expired(Exception):
    """The deadline passed (turned into a SolverTimeout naming the search and its limit)."""


def _check(deadline: float | None) -> None:
    if deadline is not None and time.perf_counter() > deadline:
        raise _Expired


def best_next(model: Model, value: np.ndarray, slot: int) -> np.ndarray:
    """Per cell, the least of `value` over the cells its feasible moves of `slot` reach (`value`'s
    row `num_cells` is the sentinel an infeasible move points to)."""
    neighbours = np.where(model.move_feasible[slot], model.next_cell, model.num_cells)
    nearest = value[neighbours[:, 0]]
    for v in range(1, len(MOVES)):
        np.minimum(nearest, value[neighbours[:, v]], out=nearest)
    return nearest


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
        self.root_prices: np.ndarray | None = None
        self.extra: list = []  # more admissible bounds: callables like __call__ (cost units)

    # --- rank relaxation -------------------------------------------------------------------------
    def _earliest_update(self, slot: int) -> list[np.ndarray]:
        """Per node, [cell, battery] -> least offset of a slot in which an update could be sent."""
        if self._reach_slot == slot:
            return self._reach
        model = self.model
        remaining = self.tau - slot + 1
        dist = self.cell_distance
        usable = (dist + model.distance_to_final[None, :] <= remaining) & (dist <= remaining - 2)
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
        return self._rank_of_delays(remaining, aoi, delay)

    def rank_of_rows(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray) -> np.ndarray:
        """`rank` from these states' own cells alone, without the tables over every cell and battery
        level that `rank` builds once per slot: the cheaper for a few states a slot on a large grid
        (a 16-state beam on 20 x 20, tau 150: the tables took 12 ms a slot)."""
        remaining = self.tau - slot + 1
        dist = self.cell_distance[cell]  # (K, cells)
        usable = (dist + self.model.distance_to_final[None, :] <= remaining) & (dist <= remaining - 2)
        usable[:, self.model.final_index] = False  # arrival ends data collection
        payable = self.quanta[None, :, :] <= battery[:, None, :]  # (K, cells, M)
        nearest = np.where(usable[:, :, None] & payable, dist[:, :, None], _NEVER).min(axis=1)
        return self._rank_of_delays(remaining, aoi, np.minimum(nearest, remaining - 1))

    def _rank_of_delays(self, remaining: int, aoi: np.ndarray, delay: np.ndarray) -> np.ndarray:
        """The rank bound from each state's AoIs and the slots until each node can first be updated."""
        bound = np.zeros(len(aoi), dtype=self.weights.dtype)
        for j in range(self.m):
            # eq. (6) ageing over offsets 0..delay, before the node can first be updated
            bound = bound + self.weights[j] * self.run_total[j, aoi[:, j], delay[:, j] + 1]
        delay = np.sort(delay, axis=1)
        ends = np.concatenate([delay[:, 1:], np.full((len(aoi), 1), remaining - 1)], axis=1)
        for u in range(1, self.m + 1):
            start, end = delay[:, u - 1], ends[:, u - 1]
            span = end > start
            bound = bound + np.where(span, self.ranked[u, end] - self.ranked[u, start], 0)
        return bound

    # --- dual (Lagrangian) relaxation ------------------------------------------------------------
    def add_dual(
        self,
        root: State,
        deadline: float | None = None,
        refine: bool = False,
        table_entries: int = RELAXED_TABLE_ENTRIES,
        keep: bool = True,
        evaluations: int | None = None,
        first_step_log2: float = DUAL_NODE_STEP_LOG2,
        bundle_steps: int = 0,
    ) -> float:
        """Build the dual tables for states after `root`, with mu maximising the bound at `root`:
        one price for all nodes; with `refine`, prices refined node by node, and more tables at
        prices around them (states deeper in the search may be bounded best by another).
        Returns the dual bound at `root` itself (cost units, -inf if the cap leaves nothing to
        relax); `keep` False builds no tables (only that value), `table_entries` sizes the cap.
        `evaluations` caps the tables the node-by-node climb solves (every price gives a valid
        bound, so stopping early only loses tightness), from factors 2^`first_step_log2`.
        `bundle_steps` > 0 (with `refine`, up to BUNDLE_MAX_NODES nodes) replaces the climb by as
        many steps of the cutting-plane ascent (`_bundle`): each keeps one slot's tables at a time
        for its route, memory tau x `table_entries` float32."""
        model = self.model
        cap = max(1, int(round((table_entries / model.num_cells) ** (1.0 / self.m))))
        caps = np.minimum(model.aoi_max, cap)
        if int(np.prod(caps)) < 2:
            return -math.inf
        relaxed = _RelaxedProblem(model, self.weights, caps)
        root_cell = np.array([model.cell_index(root.cell)])
        spare = np.asarray(root.battery, dtype=np.float64)

        solved = [0]  # tables solved in the climb

        def value(mu: np.ndarray, climbing: bool = True) -> float:
            if climbing and evaluations is not None and solved[0] >= evaluations:
                raise _OutOfEvaluations
            solved[0] += climbing
            table = relaxed.solve(mu, root.slot, deadline, keep=False)[0]
            at_root = relaxed.lookup(table, root_cell, np.asarray(root.aoi)[None, :])
            return float(at_root[0]) - float(mu @ spare)

        best, mu = self._common_price(lambda mu: value(mu, climbing=False))
        step = first_step_log2 if refine and self.m > 1 else 0.0
        if refine and bundle_steps > 0 and 1 < self.m <= BUNDLE_MAX_NODES:
            root_aoi = np.asarray(root.aoi)[None, :]

            def value_and_slope(mu: np.ndarray) -> tuple[float, np.ndarray]:
                tables = relaxed.solve(mu, root.slot, deadline, keep=True)
                at = float(relaxed.lookup(tables[0], root_cell, root_aoi)[0]) - float(mu @ spare)
                return at, relaxed.route_quanta(mu, tables, root) - spare

            best, mu = _bundle(value_and_slope, best, mu, bundle_steps)
            step = 0.0
        # then multiplicative coordinate ascent, one node's price at a time
        try:
            while step >= DUAL_NODE_STEP_MIN_LOG2:
                improved = False
                for j in range(self.m):
                    for factor in (2.0**step, 2.0**-step):
                        trial = mu.copy()
                        trial[j] *= factor
                        f = value(trial)
                        if f > best + 1e-9:
                            best, mu, improved = f, trial, True
                            break
                if not improved:
                    step /= 2
        except _OutOfEvaluations:
            pass
        # the root's own cost above the cap is exact (uncapped_excess), as in dual_bound
        at_root = best + float(relaxed.uncapped_excess(np.asarray(root.aoi)[None, :])[0])
        self.root_prices = mu  # the prices of the bound at the root (for `battery_dual`)
        if not keep:
            return at_root
        self.relaxed, self.first_slot = relaxed, root.slot
        self.duals = [
            (mu * f, relaxed.solve(mu * f, root.slot, deadline, keep=True))
            for f in ((1.0,) + DUAL_SPREAD if refine else (1.0,))
        ]
        return at_root

    def battery_dual(
        self, root: State, node: int, mu: np.ndarray, table_entries: int, deadline: float | None = None
    ) -> float:
        """The dual bound at `root` (cost units) with node `node`'s battery kept exact in the DP
        (eq. 5: it pays e_T only while it has the quanta) and the other batteries priced `mu`,
        AoI capped so that a slot's table (cells x capped AoI x battery levels) has at most
        `table_entries` entries (-inf if the cap would be below 2). `mu[node]` may stay above 0:
        the exact battery never lets that node's term exceed its quanta left, so it only lowers
        the bound, never makes it invalid."""
        model = self.model
        levels = int(root.battery[node]) + 1
        cap = int((table_entries / (model.num_cells * levels)) ** (1.0 / self.m))
        if cap < 2:
            return -math.inf
        relaxed = _RelaxedProblem(model, self.weights, np.minimum(model.aoi_max, cap))
        return relaxed.battery_root_value(mu, node, root, deadline)

    def _common_price(self, value) -> tuple[float, np.ndarray]:
        """(the dual at, the price) of the best common price: the dual function is concave in mu,
        so a golden-section search on log2 mu."""
        lo, hi = DUAL_SEARCH_LOG2
        ratio = (math.sqrt(5.0) - 1.0) / 2.0
        ones = np.ones(self.m)
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        fa, fb = value(2.0**a * ones), value(2.0**b * ones)
        for _ in range(DUAL_SEARCH_STEPS - 2):
            if fa >= fb:
                hi, b, fb = b, a, fa
                a = hi - ratio * (hi - lo)
                fa = value(2.0**a * ones)
            else:
                lo, a, fa = a, b, fb
                b = lo + ratio * (hi - lo)
                fb = value(2.0**b * ones)
        return max((fa, 2.0**a * ones), (fb, 2.0**b * ones), key=lambda f: f[0])

    def dual_bound(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray) -> np.ndarray:
        """The dual relaxation's bound for each state, the best of its tables (float)."""
        relaxed = self.relaxed
        index = relaxed.index(cell, aoi)
        best = np.max(
            [tables[slot - self.first_slot][index] - battery @ mu for mu, tables in self.duals], axis=0
        )
        return best + relaxed.uncapped_excess(aoi)

    def __call__(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray) -> np.ndarray:
        """The bound for each state of slot `slot` (cell indices, AoI and battery rows)."""
        bound = self.rank(slot, cell, aoi, battery)
        if self.duals:
            dual = self.dual_bound(slot, cell, aoi, battery)
            dual = np.ceil(dual - 1e-6).astype(bound.dtype) if self.integral else dual
            bound = np.maximum(bound, dual)
        for extra in self.extra:
            bound = np.maximum(bound, extra(slot, cell, aoi, battery))
        return bound


def _bundle(value_and_slope, best: float, mu: np.ndarray, steps: int) -> tuple[float, np.ndarray]:
    """(the best dual value, its prices) of `steps` of a cutting-plane ascent from `mu` (dual value
    `best`): the dual is concave in the prices and each table gives a supergradient g (quanta used
    on its route - quanta left), so f(mu') <= f(mu_k) + g_k . (mu' - mu_k) for every k; the next
    prices maximise the least of these cuts over a grid in the box `mu` x (1 +- delta) (prices
    >= 0, so every evaluated price is a valid bound), delta halving after a step that does not
    improve. Stops early when delta falls below BUNDLE_MIN_DELTA."""
    value, slope = value_and_slope(mu)
    if value > best:
        best = value
    cuts = [(mu.copy(), value, slope)]
    delta = BUNDLE_FIRST_DELTA
    for _ in range(steps - 1):
        if delta < BUNDLE_MIN_DELTA:
            break
        axes = [np.linspace(max(c * (1 - delta), 0.0), c * (1 + delta), BUNDLE_GRID) for c in mu]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(mu))
        model = np.full(len(grid), np.inf)
        for at, f, g in cuts:
            np.minimum(model, f + (grid - at) @ g, out=model)
        trial = grid[int(np.argmax(model))]
        value, slope = value_and_slope(trial)
        cuts.append((trial.copy(), value, slope))
        if value > best + 1e-9:
            best, mu = value, trial.copy()
        else:
            delta /= 2
    return best, mu


class _RelaxedProblem:
    """The twin without batteries, AoI capped at `caps` (eq. 6 commutes with the cap), e_T priced mu."""

    def __init__(self, model: Model, weights: np.ndarray, caps: np.ndarray):
        self.model = model
        self.weights = weights.astype(np.float64)
        self.caps = caps
        self.strides = np.array([int(np.prod(caps[j + 1 :])) for j in range(len(caps))])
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

    def solve(self, mu: np.ndarray, first_slot: int, deadline: float | None, keep: bool) -> list[np.ndarray]:
        """Tables V_n[cell, capped AoI index] for n = first_slot..tau (only n = first_slot unless
        `keep`), float32 kept below the truth.

        Computed in float32 (half the memory traffic of float64: about 1.5 times faster): every
        term is >= 0 (ages, mu >= 0 times quanta, tails), and a slot rounds at most four times
        (the price, adding it, the slot's cost, adding it), each by a factor >= 1 - 2^-24; so
        after k slots a computed value is >= the true one times 1 - (4k + 1) 2^-24 (the tail
        rounds once), and the stored table is shrunk by (4k + 8) 2^-24 and TABLE_MARGIN."""
        model = self.model
        cells = model.num_cells
        value = np.full((cells + 1, len(self.slot_cost)), np.inf, dtype=np.float32)  # row `cells`: none
        value[model.final_index] = 0.0
        tail = np.zeros(len(self.slot_cost))
        price = np.where(self.allowed, mu[None, :] * model.transmit_quanta, np.inf).astype(np.float32)
        slot_cost = self.slot_cost.astype(np.float32)
        tables = []
        for slot in range(model.tau, first_slot - 1, -1):
            _check(deadline)
            nearest = best_next(model, value, slot)
            best = np.take(nearest, self.next_index[0], axis=1)
            for w in range(1, len(self.caps) + 1):
                sent = np.take(nearest, self.next_index[w], axis=1)
                sent += price[:, w - 1, None]
                np.minimum(best, sent, out=best)
            best += slot_cost[None, :]
            value[:cells] = best
            tail += np.minimum(self.ages + (model.tau - slot), self.caps[None, :]) @ self.weights
            if slot >= 2:
                value[model.final_index] = tail
            if keep or slot == first_slot:
                slots = model.tau - slot + 1
                shrink = 1.0 - (4 * slots + 8) * 2.0**-24
                tables.append((value[:cells].astype(np.float64) * shrink - TABLE_MARGIN).astype(np.float32))
        return tables[::-1]

    def battery_root_value(self, mu: np.ndarray, node: int, root: State, deadline: float | None) -> float:
        """`solve`'s value at `root` with node `node`'s battery a third index of the tables
        (levels 0..its quanta at `root`), less mu times the quanta left, plus the root's cost
        above the cap; float32 kept below the truth as in `solve`."""
        model = self.model
        cells, ages, levels = model.num_cells, len(self.slot_cost), int(root.battery[node]) + 1
        value = np.full((cells + 1, ages, levels), np.inf, dtype=np.float32)
        value[model.final_index] = 0.0
        tail = np.zeros(ages)
        price = np.where(self.allowed, mu[None, :] * model.transmit_quanta, np.inf).astype(np.float32)
        slot_cost = self.slot_cost.astype(np.float32)[None, :, None]
        quanta = model.transmit_quanta[:, node]
        # cells by the quanta an update of `node` takes there (eq. 3): battery b goes to b - e_T
        groups = [
            (int(q), np.flatnonzero(quanta == q))
            for q in np.unique(quanta[self.allowed[:, node]])
            if q < levels
        ]
        for slot in range(model.tau, root.slot - 1, -1):
            _check(deadline)
            nearest = best_next(model, value, slot)
            best = np.take(nearest, self.next_index[0], axis=1)
            for w in range(1, len(self.caps) + 1):
                sent = np.take(nearest, self.next_index[w], axis=1)
                sent += price[:, w - 1, None, None]
                if w - 1 != node:
                    np.minimum(best, sent, out=best)
                    continue
                for q, at in groups:  # only with e_T quanta left, to b - e_T
                    paid = np.minimum(best[at, :, q:], sent[at, :, : levels - q])
                    best[at, :, q:] = paid
            best += slot_cost
            value[:cells] = best
            tail += np.minimum(self.ages + (model.tau - slot), self.caps[None, :]) @ self.weights
            if slot >= 2:
                value[model.final_index] = tail[:, None]
        slots = model.tau - root.slot + 1
        shrink = 1.0 - (4 * slots + 8) * 2.0**-24
        cell, age = self.index(np.array([model.cell_index(root.cell)]), np.asarray(root.aoi)[None, :])
        at_root = float(value[cell[0], age[0], levels - 1]) * shrink - TABLE_MARGIN
        spare = np.asarray(root.battery, dtype=np.float64)
        return at_root - float(mu @ spare) + float(self.uncapped_excess(np.asarray(root.aoi)[None, :])[0])

    def route(
        self, mu: np.ndarray, tables: list[np.ndarray], root: State
    ) -> tuple[list[tuple[int, int, int]], bool]:
        """The route the tables of `solve(mu, root.slot, keep=True)` choose from `root`: per slot
        (cell, move index v, update w) of least price + next value, up to arrival at L_f; and
        whether it arrived before tau (then nobody is updated for the rest)."""
        model = self.model
        quanta = model.transmit_quanta
        cell = model.cell_index(root.cell)
        age = int((np.minimum(np.asarray(root.aoi), self.caps) - 1) @ self.strides)
        steps: list[tuple[int, int, int]] = []
        for slot in range(root.slot, model.tau + 1):
            if slot >= 2 and cell == model.final_index:
                return steps, True
            after = tables[slot + 1 - root.slot] if slot < model.tau else None
            choice, least = None, math.inf
            for v in np.flatnonzero(model.move_feasible[slot, cell]):
                nxt = int(model.next_cell[cell, v])
                for w in range(len(self.caps) + 1):
                    if w and not self.allowed[cell, w - 1]:
                        continue
                    to = int(self.next_index[w][age])
                    if after is None:
                        f = 0.0 if nxt == model.final_index else math.inf
                    else:
                        f = float(after[nxt, to])
                    f += mu[w - 1] * quanta[cell, w - 1] if w else 0.0
                    if f < least:
                        choice, least = (nxt, to, int(v), w), f
            if choice is None:  # no move left (cannot happen: move_feasible keeps L_f reachable)
                break
            nxt, age, v, w = choice
            steps.append((cell, v, w))
            cell = nxt
        return steps, False

    def route_quanta(self, mu: np.ndarray, tables: list[np.ndarray], root: State) -> np.ndarray:
        """Per node, the quanta spent on the route the tables choose from `root` (`route`)."""
        quanta = self.model.transmit_quanta
        spent = np.zeros(len(self.caps))
        for cell, _, w in self.route(mu, tables, root)[0]:
            if w:
                spent[w - 1] += quanta[cell, w - 1]
        return spent

    def index(self, cell: np.ndarray, aoi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where states sit in the tables."""
        return cell, (np.minimum(aoi, self.caps[None, :]) - 1) @ self.strides

    def lookup(self, table: np.ndarray, cell: np.ndarray, aoi: np.ndarray) -> np.ndarray:
        return table[self.index(cell, aoi)].astype(np.float64)

    def uncapped_excess(self, aoi: np.ndarray) -> np.ndarray:
        """This slot's cost above the capped one: exact, since c(n) uses A_m(n) as it is."""
        return (aoi - np.minimum(aoi, self.caps[None, :])) @ self.weights
