"""Seeds from a neighbouring horizon: a plan for tau' made into routes for tau = tau' + d.

The long plans of scenario 4 cycle among the nodes, so a plan's route for tau' holds closed segments
(the UAV in the same cell at slots i and i + |d|). For d > 0 one of them is flown twice (or the UAV
hovers |d| slots in one cell); for d < 0 one is cut out. Either way every move stays feasible: the
slots left to L_f change by exactly d wherever the route's slots do. The schedule of the new route is
the old one's (the repeated segment's updates again), with what a battery cannot pay dropped
(`drop_overspent`), then re-solved on the route (`schedule_on_route`) and polished by the caller.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from planner.search.lagrange import drop_overspent
from planner.search.local import route_cells
from twin.model import IDLE, InfeasibleAction, Model


@dataclass(frozen=True)
class Retimed:
    actions: list[int]  # a feasible plan for the new horizon
    kind: str  # "twice" (route[i..i+d] flown twice), "hover" (d slots in route[i]) or "cut"
    index: int  # i: the segment starts at slot i + 1
    length: int  # |d|

    def describe(self) -> str:
        first, last = self.index + 1, self.index + self.length
        if self.kind == "hover":
            return f"hover {self.length} slots at slot {first}"
        return f"slots {first}-{last} " + ("flown twice" if self.kind == "twice" else "cut")


def retimed_routes(model: Model, source: Model, actions: list[int]) -> Iterator[Retimed]:
    """Plans for `model` (horizon tau) from `actions`, a plan for `source` (the same field, horizon
    tau'), each feasible (unpaid updates dropped)."""
    d = model.tau - source.tau
    root = source.initial_state()
    route = route_cells(source, root, actions)  # route[t]: the cell at slot t + 1
    arrival = next((t for t in range(1, len(route)) if route[t] == source.final_index), len(route) - 1)
    idle = IDLE * (model.num_nodes + 1)
    made: list[tuple[list[int], str, int]] = []
    if d > 0:
        for i in range(arrival - d + 1):
            if route[i] == route[i + d]:
                made.append((actions[: i + d] + actions[i : i + d] + actions[i + d :], "twice", i))
        for i in range(1, arrival):  # hover d slots in the cell of slot i + 1, sending nothing
            made.append((actions[:i] + [idle] * d + actions[i:], "hover", i))
    elif d < 0:
        for i in range(arrival + d + 1):
            if route[i] == route[i - d]:
                made.append((actions[:i] + actions[i - d :], "cut", i))
    for plan, kind, i in made:
        try:
            feasible = drop_overspent(model, model.initial_state(), model.complete(plan[: model.tau]))
        except InfeasibleAction:  # a move the twin refuses (the argument above says never): skipped
            continue
        yield Retimed(feasible, kind, i, abs(d))
