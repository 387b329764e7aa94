"""Seed plans for long horizons: cyclic tours of the nodes, each scheduled by the DP.

A plan that keeps every node fresh visits the nodes in turn, over and over, and heads for L_f when
the slack runs out. A tour here is a cyclic order of the nodes and a pull `s`: each waypoint is the
node's cell moved `s` cells toward the nodes' centroid (updates from a cell or two away cost a few
quanta more and shorten the tour). The route follows the waypoints (x first), and the schedule on
that route is the corridor search's at radius 0 (`planner.search.local`: the route fixed, who sends
when free). The beam search, ranked by cost so far plus an admissible bound, is myopic over long
horizons (it can leave a far node at A_max for 40 slots); a tour never does, and the local search
then bends it.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from planner.search.bounds import LowerBound, _Expired, cost_units
from planner.search.local import corridor_model, route_cells
from planner.search.rows import RowBound
from planner.search.solver import _Search, _sum_aoi_from
from twin.model import IDLE, MOVE_DELTAS, Model, State

PULLS = (0, 1, 2, 3)
# Cyclic orders tried: all of them up to this many nodes, else nearest-neighbour tours.
ALL_ORDERS_MAX_NODES = 5
SCHEDULE_WIDTH = 60  # states per slot when scheduling a fixed route


@dataclass
class Seed:
    actions: list[int]
    sum_aoi: float
    label: str


def _toward(cell: tuple[int, int], target: tuple[int, int]) -> tuple[int, int]:
    dx, dy = target[0] - cell[0], target[1] - cell[1]
    if dx:
        return (1 if dx > 0 else -1, 0)
    if dy:
        return (0, 1 if dy > 0 else -1)
    return (0, 0)


def tour_moves(model: Model, state: State, waypoints: list[tuple[int, int]]) -> list[int]:
    """The move indices of a route from `state` around `waypoints` (cyclic), then to L_f in time."""
    final = model.scenario.final
    cell, moves = state.cell, []
    k = min(
        range(len(waypoints)), key=lambda i: abs(waypoints[i][0] - cell[0]) + abs(waypoints[i][1] - cell[1])
    )
    for slot in range(state.slot, model.tau + 1):
        if slot >= 2 and cell == final:
            break
        if cell == waypoints[k]:
            k = (k + 1) % len(waypoints)
        remaining = model.tau - slot  # slots left after this one's move
        step = _toward(cell, waypoints[k])
        nxt = (cell[0] + step[0], cell[1] + step[1])
        if abs(nxt[0] - final[0]) + abs(nxt[1] - final[1]) > remaining:
            step = _toward(cell, final)
            nxt = (cell[0] + step[0], cell[1] + step[1])
        moves.append(MOVE_DELTAS.index(step) if step != (0, 0) else IDLE)
        cell = nxt
    return moves


def _orders(model: Model) -> list[tuple[int, ...]]:
    m = model.num_nodes
    if m == 1:
        return [(0,)]
    if m <= ALL_ORDERS_MAX_NODES:  # cyclic orders, node 0 first, each direction once
        return [(0, *rest) for rest in itertools.permutations(range(1, m))]
    cells = [n.cell for n in model.scenario.nodes]
    found = []
    for first in range(m):  # nearest neighbour from each node
        order, left = [first], set(range(m)) - {first}
        while left:
            here = cells[order[-1]]
            order.append(
                min(left, key=lambda j: (abs(cells[j][0] - here[0]) + abs(cells[j][1] - here[1]), j))
            )
            left.remove(order[-1])
        found.append(tuple(order))
    return found


def pulled(cell: tuple[int, int], centre: np.ndarray, pull: int) -> tuple[int, int]:
    """`cell` moved `pull` cells toward `centre`, each along the axis of the larger gap."""
    point = np.array(cell, dtype=float)
    for _ in range(pull):
        d = centre - point
        if abs(d[0]) < 0.5 and abs(d[1]) < 0.5:
            break
        axis = 0 if abs(d[0]) >= abs(d[1]) else 1
        point[axis] += 1 if d[axis] > 0 else -1
    return (int(point[0]), int(point[1]))


def _waypoints(model: Model, order: tuple[int, ...], pull: int) -> list[tuple[int, int]]:
    cells = np.array([model.scenario.nodes[j].cell for j in order], dtype=float)
    centre = cells.mean(axis=0)
    return [pulled((int(c[0]), int(c[1])), centre, pull) for c in cells]


def _cycle_length(points: tuple[tuple[int, int], ...]) -> int:
    return sum(abs(a[0] - b[0]) + abs(a[1] - b[1]) for a, b in zip(points, points[1:] + points[:1]))


def schedule_route(
    model: Model, state: State, moves: list[int], bound: LowerBound, width: int, deadline: float | None
) -> list[int] | None:
    """The best schedule the DP finds on a fixed route (None if the route cannot end at L_f)."""
    plan = [model.encode_action(int(v), 0) for v in moves]
    route = route_cells(model, state, plan)
    if len(route) < 2:
        return None
    restricted = corridor_model(model, state.slot, route, state.slot, model.tau, 0)
    found = _Search(restricted, state, bound, width, math.inf, deadline).run()[0]
    return found


def tour_seeds(
    model: Model,
    state: State,
    *,
    deadline: float | None = None,
    bound: LowerBound | None = None,
    width: int = SCHEDULE_WIDTH,
    node_schedules: bool = False,
) -> list[Seed]:
    """Every tour's plan with its G, best first (as many as the deadline allows). With
    `node_schedules`, each tour's schedule is the better of the beam's and the node-by-node DP's
    (`routes.RouteScorer`): where the batteries bind the beam on a fixed route spends them early
    (paper-5-k4's best tour: 1237 by the beam, 901.67 node by node). Off in auto: at 10 s its plan
    was the same with it on paper-5-k4, paper-3-e128 and e64, paper-4-tau100 (the DQN's seed won),
    and the DP's cost (tau^2 x e_max per node and round) is not bounded by the deadline."""
    from planner.search.routes import RouteScorer  # routes imports this module

    weights, _, _ = cost_units(model)
    bound = bound or RowBound(model, weights)
    scorer = RouteScorer(model, state) if node_schedules else None
    tours = {}
    for pull in PULLS:
        for order in _orders(model):
            points = _waypoints(model, order, pull)
            tours.setdefault(tuple(points), f"tour {'-'.join(str(j + 1) for j in order)} pull {pull}")
    seeds = []
    # shortest cycles first: a short cycle revisits every node sooner, the best proxy for G
    for points in sorted(tours, key=_cycle_length):
        if deadline is not None and time.perf_counter() > deadline:
            break
        moves = tour_moves(model, state, list(points))
        try:
            actions = schedule_route(model, state, moves, bound, width, deadline)
        except _Expired:
            break
        if actions is not None:
            seeds.append(Seed(actions, _sum_aoi_from(model, state, actions), tours[points]))
        if scorer is not None:
            scored = scorer.score(moves + [IDLE] * (scorer.t_len - len(moves)))
            if scored is not None and (actions is None or scored[0] < seeds[-1].sum_aoi - 1e-9):
                scheduled = scorer.actions(moves + [IDLE] * (scorer.t_len - len(moves)), scored[1])
                seeds.append(
                    Seed(scheduled, _sum_aoi_from(model, state, scheduled), tours[points] + ", node DP")
                )
    seeds.sort(key=lambda s: s.sum_aoi)
    return seeds
