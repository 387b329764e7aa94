"""The `auto` policy: the best plan `planner.search.auto` finds in a budget, played online.

It plans once per scenario (`reset`), with the plans of any candidate policies handed in (the CLI
passes the shipped DQN where there is one: this room may not import the learner) as seeds, and
then plays the plan. Whenever the state it is asked about is not the one the plan predicted (the
vehicle flew elsewhere), it plans again from that state with the smaller `replan_seconds` budget.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from planner.policies.base import Policy
from planner.policies.baselines import _PlanPolicy
from planner.search.auto import DEFAULT_PLAN_SECONDS, AutoSolution, solve_auto
from planner.search.solver import Solution
from twin.model import Model, State

# A replan in flight holds the vehicle for this long at most: a slot lasts seconds.
DEFAULT_REPLAN_SECONDS = 1.0
# The searches keep at least this share of the budget, however long the candidates took to load
# and play (the only way `auto` overruns its budget).
MIN_SEARCH_SHARE = 0.5


def play_from(model: Model, policy: Policy, state: State, seed: int | None = 0) -> list[int]:
    """The actions `policy` takes from `state` to the end of the episode."""
    policy.reset(model, seed)
    actions = []
    while not model.done(state):
        action = policy.act(state)
        state, _ = model.step(state, action)
        actions.append(action)
    return actions


class AutoPolicy(_PlanPolicy):
    """Plays `solve_auto`'s plan; `last` is the latest `AutoSolution` (what won and why)."""

    name = "auto"

    def __init__(
        self,
        seconds: float | None = DEFAULT_PLAN_SECONDS,
        *,
        replan_seconds: float | None = DEFAULT_REPLAN_SECONDS,
        candidates: dict[str, Policy] | None = None,
        progress: Callable[[str], None] | None = None,
        budget_started: float | None = None,
    ):
        super().__init__(self._solve_auto)
        # perf_counter() when the budget began (before the candidates were loaded: a DQN's load
        # counts too); the first plan from s(1) is charged from there
        self.budget_started = budget_started
        self.seconds = seconds
        self.replan_seconds = replan_seconds
        self.candidates = dict(candidates or {})
        self.progress = progress
        self.last: AutoSolution | None = None
        self.plans = 0

    def _solve_auto(self, model: Model, state: State) -> Solution:
        started = time.perf_counter()
        if self.budget_started is not None and state == model.initial_state():
            started, self.budget_started = self.budget_started, None
        seeds = {}
        for label, policy in self.candidates.items():
            try:
                seeds[label] = play_from(model, policy, state)
            except Exception as exc:  # a candidate that fails is left out, never the plan
                if self.progress is not None:
                    self.progress(f"   {label}: left out ({exc})")
        seconds = self.seconds if state == model.initial_state() else self.replan_seconds
        if seconds is not None:  # the candidates' plans come out of the same budget
            seconds = max(seconds * MIN_SEARCH_SHARE, seconds - (time.perf_counter() - started))
        self.plans += 1
        self.last = solve_auto(model, state, seconds=seconds, seeds=seeds, progress=self.progress)
        return self.last.solution
