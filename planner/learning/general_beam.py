"""The general network as a search heuristic: beams over the twin's states, guided by the network.

What the network's scores are: not cost-to-go. `general_train.imitation_loss` trains them as the
logits (negated) of a softmax over the feasible actions, by cross-entropy to the expert's action;
a softmax is blind to a shift of all the scores of one state, so a score has no unit and two
states' scores are not comparable (the DQN's Q, in G units, is). What they do estimate is how
likely the expert is to take each action: `log_softmax(-scores)` over A(s(n)). So there is no
"cost so far + the network's cost of the rest" to rank by; `general_beam` runs two beams instead,
which find different plans (on 40 held-out scenarios each alone leaves a mean gap of 15-16% and
13-14% at width 4-8, the better of the two 11%: `benchmarks/bench_general.py --beam`):

- "probability": a partial schedule is ranked by the sum of its actions' log-probabilities (the
  network's confidence in the whole prefix), every feasible action expanded;
- "bound": ranked by its cost so far (eq. 7's c(n), in G units) plus the search's admissible lower
  bound of the rest (`planner.search.bounds.LowerBound.rank_of_rows`, the rank relaxation; the
  exact tail cost once arrived), each state expanded by the network's `PROPOSALS` most likely actions only.

Both keep `width` states per slot from s(n) (default s(1)), as rows of cells, AoIs and batteries,
and run one batched encode (`StateEncoder.encode_rows`, bit for bit `encode`'s arrays) and one
batched forward per slot (`NumpyGeneralNetwork.batch`: faster than torch's at every width up to 32
measured), merge identical children (same cell, AoIs, batteries; the copy of least cost so far is
kept, where the group's best-ranked copy ranks), break ties by the lower score, then the action
order (as the greedy rollout's argmin), and close the states that arrive at L_f with the tail
cost. The answer is the complete schedule of least G among both beams' and the greedy rollout's,
replayed in the checked twin (G recomputed from its states): never worse than the greedy rollout,
by construction. The probability beam of width 1 keeps the most likely child of its one state:
the greedy rollout itself (tests/test_general_beam.py), so `general_beam(width=1)` is the greedy
rollout alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.learning import DEFAULT_GENERAL_BEAM
from planner.learning.general import GeneralNetwork, StateEncoder, general_episode
from planner.learning.general_numpy import NumpyGeneralNetwork
from planner.search.bounds import LowerBound, cost_units
from planner.search.local import improve
from planner.search.solver import backtrack_actions
from twin.model import Model, State

RANKINGS = ("probability", "bound")
# the bound beam's children per state: the network's most likely actions (2 of 2, 3, 5 tried at
# width 8 on 40 held-out scenarios: mean gap 13.7%, 16.2%, 16.7%)
PROPOSALS = 2


@dataclass(frozen=True)
class BeamPlan:
    """A general beam's schedule: its actions from the start state and G over those slots (from
    s(1): the episode's G, eq. 7)."""

    sum_aoi: float
    actions: list[int]
    source: str  # which found it: "greedy", "probability", "bound" (ties: the first), "local search"
    candidates: dict[str, float]  # each one's G


