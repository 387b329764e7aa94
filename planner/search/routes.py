"""Route search: the UAV's route as the variable, the schedule on it solved node by node.

Where the batteries bind (paper-5-k4: three far-apart nodes, all three batteries spent), a plan's
cost is set by where the UAV is when each node sends, and the beam's corridors bend a route only a
few cells at a time. Here the route (the sequence of moves) is what is searched, and each route is
scored by the best schedule on it:

- `schedule_on_route`: with the route fixed, e_T of each node in each slot is known, and one node's
  part of G (eq. 7) is a path over its update slots: an update in slot v after one in slot u costs
  the AoI run sum_{n=u+1..v} A(n) (eq. 6, capped), and the updates' e_T must fit its battery
  (eq. 5). `node_schedule` solves that exactly by a DP over (last update slot, quanta spent). Nodes
  alone may pick the same slot (w(n) names one node: one update per slot), so the nodes are solved in turn,
  each with the slots of the others taken, until a round changes nothing (each step is exact for its
  node, so G never rises).
- `tour_search`: waypoint tours, one waypoint per node visited in a cyclic pattern (every node once,
  or one of them twice a cycle), the waypoints first pulled toward the nodes' centroid, then moved a
  cell at a time, and given stays, while G falls. On paper-5-k4 a tour 1-2-3 at (3, 7), (3, 1),
  (6, 1) (an 18-slot cycle) gives 787.67, where the stored plan's route gave 824.67.
- `anneal_route`: simulated annealing over the moves, from a plan's route: swap two moves (the
  cells between them shift by one cell each way), reverse a stretch, turn a there-and-back pair of
  moves into another direction or into two stays. A route must end on L_f in slot tau + 1 (or
  arrive, and then stay); a move off the grid stays (eq. 2). Deterministic for a seed.
- `anneal_waypoints`: the same annealing over a route given as waypoints (its corners and stays,
  `plan_waypoints`): a corner moved a cell keeps both legs straight, a stretch of waypoints repeated
  or cut is one cycle among the nodes more or less, and the stays are refitted to fill tau slots, so
  a route of another horizon can start it. paper-4-tau90: 503.67 -> 499.67 in 165 s.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from twin.model import IDLE, MOVE_DELTAS, Model, State

_INF = np.iinfo(np.int64).max // 4
# Rounds of the node-by-node repair of slots two nodes both picked (each round: every node once).
REPAIR_ROUNDS = 6
# Annealing: the temperature (cost units of G) falls geometrically from T0 to T1 over the run.
ANNEAL_T0 = 6.0
ANNEAL_T1 = 0.2


@dataclass
class RouteResult:
    actions: list[int]
    sum_aoi: float
    evaluations: int
    improvements: int


def node_schedule(
    quanta: np.ndarray, battery: int, first_run: np.ndarray, run: np.ndarray
) -> tuple[int, list[int]]:
    """(the least AoI total, its update slots) of one node on a fixed route, over slots 1..T.

    quanta[v - 1]: e_T of an update in slot v (a value above `battery` where none can be sent);
    first_run[v]: sum of A over slots 1..v with no update before; run[L]: the same over the L slots
    after an update (A = 1, 2, .. capped). Updates in u_1 < .. < u_k cost first_run[u_1] +
    sum run[u_{i+1} - u_i] + run[T - u_k] and sum quanta[u_i - 1] <= battery (eq. 5)."""
    t_len = len(quanta)
    if battery > 0:  # the battery ignored first: where its optimum fits the battery, it is the answer
        open_slots = np.where(quanta <= battery, 0, 1)
        value, slots = node_schedule(open_slots, 0, first_run, run)
        if sum(int(quanta[v - 1]) for v in slots) <= battery:
            return value, slots
    levels = battery + 1
    # best[v, e]: least AoI total of slots 1..v with an update in slot v, e quanta spent so far
    best = np.full((t_len + 1, levels), _INF, dtype=np.int64)
    came = np.full((t_len + 1, levels), -1, dtype=np.int64)
    for v in range(1, t_len + 1):
        q = int(quanta[v - 1])
        if q > battery:
            continue
        # from the start (no update before v) or from an update in u < v
        start = np.full(levels, _INF, dtype=np.int64)
        start[q] = first_run[v]
        if v > 1:
            prior = best[1:v, : levels - q] + run[v - np.arange(1, v)][:, None]
            arg = np.argmin(prior, axis=0)
            low = prior[arg, np.arange(levels - q)]
            better = low < start[q:]
            start[q:] = np.where(better, low, start[q:])
            came[v, q:] = np.where(better, arg + 1, -1)
        best[v] = start
    total = best[1:, :] + run[t_len - np.arange(1, t_len + 1)][:, None]
    flat = int(np.argmin(total))
    v, e = divmod(flat, levels)
    v += 1
    if total[v - 1, e] >= first_run[t_len]:
        return int(first_run[t_len]), []
    value = int(total[v - 1, e])
    slots = []
    while v > 0:
        slots.append(v)
        u = int(came[v, e])
        e -= int(quanta[v - 1])
        v = u if u > 0 else 0
    return value, slots[::-1]


class RouteScorer:
    """`schedule_on_route` for many routes from one state (the AoI run tables built once)."""

    def __init__(self, model: Model, state: State):
        self.model, self.state = model, state
        self.t_len = model.tau - state.slot + 1
        k = np.arange(self.t_len + 1)
        self.first_run = [model.aoi_run_total[j, a, k] for j, a in enumerate(state.aoi)]
        self.run = [model.aoi_run_total[j, 1, k] for j in range(model.num_nodes)]
        self.weights = model.weights

    def cells(self, moves: list[int]) -> np.ndarray | None:
        """Cell indices in slots state.slot..tau + 1 of the moves (None if the route does not end
        on L_f); a move off the grid stays (eq. 2), and after an arrival the UAV stays."""
        model = self.model
        g = model.grid_size
        x, y = self.state.cell
        out = [model.cell_index((x, y))]
        arrived = False
        for k, v in enumerate(moves):
            if not arrived:
                dx, dy = MOVE_DELTAS[v] if v != IDLE else (0, 0)
                if 0 <= x + dx < g and 0 <= y + dy < g:  # off the grid: the UAV stays (eq. 2)
                    x, y = x + dx, y + dy
            out.append(x * g + y)
            arrived = arrived or (x * g + y == model.final_index and self.state.slot + k + 1 >= 2)
        if out[-1] != model.final_index:
            return None
        return np.array(out)

    def score(self, moves: list[int]) -> tuple[float, list[list[int]]] | None:
        """(G of the best schedule found on the route, per node its update slots, 1-based from
        state.slot) or None for a route that is not valid."""
        route = self.cells(moves)
        if route is None:
            return None
        model = self.model
        final = model.final_index
        here = route[: self.t_len]
        slots = np.arange(self.state.slot, model.tau + 1)
        closed = (here == final) & (slots >= 2)  # arrived: nothing is sent any more
        quanta = model.transmit_quanta[here].T.copy()  # (M, T)
        big = int(model.battery_max.max()) + 1
        quanta[:, closed] = big
        m = model.num_nodes
        batteries = [int(b) for b in self.state.battery]
        solo = [self._node(j, quanta[j], batteries[j]) for j in range(m)]
        claimed = [v for _, picked in solo for v in picked]
        if len(claimed) == len(set(claimed)):  # no two nodes want one slot: the nodes' optimum
            return float(np.dot(self.weights, [value for value, _ in solo])), [p for _, p in solo]
        best_total, best_slots = math.inf, None
        for order in _orders(m, solo):
            values, chosen = [0] * m, [[] for _ in range(m)]
            taken = np.zeros(self.t_len, dtype=bool)
            for j in order:
                values[j], chosen[j] = self._node(j, np.where(taken, big, quanta[j]), batteries[j])
                taken[np.asarray(chosen[j], dtype=np.int64) - 1] = True
            for _ in range(REPAIR_ROUNDS):
                changed = False
                for j in range(m):
                    others = np.zeros(self.t_len, dtype=bool)
                    for i in range(m):
                        if i != j and chosen[i]:
                            others[np.asarray(chosen[i]) - 1] = True
                    value, picked = self._node(j, np.where(others, big, quanta[j]), batteries[j])
                    if value < values[j]:
                        values[j], chosen[j], changed = value, picked, True
                if not changed:
                    break
            total = float(np.dot(self.weights, values))
            if total < best_total - 1e-9:
                best_total, best_slots = total, chosen
        return best_total, best_slots

    def _node(self, j: int, quanta: np.ndarray, battery: int) -> tuple[int, list[int]]:
        return node_schedule(quanta, battery, self.first_run[j], self.run[j])

    def actions(self, moves: list[int], slots: list[list[int]]) -> list[int]:
        """The twin's actions of the route and the schedule (idle after an arrival)."""
        model = self.model
        sender = [0] * self.t_len
        for j, picked in enumerate(slots):
            for v in picked:
                sender[v - 1] = j + 1
        route = self.cells(moves)
        out = []
        for k in range(self.t_len):
            slot = self.state.slot + k
            if slot >= 2 and route[k] == model.final_index:
                out.append(model.encode_action(IDLE, 0))
            else:
                out.append(model.encode_action(moves[k], sender[k]))
        return out


