"""`auto`: the best plan the searches find within a budget, and which candidate won and why.

Candidates, in this order, each only improving the best so far:
1. a fallback that is always feasible (straight to L_f, each slot the stalest node its battery
   pays): `auto` never fails on a valid scenario;
2. plans handed in (`seeds`, e.g. the shipped DQN's, played by the policy layer above);
3. cyclic tours of the nodes, scheduled by the DP (`planner.search.tours`), shortest first;
4. the beam search, widths doubling while its share of the budget lasts (where the batteries bind,
   first ranked by the rank and per-node bounds, before the dual bound is built); then `solve_beam` itself
   (width 3000, both rankings, unpruned) where its time, predicted from those passes, fits what is
   left: there `auto` is never worse than `planner solve --method beam`;
5. the exact search, pruned by the best G so far and ranked by the bound built above: where it
   ends in budget, the plan is optimal;
6. local search around the best plan (`planner.search.local`) for the rest of the budget (less
   EXACT_RETRY_SHARE where the exact search can end: up to 30 slots, or tiny batteries), and the
   exact search again, pruned by the better G, if a second or more is left.

The budget is wall time (`seconds`: flights, `planner solve`) or, for results that must not depend
on the machine (`seconds=None`: the sweep's `bound: auto`), fixed state counts and widths.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from planner.search.bounds import LowerBound, _Expired, cost_units
from planner.search.local import improve
from planner.search.rows import RowBound
from planner.search.solver import (
    DEFAULT_BEAM_WIDTH,
    Solution,
    SolverTimeout,
    _Search,
    _sum_aoi_from,
    _trivial,
    add_node_bound,
    solve_beam,
    solve_exact,
)
from planner.search.tours import tour_moves, tour_seeds
from twin.model import Model, State

DEFAULT_PLAN_SECONDS = 10.0
# Shares of a wall-time budget: beam passes, dual tables, tours, exact; local search has what is left.
BEAM_SHARE, DUAL_SHARE, TOURS_SHARE, EXACT_SHARE = 0.25, 0.55, 0.2, 0.15
NODE_SHARE = 0.2  # the per-node relaxation's tables, where the batteries bind
NODE_BEAM_SHARE = 0.45  # the beam ranked by it, before the dual (the better ranking there)
# Past EXACT_MAX_SLOTS, the exact search is tried only where every e_max is at most this: few
# updates, few states (paper-3-e1 and e2 are proven in 16-19 s at tau = 100; e8 is not in minutes)
EXACT_MAX_BATTERY = 4
# Beam widths: doubling from the first while the share lasts, up to the solver's default.
BEAM_WIDTH_START, BEAM_WIDTH_MAX = 50, 3200
# The exact search is tried only where its slot arrays stay small (states x children x 2M ints)
# and it can end in seconds or a million states (it proves tau = 40 in about 40 s; at tau = 100 it
# passes 3M states in one slot after a minute).
EXACT_MAX_NODES = 4
EXACT_MAX_SLOTS = 40
EXACT_RETRY_MIN_S = 1.0  # budget left after the local search worth a second exact search
# Where the exact search is tried, the local search leaves it this share of the budget for the second
# try, pruned by the local search's better G (paper-4-tau30: the local search's 96.33 became 96 only
# at load 0.9 before; the proof from 96.33 takes 5,499 states).
EXACT_RETRY_SHARE = 0.3
# ... only up to this many slots (or tiny batteries): at tau = 40 the proof takes 4.6M states, far
# beyond a 10 s budget, and the share is better spent on the local search
EXACT_RETRY_MAX_SLOTS = 30
SEED_LOCAL_SHARE = 0.4  # of the budget kept for the local search when a seed plan is handed in
# `solve_beam` runs only where its predicted time is at most this share of the budget left: the
# prediction scales auto's widest pass linearly in width, and its bound's dual costs are extra.
FULL_BEAM_SHARE_OF_LEFT = 0.5
# The deterministic budget (seconds=None): the widest beam, exact and local-search states.
FIXED_BEAM_WIDTH = 800
FIXED_EXACT_STATES = 1_000_000
FIXED_LOCAL_STATES = 500_000


@dataclass
class AutoSolution:
    """The winner as a `Solution` (method: the candidate's name) and every candidate's G."""

    solution: Solution
    candidates: dict[str, float] = field(default_factory=dict)
    reason: str = ""

    @property
    def sum_aoi(self) -> float:
        return self.solution.sum_aoi

    @property
    def actions(self) -> list[int]:
        return self.solution.actions


class _RankOnly:
    """A bound without its dual relaxation (the rank bound and the `extra` ones, e.g. the per-node
    bound), for the beam passes ranked by it."""

    def __init__(self, bound: LowerBound):
        self.weights, self.integral, self._bound = bound.weights, bound.integral, bound

    def __call__(self, slot: int, cell: np.ndarray, aoi: np.ndarray, battery: np.ndarray) -> np.ndarray:
        value = self._bound.rank(slot, cell, aoi, battery)
        for extra in self._bound.extra:
            value = np.maximum(value, extra(slot, cell, aoi, battery))
        return value


def fallback_plan(model: Model, state: State) -> list[int]:
    """Always feasible: straight for L_f, each slot the stalest node (weighted) its battery pays."""
    moves = tour_moves(model, state, [model.scenario.final])
    actions, s = [], state
    for move in moves:
        mask = model.schedule_mask(s)
        stale = [model.weights[j] * s.aoi[j] if mask[j + 1] else -1.0 for j in range(model.num_nodes)]
        node = int(np.argmax(stale)) + 1 if max(stale) > 0 else 0
        action = model.encode_action(int(move), node)
        actions.append(action)
        s, _ = model.step(s, action)
    return actions + [model.encode_action("I", 0)] * (model.tau - state.slot + 1 - len(actions))


def solve_auto(
    model: Model,
    state: State | None = None,
    *,
    seconds: float | None = DEFAULT_PLAN_SECONDS,
    seeds: dict[str, list[int]] | None = None,
    progress: Callable[[str], None] | None = None,
) -> AutoSolution:
    """The best plan from `state` (default s(1)) within the budget (see the module docstring)."""
    started = time.perf_counter()
    state = state or model.initial_state()
    say = progress or (lambda line: None)
    trivial = _trivial(model, state, "auto", started)
    if trivial is not None:
        return AutoSolution(trivial, {"trivial": trivial.sum_aoi}, "nothing is left to decide")
    deadline = None if seconds is None else started + seconds

    # with a seed handed in (the shipped DQN's plan), the local search keeps a share of the budget to
    # polish it: under load the tours, dual and beam shares otherwise leave it nothing
    # (paper-4-tau90 at load 4: the DQN's 583 unchanged)
    reserve_s = 0.0 if seconds is None or not seeds else SEED_LOCAL_SHARE * seconds

    def until(share: float) -> float | None:
        if deadline is None:
            return None
        return min(deadline - reserve_s, time.perf_counter() + share * seconds)

    candidates: dict[str, float] = {}
    best_actions, best_g, best_name = fallback_plan(model, state), math.inf, "fallback"
    best_g = _sum_aoi_from(model, state, best_actions)
    candidates["fallback"] = best_g

    def offer(name: str, actions: list[int] | None) -> None:
        nonlocal best_actions, best_g, best_name
        if actions is None:
            return
        g = _sum_aoi_from(model, state, actions)  # checked: every candidate is replayed in the twin
        candidates[name] = min(g, candidates.get(name, math.inf))
        if g < best_g - 1e-9 * max(1.0, abs(best_g)):
            best_actions, best_g, best_name = actions, g, name
            say(f"   {name}: G = {g:.6g}  ({time.perf_counter() - started:.1f} s)")

    for name, actions in (seeds or {}).items():
        offer(name, actions)

    weights, unit, integral = cost_units(model)
    bound = RowBound(model, weights)
    # 3. tours (first: on large fields they are the best seed, and cheap)
    try:
        for seed in tour_seeds(model, state, deadline=until(TOURS_SHARE), bound=bound)[:1]:
            offer("tours", seed.actions)
    except _Expired:
        pass
    # the per-node relaxation where the batteries bind (some e_max below the slots left): tight and
    # cheap there (paper-3-e8: 0.2 s of CPU, against 2.1 s for the dual), so the beam first ranks by
    # it with the rank bound, before the dual is built: at width 4000 it reaches 1080.67 on paper-3-e8
    # (today's beam 1082.33), 1286.33 on e4 and 974.33 on e16, 1.4-1.8 s of CPU each
    try:
        add_node_bound(model, state, bound, until(NODE_SHARE))
    except _Expired:
        say("   per-node bound: out of its share of the budget")

    def beams(rankings: list, share: float) -> tuple[int | None, float, bool]:
        """Beam passes of doubling width while `share` of the budget lasts (a pass cut by the deadline
        is dropped, the last whole one kept), each pruned by the best G so far: (widest whole pass,
        its seconds, whether a pass proved the best G optimal)."""
        beam_deadline = until(share)
        width, widest, widest_s = BEAM_WIDTH_START, None, math.inf
        while width <= (FIXED_BEAM_WIDTH if seconds is None else BEAM_WIDTH_MAX):
            pass_started = time.perf_counter()
            try:
                for ranking in rankings:
                    # pruned by the best G: an exhaustive pass that finds nothing better proves it optimal
                    target = round(best_g / unit) if integral else best_g / unit
                    found, _, complete, _ = _Search(model, state, ranking, width, target, beam_deadline).run()
                    offer("beam", found)
                    if complete:  # the width never bound: that beam was the exact search
                        return widest, widest_s, True
            except _Expired:
                break
            widest, widest_s = width, time.perf_counter() - pass_started
            width *= 2
        return widest, widest_s, False

    exhaustive = "proven optimal: the beam never dropped a state, so it was the exact search"
    if bound.extra:
        if beams([_RankOnly(bound)], NODE_BEAM_SHARE)[2]:
            return _finish(model, state, best_actions, best_name, candidates, started, True, exhaustive)
    # the dual bound (55% of the budget: 1-6 s at tau = 100 on a loaded 2-core machine): the beam
    # ranked by the rank bound alone is poor on long horizons (paper-5-k1:
    # nothing below the tours' 636 at width 1600; with the dual, 273); it helps the local search too
    try:
        bound.add_dual(state, until(DUAL_SHARE))
    except _Expired:
        say("   dual bound: out of its share of the budget (the searches rank by the rank bound)")
    # 4. the beam search, at each width ranked by the rank bound alone (with the per-node bound where
    # it is built), then with the dual bound too, as `solve_beam` does: neither ranking wins
    # everywhere (field-15x15: rank 632, dual nothing below the tours' 690)
    rankings = [_RankOnly(bound), bound] if bound.duals else [bound]
    widest, widest_s, proven = beams(rankings, BEAM_SHARE)
    if proven:
        return _finish(model, state, best_actions, best_name, candidates, started, True, exhaustive)
    say(f"   beam: widest whole pass {widest} states per slot")
    # today's beam search itself, unpruned (pruning would change which states it keeps), so that
    # auto is never worse than `planner solve --method beam` wherever that fits the budget
    if deadline is not None and widest is not None:
        predicted_s, left_s = widest_s * DEFAULT_BEAM_WIDTH / widest, deadline - time.perf_counter()
        if predicted_s <= FULL_BEAM_SHARE_OF_LEFT * left_s:
            try:
                offer(f"beam {DEFAULT_BEAM_WIDTH}", solve_beam(model, state, time_limit_s=left_s).actions)
            except SolverTimeout:
                say(f"   beam {DEFAULT_BEAM_WIDTH}: ran past the budget (predicted {predicted_s:.1f} s)")
        else:
            say(
                f"   beam {DEFAULT_BEAM_WIDTH}: left out (predicted {predicted_s:.1f} s, {left_s:.1f} s left)"
            )
    # 5. the exact search, pruned by the best G so far
    # with a wall-time budget, long horizons too where every battery is tiny (EXACT_MAX_BATTERY)
    slots_left = model.tau - state.slot + 1
    tiny = seconds is not None and int(model.battery_max.max()) <= EXACT_MAX_BATTERY
    exact_ok = model.num_nodes <= EXACT_MAX_NODES and (slots_left <= EXACT_MAX_SLOTS or tiny)
    if exact_ok:
        proven = _try_exact(
            model, state, best_g, None if seconds is None else EXACT_SHARE * seconds, say, bound
        )
        if proven is not None:
            offer("exact", proven.actions)
            reason = f"proven optimal by the exact search in {proven.seconds:.1f} s"
            return _finish(model, state, best_actions, best_name, candidates, started, True, reason)
    # 6. local search around the best plan
    local_deadline = deadline
    if exact_ok and deadline is not None and (slots_left <= EXACT_RETRY_MAX_SLOTS or tiny):
        local_deadline = max(time.perf_counter(), deadline - EXACT_RETRY_SHARE * seconds)
    local = improve(
        model,
        state,
        best_actions,
        deadline=local_deadline,
        state_budget=FIXED_LOCAL_STATES if seconds is None else None,
        bound=bound,
        progress=lambda g: say(f"   local search: G = {g:.6g}  ({time.perf_counter() - started:.1f} s)"),
    )
    if local.improvements:
        candidates["local search"] = local.sum_aoi
        best_actions, best_g = local.actions, local.sum_aoi
        best_name = f"local search from {best_name}"
    # the local search ended before the budget: the exact search again, pruned by its better G
    left = None if deadline is None else deadline - time.perf_counter()
    if exact_ok and seconds is not None and left is not None and left > EXACT_RETRY_MIN_S:
        proven = _try_exact(model, state, best_g, left, say, bound)
        if proven is not None:
            offer("exact", proven.actions)
            reason = f"proven optimal by the exact search after the local search, in {proven.seconds:.1f} s"
            return _finish(model, state, best_actions, best_name, candidates, started, True, reason)
    return _finish(model, state, best_actions, best_name, candidates, started, False, "")


def _try_exact(model, state, best_g, time_limit_s, say, bound) -> Solution | None:
    """The optimum if the exact search, pruned by `best_g` and ranked by auto's `bound` (its dual
    tables built already), proves it within the limit, else None."""
    try:
        return solve_exact(
            model,
            state,
            upper_bound=best_g,
            time_limit_s=time_limit_s,
            state_budget=FIXED_EXACT_STATES if time_limit_s is None else None,
            bound=bound,
        )
    except SolverTimeout as exc:
        say(f"   exact: not proven in budget ({exc})")
        return None


def _finish(model, state, actions, name, candidates, started, optimal, reason) -> AutoSolution:
    g = _sum_aoi_from(model, state, actions)
    others = ", ".join(f"{k} {v:.6g}" for k, v in candidates.items() if not name.endswith(k))
    if not reason:
        reason = f"the least G among the candidates ({others}); not proven optimal"
    elif others:
        reason += f" (candidates: {others})"
    solution = Solution(g, actions, name, optimal, time.perf_counter() - started, 0)
    return AutoSolution(solution, candidates, reason)


_FIXED_BUDGET: dict[str, AutoSolution] = {}


def solve_auto_fixed(model: Model) -> AutoSolution:
    """`solve_auto(model, seconds=None)` from s(1), remembered per scenario content in this process:
    the deterministic budget gives the same plan every time, so a sweep's bound job and the trials
    that learn from its plan (`DQNConfig.demo = "auto"`) solve each scenario once per worker."""
    key = model.scenario.content_hash()
    if key not in _FIXED_BUDGET:
        _FIXED_BUDGET[key] = solve_auto(model, seconds=None)
    return _FIXED_BUDGET[key]
