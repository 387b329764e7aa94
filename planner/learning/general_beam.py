"""The general network as a search heuristic: a beam over the twin's states, ranked by the network.

What the network's scores are: not cost-to-go. `general_train.imitation_loss` trains them as the
logits (negated) of a softmax over the feasible actions, by cross-entropy to the expert's action;
a softmax is blind to a shift of all the scores of one state, so a score has no unit and two
states' scores are not comparable (the DQN's Q, in G units, is). What they do estimate is how
likely the expert is to take each action: `log_softmax(-scores)` over A(s(n)). So the beam ranks
a partial schedule by the sum of its actions' log-probabilities (the network's confidence in the
whole prefix), and the cost so far (eq. 7's c(n), in G units) decides between copies of one state
and, at the end, between the complete schedules:

- from s(n) (default s(1)), keep `width` states per slot; expand each by A(s(n)) (the mask);
- one batched forward per slot (`NumpyGeneralNetwork.batch`: faster than torch's at every beam
  width here, `benchmarks/bench_general.py --beam`);
- merge identical children (same cell, AoIs, batteries): the copy of least cost so far is kept,
  ranked by the best log-probability of its copies;
- keep the `width` best ranked (ties: the lower score, then the action order, as the greedy
  rollout's argmin); those that arrived at L_f are closed with `Model.tail_cost`;
- the complete schedule of least G, replayed in the model (its G recomputed by `Model.sum_aoi`),
  against the greedy rollout's (`keep_greedy`): never worse than it by construction.

Width 1 keeps the most likely child of the one state each slot: the greedy rollout itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.learning.general import GeneralNetwork, StateEncoder, general_episode
from planner.learning.general_numpy import NumpyGeneralNetwork
from twin.model import Model, State

DEFAULT_GENERAL_BEAM = 8


@dataclass(frozen=True)
class BeamPlan:
    """A general beam's schedule: its actions from the start state and G over those slots (from
    s(1): the episode's G, eq. 7)."""

    sum_aoi: float
    actions: list[int]
    greedy_sum_aoi: float | None  # the greedy rollout's G (None: not played, keep_greedy=False)
    source: str  # "beam" or "greedy": which won