def _log_softmax(scores: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """log-probabilities of the feasible actions under softmax(-scores), -inf elsewhere (rows)."""
    logits = np.where(mask, -scores, -np.inf)
    peak = logits.max(axis=1, keepdims=True)
    return logits - (peak + np.log(np.exp(logits - peak).sum(axis=1, keepdims=True)))


def general_beam(
    network: GeneralNetwork | NumpyGeneralNetwork,
    model: Model,
    width: int = DEFAULT_GENERAL_BEAM,
    *,
    state: State | None = None,
    encoder: StateEncoder | None = None,
    rankings: tuple[str, ...] = RANKINGS,
) -> BeamPlan:
    """The least-G schedule of the greedy rollout and the `rankings`' beams of `width` states
    (width 1: the greedy rollout alone), from `state` (default s(1)); the module docstring.
    Deterministic: every tie is broken by a fixed order."""
    if width < 1:
        raise ValueError(f"the general beam's width must be at least 1, got {width}")
    forward = network if isinstance(network, NumpyGeneralNetwork) else NumpyGeneralNetwork(network)
    encoder = encoder if encoder is not None and encoder.model is model else StateEncoder(model)
    root = state or model.initial_state()
    greedy_g, greedy_actions = general_episode(forward, model, state=root, encoder=encoder)
    best = BeamPlan(greedy_g, greedy_actions, "greedy", {"greedy": greedy_g})
    if width == 1 or model.done(root) or model.arrived(root):
        return best
    for rank_by in rankings:
        actions = ranked_beam(forward, encoder, root, width, rank_by)
        g = _replayed(model, root, actions)
        best.candidates[rank_by] = g
        if g < best.sum_aoi:
            best = BeamPlan(g, actions, rank_by, best.candidates)
    return best


def polished(model: Model, plan: BeamPlan, states: int) -> BeamPlan:
    """`plan` (from s(1)) after `states` states of `auto`'s local search around it (deterministic:
    `planner.search.local.improve` with a state budget), or `plan` itself where that finds nothing
    better; its G replayed in the checked twin either way."""
    local = improve(model, model.initial_state(), plan.actions, state_budget=states)
    candidates = {**plan.candidates, "local search": local.sum_aoi}
    g = _replayed(model, model.initial_state(), local.actions)
    if g < plan.sum_aoi - 1e-9 * max(1.0, abs(plan.sum_aoi)):
        return BeamPlan(g, list(local.actions), "local search", candidates)
    return BeamPlan(plan.sum_aoi, plan.actions, plan.source, candidates)


def ranked_beam(
    forward: NumpyGeneralNetwork, encoder: StateEncoder, root: State, width: int, rank_by: str
) -> list[int]:
    """The actions from `root` (not yet arrived) of the least-G schedule one beam of `width`
    states, ranked by `rank_by` ("probability" or "bound"), closes."""
    if rank_by not in RANKINGS:
        raise ValueError(f"the general beam ranks by one of {RANKINGS}, got {rank_by!r}")
    model = encoder.model
    m = model.num_nodes
    weights, amax = model.weights, model.aoi_max
    cell = np.array([model.cell_index(root.cell)])
    aoi = np.array([root.aoi], dtype=np.int64)
    battery = np.array([root.battery], dtype=np.int64)
    cost = np.zeros(1)  # c(k) summed over the slots before this one, eq. (7)
    logp = np.zeros(1)
    layers: list[tuple[np.ndarray, np.ndarray]] = []  # per slot: (parent index, action) of each kept
    best: tuple[float, int, int, int] | None = None  # (G, layer count, parent index, action)
    if rank_by == "bound":
        units, unit, _ = cost_units(model)
        lower = LowerBound(model, units)
    for slot in range(root.slot, model.tau + 1):
        scores = forward.batch(*encoder.encode_rows(slot, cell, aoi, battery)).reshape(len(cell), -1)
        mask = model.action_masks(slot, cell, battery)
        child_logp = logp[:, None] + _log_softmax(scores, mask)
        if rank_by == "bound":  # the network's most likely actions only
            local = np.where(mask, scores, np.inf)
            top = np.argsort(local, axis=1, kind="stable")[:, :PROPOSALS]
            proposed = np.zeros_like(mask)
            np.put_along_axis(proposed, top, True, axis=1)
            mask &= proposed
        parent, action = np.nonzero(mask)
        move, node = np.divmod(action, m + 1)
        slot_cost = cost + aoi @ weights
        child_cell = model.next_cell[cell[parent], move]
        child_aoi = np.minimum(aoi[parent] + 1, amax[None, :])  # eq. (6)
        child_battery = battery[parent].copy()
        sent = np.flatnonzero(node > 0)
        child_aoi[sent, node[sent] - 1] = 1
        child_battery[sent, node[sent] - 1] -= model.transmit_quanta[
            cell[parent[sent]], node[sent] - 1
        ]  # eq. (5)
        arrived = (child_cell == model.final_index) | (slot == model.tau)
        closed = slot_cost[parent] + _tails(model, child_aoi, model.tau - slot)  # G if it stops here
        if rank_by == "probability":
            rank = np.lexsort((scores[parent, action], -child_logp[parent, action]))  # stable: action order
        else:
            estimate = closed.copy()
            go = np.flatnonzero(~arrived)
            estimate[go] = slot_cost[parent[go]] + unit * lower.rank_of_rows(
                slot + 1, child_cell[go], child_aoi[go], child_battery[go]
            )
            rank = np.lexsort((scores[parent, action], -child_logp[parent, action], estimate))
        # merge identical children: each group ranked where its first copy is, its cheapest copy kept
        rows = np.concatenate([child_cell[:, None], child_aoi, child_battery], axis=1)[rank]
        _, first, group = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        group = group.reshape(-1)
        keep_order = np.lexsort((np.arange(len(rows)), slot_cost[parent[rank]], first[group]))
        is_first = np.ones(len(keep_order), dtype=bool)
        is_first[1:] = group[keep_order[1:]] != group[keep_order[:-1]]
        pick = rank[keep_order[is_first][:width]]  # groups in rank order, each by its cheapest copy
        for index in pick[arrived[pick]]:
            if best is None or closed[index] < best[0]:
                best = (float(closed[index]), len(layers), int(parent[index]), int(action[index]))
        go = pick[~arrived[pick]]
        if len(go) == 0:
            break
        layers.append((parent[go], action[go]))
        cell, aoi, battery = child_cell[go], child_aoi[go], child_battery[go]
        cost, logp = slot_cost[parent[go]], child_logp[parent[go], action[go]]
    assert best is not None, "a beam always closes a schedule by slot tau"
    return backtrack_actions(model, root.slot, layers, *best[1:])


def _tails(model: Model, aoi: np.ndarray, remaining: int) -> np.ndarray:
    """Per row of `aoi`: the sum of c(k) over the `remaining` slots after arrival, nothing
    scheduled (`Model.tail_cost`)."""
    nodes = np.arange(model.num_nodes)
    return model.aoi_run_total[nodes[None, :], aoi, remaining] @ model.weights


def _replayed(model: Model, state: State, actions: list[int]) -> float:
    """G over the slots from `state` on of `actions`, played in the checked twin to the end."""
    states, _ = model.rollout(actions, state)
    assert model.done(states[-1]), "a schedule covers every slot to tau"
    return model.sum_aoi_of_states(states[:-1])