def _orders(m: int, solo: list[tuple[int, list[int]]]) -> list[tuple[int, ...]]:
    """Orders in which the nodes claim slots: the dearest (largest AoI total alone) first, then
    each node first once."""
    dearest = tuple(sorted(range(m), key=lambda j: -solo[j][0]))
    found = [dearest]
    for j in range(m):
        order = (j,) + tuple(i for i in dearest if i != j)
        if order not in found:
            found.append(order)
    return found


def route_moves(model: Model, actions: list[int]) -> list[int]:
    """The move indices of a plan (its stays after arrival included)."""
    return [model.decode_action(a)[0] for a in model.complete(list(actions))]


def schedule_on_route(model: Model, state: State, moves: list[int]) -> tuple[list[int], float] | None:
    """(actions, G) of the best schedule found on the route of `moves` from `state` (G from
    `state` on), or None if the route leaves the grid or does not end on L_f."""
    scorer = RouteScorer(model, state)
    scored = scorer.score(moves)
    if scored is None:
        return None
    value, slots = scored
    return scorer.actions(moves, slots), value


_OPPOSITE = {0: 1, 1: 0, 2: 3, 3: 2}


def _neighbour(moves: list[int], rng: np.random.Generator) -> list[int]:
    """One random change of the route that keeps its length and its end (see the module)."""
    t_len = len(moves)
    new = list(moves)
    kind = rng.integers(4)
    k, last = sorted(int(i) for i in rng.choice(t_len, size=2, replace=False))
    if kind == 0:  # swap: the cells between shift (a short stretch half the time)
        if rng.random() < 0.5:
            last = min(t_len - 1, k + int(rng.geometric(0.1)))
        new[k], new[last] = new[last], new[k]
    elif kind == 1:  # reverse a stretch (short ones more often)
        last = min(t_len - 1, k + 1 + int(rng.geometric(0.15)))
        new[k : last + 1] = new[k : last + 1][::-1]
    else:  # a pair of opposite moves (or two stays) becomes another pair, or two stays
        pairs = [i for i in range(k + 1, t_len) if _pairs(new[k], new[i])]
        if not pairs:
            new[k], new[last] = new[last], new[k]
            return new
        last = pairs[int(rng.integers(len(pairs)))]
        choices = [(d, _OPPOSITE[d]) for d in range(4)] + [(IDLE, IDLE)]
        a, b = choices[int(rng.integers(len(choices)))]
        if kind == 3 and rng.random() < 0.5:
            a, b = b, a
        new[k], new[last] = a, b
    return new