def _log_softmax(scores: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """log-probabilities of the feasible actions under softmax(-scores), -inf elsewhere (rows)."""
    logits = np.where(mask, -scores, -np.inf)
    peak = logits.max(axis=1, keepdims=True)
    return logits - (peak + np.log(np.exp(logits - peak).sum(axis=1, keepdims=True)))


def _state(model: Model, slot: int, cell: int, aoi: np.ndarray, battery: np.ndarray) -> State:
    return State(
        slot=slot,
        cell=model.cell_of(cell),
        aoi=tuple(int(a) for a in aoi),
        battery=tuple(int(e) for e in battery),
    )


def general_beam(
    network: GeneralNetwork | NumpyGeneralNetwork,
    model: Model,
    width: int = DEFAULT_GENERAL_BEAM,
    *,
    state: State | None = None,
    encoder: StateEncoder | None = None,
    keep_greedy: bool = True,
) -> BeamPlan:
    """The best schedule of a `width`-state beam ranked by the network (module docstring), from
    `state` (default s(1)). Deterministic: every tie is broken by a fixed order."""
    if width < 1:
        raise ValueError(f"the general beam's width must be at least 1, got {width}")
    forward = network if isinstance(network, NumpyGeneralNetwork) else NumpyGeneralNetwork(network)
    encoder = encoder if encoder is not None and encoder.model is model else StateEncoder(model)
    root = state or model.initial_state()
    idle = model.encode_action("I", 0)
    if model.done(root) or model.arrived(root):
        actions = [idle] * (model.tau - root.slot + 1)
        return BeamPlan(_replayed(model, root, actions), actions, None, "beam")
    m = model.num_nodes
    width_actions = m + 1
    weights, amax = model.weights, model.aoi_max
    states = [root]
    cell = np.array([model.cell_index(root.cell)])
    aoi = np.array([root.aoi], dtype=np.int64)
    battery = np.array([root.battery], dtype=np.int64)
    cost = np.zeros(1)  # c(k) summed over the slots before this one, eq. (7)
    logp = np.zeros(1)
    layers: list[tuple[np.ndarray, np.ndarray]] = []  # per slot: (parent index, action) of each kept
    best: tuple[float, int, int, int] | None = None  # (G, layer count, parent index, action)
    for slot in range(root.slot, model.tau + 1):
        encoded = [encoder.encode(s) for s in states]
        scores = forward.batch(*(np.stack(parts) for parts in zip(*encoded))).reshape(len(states), -1)
        mask = np.stack([model.action_mask(s) for s in states])
        child_logp = logp[:, None] + _log_softmax(scores, mask)
        parent, action = np.nonzero(mask)
        rank = np.lexsort((scores[parent, action], -child_logp[parent, action]))  # stable: action order
        parent, action = parent[rank], action[rank]
        move, node = np.divmod(action, width_actions)
        slot_cost = cost + aoi @ weights
        child_cell = model.next_cell[cell[parent], move]
        child_aoi = np.minimum(aoi[parent] + 1, amax[None, :])  # eq. (6)
        child_battery = battery[parent].copy()
        sent = np.flatnonzero(node > 0)
        child_aoi[sent, node[sent] - 1] = 1
        child_battery[sent, node[sent] - 1] -= model.transmit_quanta[
            cell[parent[sent]], node[sent] - 1
        ]  # eq. (5)
        # merge identical children: each group ranked where its first copy is, its cheapest copy kept
        rows = np.concatenate([child_cell[:, None], child_aoi, child_battery], axis=1)
        _, first, group = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        group = group.reshape(-1)
        position = np.arange(len(rows))
        keep_order = np.lexsort((position, slot_cost[parent], first[group]))
        is_first = np.ones(len(keep_order), dtype=bool)
        is_first[1:] = group[keep_order[1:]] != group[keep_order[:-1]]
        pick = keep_order[is_first][:width]  # groups in rank order, each by its cheapest copy
        arrived = (child_cell[pick] == model.final_index) | (slot == model.tau)
        for index in pick[arrived]:
            g = slot_cost[parent[index]] + _tail(model, child_aoi[index], model.tau - slot)
            if best is None or g < best[0]:
                best = (g, len(layers), int(parent[index]), int(action[index]))
        go = pick[~arrived]
        if len(go) == 0:
            break
        layers.append((parent[go], action[go]))
        cell, aoi, battery = child_cell[go], child_aoi[go], child_battery[go]
        cost, logp = slot_cost[parent[go]], child_logp[parent[go], action[go]]
        states = [_state(model, slot + 1, c, a, e) for c, a, e in zip(cell, aoi, battery)]
    assert best is not None, "the beam always closes a schedule by slot tau"
    actions = _actions(layers, best)
    actions += [idle] * (model.tau - root.slot + 1 - len(actions))
    plan = BeamPlan(_replayed(model, root, actions), actions, None, "beam")
    if not keep_greedy:
        return plan
    greedy_g, greedy_actions = general_episode(forward, model, state=root, encoder=encoder)
    if plan.sum_aoi < greedy_g:
        return BeamPlan(plan.sum_aoi, plan.actions, greedy_g, "beam")
    return BeamPlan(greedy_g, greedy_actions, greedy_g, "greedy")


def _tail(model: Model, aoi: np.ndarray, remaining: int) -> float:
    """sum of c(k) over the `remaining` slots after arrival, nothing scheduled (Model.tail_cost)."""
    return float(
        sum(w * model.aoi_run_total[j, a, remaining] for j, (w, a) in enumerate(zip(model.weights, aoi)))
    )


def _actions(layers: list[tuple[np.ndarray, np.ndarray]], best: tuple[float, int, int, int]) -> list[int]:
    _, depth, index, action = best
    actions = [action]
    for parents, moves in reversed(layers[:depth]):
        actions.append(int(moves[index]))
        index = int(parents[index])
    actions.reverse()
    return actions


def _replayed(model: Model, state: State, actions: list[int]) -> float:
    """G over the slots from `state` on of `actions`, played in the checked twin to the end."""
    states, _ = model.rollout(actions, state)
    assert model.done(states[-1]), "a schedule covers every slot to tau"
    return model.sum_aoi_of_states(states[:-1])
