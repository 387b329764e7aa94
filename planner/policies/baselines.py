"""The paper's baseline policies (Section IV-C, docs/model.md "Baselines") and the solvers as policies.

- `DistancePolicy` ("distance"): greedy by distance and AoI, deterministic.
- `RandomWalkPolicy` ("random"): a uniformly random action of A(s(n)) each slot.
- `ExactPolicy` ("exact") and `BeamPolicy` ("beam"): play the schedule of `planner.search.solver`, and
  plan again from the state they are in whenever it is not the one their schedule predicted.
Every policy returns only actions of A(s(n)).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from planner.policies.base import Policy
from planner.search.solver import DEFAULT_BEAM_WIDTH, Solution, solve_beam, solve_exact
from twin.model import IDLE, MOVES, Model, State

# docs/model.md: "schedule the closest node if it is less than 2 cells away".
SCHEDULE_RADIUS_CELLS = 2.0
DEFAULT_EXACT_TIME_LIMIT_S = 60.0


def _step_toward(source: tuple[int, int], target: tuple[int, int]) -> list[int]:
    """Moves that bring `source` one cell closer to `target`, the larger axis difference first
    (x first on a tie); empty when they coincide."""
    dx, dy = target[0] - source[0], target[1] - source[1]
    along_x = [MOVES.index("E" if dx > 0 else "W")] if dx else []
    along_y = [MOVES.index("N" if dy > 0 else "S")] if dy else []
    return along_x + along_y if abs(dx) >= abs(dy) else along_y + along_x


class DistancePolicy:
    """Distance-based baseline, docs/model.md's reading of the paper's Section IV-C.

    Each slot:
    - schedule: the node closest to the UAV, by Euclidean distance in cells between cell centres
      (ties: lowest id), if that distance is less than 2 cells and its battery pays e_T from the
      UAV's cell; otherwise nobody (the next closest is not tried);
    - move: one step toward the node with the largest current AoI (ties: lowest id), reducing the
      larger axis difference first (x on a tie), staying when above it; once the slack is 0, one
      step toward L_f. If that move is infeasible, the first feasible move toward L_f, else stay.
    """

    name = "distance"

    def reset(self, model: Model, seed: int | None = None) -> None:
        self.model = model
        self.node_cells = [node.cell for node in model.scenario.nodes]

    def act(self, state: State) -> int:
        model = self.model
        moves = model.move_mask(state)
        schedule = model.schedule_mask(state)
        distance_cells = [math.dist(state.cell, cell) for cell in self.node_cells]
        closest = int(np.argmin(distance_cells))  # argmin takes the lowest id on a tie
        node = (
            closest + 1 if (distance_cells[closest] < SCHEDULE_RADIUS_CELLS and schedule[closest + 1]) else 0
        )
        final = model.scenario.final
        if model.slack(state) > 0:
            oldest = int(np.argmax(state.aoi))
            wanted = _step_toward(state.cell, self.node_cells[oldest])[:1] or [IDLE]
        else:
            wanted = _step_toward(state.cell, final)[:1]
        candidates = wanted + _step_toward(state.cell, final) + [IDLE]
        move = next(v for v in candidates if moves[v])
        return model.encode_action(move, node)


class RandomWalkPolicy:
    """Random-walk baseline: each slot, an action drawn uniformly from A(s(n)) (move and schedule
    jointly), from `numpy.random.default_rng(seed)`."""

    name = "random"

    def reset(self, model: Model, seed: int | None = None) -> None:
        self.model = model
        self.rng = np.random.default_rng(seed)

    def act(self, state: State) -> int:
        return int(self.rng.choice(np.flatnonzero(self.model.action_mask(state))))


class _PlanPolicy:
    """Plays a solver's schedule; plans again from any state the schedule did not predict."""

    name = ""

    def __init__(self, solve: Callable[[Model, State], Solution]):
        self._solve = solve
        self.model = None

    def reset(self, model: Model, seed: int | None = None) -> None:
        if self.model is not model:  # deterministic: one plan per model
            self.model = model
            self._plan(model.initial_state())
            self._initial = (self.solution, self.states)
        self.solution, self.states = self._initial

    def _plan(self, state: State) -> None:
        self.solution = self._solve(self.model, state)
        self.states = self.model.rollout(self.solution.actions, state)[0]

    def act(self, state: State) -> int:
        k = state.slot - self.states[0].slot
        if not (0 <= k < len(self.solution.actions) and self.states[k] == state):
            self._plan(state)  # the flight deviated from the schedule
            k = 0
        return self.solution.actions[k]


class ExactPolicy(_PlanPolicy):
    """Plays the optimal schedule (`solve_exact`); raises `SolverTimeout` past `time_limit_s`."""

    name = "exact"

    def __init__(self, time_limit_s: float | None = DEFAULT_EXACT_TIME_LIMIT_S):
        super().__init__(lambda model, state: solve_exact(model, state, time_limit_s=time_limit_s))
        self.time_limit_s = time_limit_s


class BeamPolicy(_PlanPolicy):
    """Plays the beam search's schedule (`solve_beam` of `width`)."""

    name = "beam"

    def __init__(self, width: int = DEFAULT_BEAM_WIDTH):
        super().__init__(lambda model, state: solve_beam(model, state, width=width))
        self.width = width


POLICIES = {"distance": DistancePolicy, "random": RandomWalkPolicy, "exact": ExactPolicy, "beam": BeamPolicy}


def make_policy(name: str, **options) -> Policy:
    """A policy by name (distance, random, exact, beam), built with `options`."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}: known policies are {', '.join(POLICIES)}")
    return POLICIES[name](**options)