def _pairs(a: int, b: int) -> bool:
    return (a == IDLE and b == IDLE) or (a != IDLE and b != IDLE and _OPPOSITE[a] == b)


def anneal_route(
    model: Model,
    state: State,
    actions: list[int],
    *,
    seconds: float,
    seed: int = 0,
    t0: float = ANNEAL_T0,
    t1: float = ANNEAL_T1,
    evaluations: int | None = None,
) -> RouteResult:
    """The best plan simulated annealing over the route of `actions` (from `state`) finds in
    `seconds` (or `evaluations` routes): each route scored by `RouteScorer.score`."""
    scorer = RouteScorer(model, state)
    moves = route_moves(model, actions)[: scorer.t_len]
    rng = np.random.default_rng(seed)
    return _anneal(
        scorer,
        moves,
        lambda current: _neighbour(current, rng),
        lambda trial: trial,
        rng,
        "the plan's route does not end on the final cell",
        seconds=seconds,
        evaluations=evaluations,
        t0=t0,
        t1=t1,
    )


def _anneal(
    scorer: RouteScorer,
    start,
    neighbour,
    moves_of,
    rng: np.random.Generator,
    invalid: str,
    *,
    seconds: float,
    evaluations: int | None,
    t0: float,
    t1: float,
) -> RouteResult:
    """Simulated annealing from `start` (a route as `moves_of` reads it) over `neighbour`'s changes
    (None: not valid), each route scored by `scorer`; ValueError(`invalid`) where `start` is not a
    route to L_f."""
    scored = scorer.score(moves_of(start))
    if scored is None:
        raise ValueError(invalid)
    current, current_value = start, scored[0]
    best, best_value, best_slots = start, scored[0], scored[1]
    started = time.perf_counter()
    count = improvements = 0
    while True:
        elapsed = time.perf_counter() - started
        if elapsed > seconds or (evaluations is not None and count >= evaluations):
            break
        share = min(1.0, elapsed / seconds) if evaluations is None else count / max(1, evaluations)
        temperature = t0 * (t1 / t0) ** share
        trial = neighbour(current)
        if trial is None:
            continue
        found = scorer.score(moves_of(trial))
        count += 1
        if found is None:
            continue
        value, slots = found
        if value <= current_value or rng.random() < math.exp((current_value - value) / temperature):
            current, current_value = trial, value
            if value < best_value - 1e-9:
                best, best_value, best_slots = trial, value, slots
                improvements += 1
    return RouteResult(scorer.actions(moves_of(best), best_slots), best_value, count, improvements)


