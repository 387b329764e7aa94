"""Policies behind one interface: given the twin's state, choose a feasible action.

Every policy, baseline or learned, only ever returns an action of A(s(n)) (docs/model.md, Baselines).
"""

from __future__ import annotations

from typing import Protocol

from twin.model import Model, State


class Policy(Protocol):
    """A planner policy. `reset` starts an episode of `model`; `act` returns an action integer."""

    name: str

    def reset(self, model: Model, seed: int | None = None) -> None: ...

    def act(self, state: State) -> int: ...


def run_episode(model: Model, policy: Policy, seed: int | None = None) -> tuple[float, list[int]]:
    """Play one full episode of `policy` in the twin: returns (G, the tau actions taken)."""
    policy.reset(model, seed)
    state = model.initial_state()
    states, actions = [state], []
    while not model.done(state):
        action = policy.act(state)
        state, _ = model.step(state, action)  # checked: an infeasible choice is a bug, not a cost
        states.append(state)
        actions.append(action)
    return model.sum_aoi_of_states(states), actions