# Waypoint tours (`tour_search`): each node's waypoint starts its cell pulled this many cells toward
# the nodes' centroid; the best TOUR_KEEP tours then move one waypoint a cell at a time while G falls.
TOUR_PULLS = (0, 1, 2, 3, 4, 5)
TOUR_KEEP = 6
TOUR_MAX_DWELL = 4  # slots a tour may stay at a waypoint
_STEPS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _patterns(model: Model) -> list[tuple[int, ...]]:
    """Visiting patterns: the cyclic orders of the nodes (`tours._orders`), and for up to 4 nodes
    the cycles of M + 1 visits with each node at least once and never the same twice in a row
    (one node visited twice per cycle: a b c b), each cycle once (up to rotation)."""
    from planner.search.tours import _orders  # tours imports the corridor search; only here

    found = list(_orders(model))
    m = model.num_nodes
    if m in (3, 4):
        cycles = set()
        for seq in itertools.product(range(m), repeat=m + 1):
            if len(set(seq)) < m or any(seq[k] == seq[k - 1] for k in range(m + 1)):
                continue
            rotations = [seq[k:] + seq[:k] for k in range(m + 1)]
            cycles.add(min(rotations))
        found += sorted(cycles)
    return found


def tour_search(
    model: Model, state: State, *, deadline: float | None = None, keep: int = TOUR_KEEP
) -> list[tuple[float, list[int], str, tuple]]:
    """Waypoint tours from `state`, best first: (G, actions, label, (pattern, waypoints,
    stays)). A tour visits one waypoint per node in a pattern (`_patterns`), over and over, then
    heads for L_f in time (`tours.tour_moves`); its schedule is `RouteScorer.score`'s. The `keep`
    best of the pulled tours (`TOUR_PULLS`) then each move one waypoint by a cell, or stay a slot
    more or less at one, while that lowers G."""
    from planner.search.tours import pulled, tour_moves

    scorer = RouteScorer(model, state)
    g = model.grid_size
    cells = [node.cell for node in model.scenario.nodes]
    centre = np.mean(np.array(cells, dtype=float), axis=0)

    seen: dict[tuple, tuple[float, list[int], list[list[int]]] | None] = {}

    def scored(pattern: tuple[int, ...], points: tuple[tuple[int, int], ...], dwells: tuple[int, ...]):
        key = (pattern, points, dwells)
        if key not in seen:
            # a waypoint given 1 + d times: the UAV stays there d slots (tour_moves advances once a slot)
            waypoints = [points[j] for j in pattern for _ in range(1 + dwells[j])]
            moves = tour_moves(model, state, waypoints)
            moves = moves + [IDLE] * (scorer.t_len - len(moves))
            found = scorer.score(moves)
            seen[key] = None if found is None else (found[0], moves, found[1])
        return seen[key]

    def expired() -> bool:
        return deadline is not None and time.perf_counter() > deadline

    m = model.num_nodes
    ranked = []
    for pattern in _patterns(model):
        for pull in TOUR_PULLS:
            points = tuple(pulled(c, centre, pull) for c in cells)
            found = scored(pattern, points, (0,) * m)
            if found is not None:
                ranked.append((found[0], pattern, points, (0,) * m))
            if expired():
                break
    ranked = sorted(set(ranked))[:keep]
    tours, done = [], set()
    for value, pattern, points, dwells in ranked:
        improved = True
        while improved and not expired():
            improved = False
            trials = []
            for j in range(m):
                for dx, dy in _STEPS:
                    x, y = points[j][0] + dx, points[j][1] + dy
                    if 0 <= x < g and 0 <= y < g:
                        trials.append((points[:j] + ((x, y),) + points[j + 1 :], dwells))
                for d in (dwells[j] - 1, dwells[j] + 1):
                    if 0 <= d <= TOUR_MAX_DWELL:
                        trials.append((points, dwells[:j] + (d,) + dwells[j + 1 :]))
            for trial_points, trial_dwells in trials:
                found = scored(pattern, trial_points, trial_dwells)
                if found is not None and found[0] < value - 1e-9:
                    value, points, dwells, improved = found[0], trial_points, trial_dwells, True
        if (pattern, points, dwells) in done:
            continue
        done.add((pattern, points, dwells))
        _, moves, slots = seen[(pattern, points, dwells)]
        label = (
            "waypoint tour "
            + "-".join(str(j + 1) for j in pattern)
            + " at "
            + " ".join(f"{list(points[j])}" + (f" (+{dwells[j]})" if dwells[j] else "") for j in range(m))
        )
        tours.append((value, scorer.actions(moves, slots), label, (pattern, points, dwells)))
    tours.sort(key=lambda t: t[0])
    return tours


# Waypoint annealing (`anneal_waypoints`): the temperature falls from WAYPOINT_T0 to ANNEAL_T1, and
# a repeated or cut stretch spans 2..WAYPOINT_STRETCH - 1 waypoints (a cycle of scenario 4: 2-4).
WAYPOINT_T0 = 4.0
WAYPOINT_STRETCH = 5
_STEP_MOVE = {step: MOVE_DELTAS.index(step) for step in _STEPS}


@dataclass
class Waypoint:
    cell: tuple[int, int]
    stay: int  # slots the UAV stays here before it leaves
    x_first: bool  # the way here: the x leg first, then the y leg (else y first)


def plan_waypoints(model: Model, state: State, actions: list[int]) -> list[Waypoint]:
    """A plan's route from `state` as waypoints: its start, every cell where it turns or stays, and
    L_f (each leg between two a straight line, so `waypoint_moves` flies the same cells)."""
    scorer = RouteScorer(model, state)
    route = scorer.cells(route_moves(model, actions)[: scorer.t_len])
    if route is None:
        raise ValueError("the plan's route does not end on the final cell")
    g = model.grid_size
    cells = [(int(c) // g, int(c) % g) for c in route]
    arrival = next(k for k in range(len(cells)) if cells[k:] == [cells[-1]] * (len(cells) - k))
    points = [Waypoint(cells[0], 0, True)]
    heading = None
    for k in range(1, arrival + 1):
        a, b = cells[k - 1], cells[k]
        step = (b[0] - a[0], b[1] - a[1])
        if step == (0, 0) or (heading is not None and step != heading):
            if points[-1].cell != a or (step == (0, 0) and heading is not None):
                points.append(Waypoint(a, 0, True))
            points[-1].stay += step == (0, 0)
        heading = None if step == (0, 0) else step
    if points[-1].cell != cells[-1]:
        points.append(Waypoint(cells[-1], 0, True))
    return points


def waypoint_moves(points: list[Waypoint]) -> list[int]:
    """The moves that fly `points` in turn (each leg its x and y legs in the order it names), staying
    at each as it says (no stays at the last: the UAV has arrived)."""
    moves: list[int] = []
    for k in range(1, len(points)):
        moves += [IDLE] * points[k - 1].stay
        (x, y), (bx, by) = points[k - 1].cell, points[k].cell
        legs = [((1 if bx > x else -1, 0), abs(bx - x)), ((0, 1 if by > y else -1), abs(by - y))]
        for step, count in legs if points[k].x_first else legs[::-1]:
            moves += [_STEP_MOVE[step]] * count
    return moves


def _waypoint_neighbour(points: list[Waypoint], g: int, rng: np.random.Generator) -> list[Waypoint] | None:
    """One random change of the waypoints (the first and the last stay): a waypoint moved a cell,
    inserted next to one, or deleted; a stay more or less, or moved to another waypoint; a leg's
    order turned; a stretch of waypoints repeated (one cycle more) or cut. None where it is not valid."""
    new = [Waypoint(p.cell, p.stay, p.x_first) for p in points]
    inner = len(new) - 2
    if inner < 1:
        return None
    i = 1 + int(rng.integers(inner))
    kind = int(rng.integers(8))
    dx, dy = _STEPS[int(rng.integers(4))]
    x, y = new[i].cell
    if kind in (0, 1, 7) and not (0 <= x + dx < g and 0 <= y + dy < g):
        return None
    if kind in (0, 1):
        new[i].cell = (x + dx, y + dy)
    elif kind == 2:
        new[i].stay = max(0, new[i].stay + (1 if rng.random() < 0.5 else -1))
    elif kind == 3:
        if new[i].stay == 0:
            return None
        new[i].stay -= 1
        new[1 + int(rng.integers(inner))].stay += 1
    elif kind == 4:
        new[i].x_first = not new[i].x_first
        if rng.random() < 0.5:
            new[i + 1].x_first = not new[i + 1].x_first
    elif kind == 5:
        length = int(rng.integers(2, WAYPOINT_STRETCH))
        if i + length > len(new) - 1:
            return None
        if rng.random() < 0.5:
            copies = [Waypoint(p.cell, p.stay, p.x_first) for p in new[i : i + length]]
            new = new[: i + length] + copies + new[i + length :]
        elif len(new) - length >= 3:
            new = new[:i] + new[i + length :]
        else:
            return None
    elif kind == 6:
        if inner < 2:
            return None
        del new[i]
    else:
        new.insert(i + 1, Waypoint((x + dx, y + dy), 0, bool(rng.random() < 0.5)))
    return new


def _fit(points: list[Waypoint], t_len: int, rng: np.random.Generator) -> list[Waypoint] | None:
    """`points` with stays taken from or given to random inner waypoints until the moves fill the
    t_len slots exactly (None where the legs alone are longer)."""
    inner = list(range(1, len(points) - 1))
    if not inner:
        return None
    length = len(waypoint_moves(points))
    while length > t_len:
        staying = [i for i in inner if points[i].stay > 0]
        if not staying:
            return None
        points[staying[int(rng.integers(len(staying)))]].stay -= 1
        length -= 1
    for _ in range(t_len - length):
        points[inner[int(rng.integers(len(inner)))]].stay += 1
    return points


def anneal_waypoints(
    model: Model,
    state: State,
    points: list[Waypoint],
    *,
    seconds: float,
    seed: int = 0,
    evaluations: int | None = None,
) -> RouteResult:
    """Simulated annealing over a route given as waypoints (`plan_waypoints`, of this plan or of
    another horizon's: the stays are fitted to this one), each route scored by `RouteScorer.score`.
    Coarser than `anneal_route`'s moves: a corner moved keeps both legs straight, and a stretch of
    waypoints repeated or cut is a cycle among the nodes more or less (paper-4-tau90 503.67 -> 499.67
    in 60 s)."""
    scorer = RouteScorer(model, state)
    rng = np.random.default_rng(seed)
    invalid = "the waypoints do not make a route to the final cell in tau slots"
    start = _fit([Waypoint(p.cell, p.stay, p.x_first) for p in points], scorer.t_len, rng)
    if start is None:
        raise ValueError(invalid)

    def neighbour(current: list[Waypoint]) -> list[Waypoint] | None:
        trial = _waypoint_neighbour(current, model.grid_size, rng)
        return None if trial is None else _fit(trial, scorer.t_len, rng)

    return _anneal(
        scorer,
        start,
        neighbour,
        waypoint_moves,
        rng,
        invalid,
        seconds=seconds,
        evaluations=evaluations,
        t0=WAYPOINT_T0,
        t1=ANNEAL_T1,
    )
