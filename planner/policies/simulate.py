"""Replaying an action sequence in the twin: the per-slot trace behind `planner simulate`."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from twin.model import MOVES, InfeasibleAction, Model, State


class ActionsFileError(ValueError):
    """An actions file that cannot be read: the message names the file and the entry."""


@dataclass(frozen=True)
class SlotRecord:
    """One slot of a trace: the state at the beginning of slot n, the action taken, its cost c(n)."""

    slot: int
    cell: list[int]
    aoi: list[int]
    battery: list[int]
    slack: int
    action: list  # [move, node], the --actions format
    cost: float


@dataclass(frozen=True)
class Trace:
    sum_aoi: float
    slots: list[SlotRecord]
    final_cell: list[int]

    def to_json(self) -> dict:
        return {
            "sum_aoi": self.sum_aoi,
            "slots": [asdict(s) for s in self.slots],
            "final_cell": self.final_cell,
        }


def parse_actions(model: Model, pairs: object, source: str = "<actions>") -> list[int]:
    """A JSON list of [move, node] pairs (move in N S E W I, node 0..M) as action integers."""
    if not isinstance(pairs, list):
        raise ActionsFileError(f"{source}: expected a JSON list of [move, node] pairs")
    actions = []
    for i, pair in enumerate(pairs):
        where = f"{source}: entry {i} (slot {i + 1})"
        if not (isinstance(pair, list) and len(pair) == 2):
            raise ActionsFileError(f"{where}: expected a [move, node] pair, got {pair!r}")
        move, node = pair
        if move not in MOVES:
            raise ActionsFileError(f"{where}: move {move!r} is not one of {' '.join(MOVES)}")
        if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node <= model.num_nodes:
            raise ActionsFileError(
                f"{where}: node {node!r} is not an integer in 0..{model.num_nodes} (0 schedules nobody)"
            )
        actions.append(model.encode_action(move, node))
    return actions


def read_json_file(path: Path, where: str):
    """The JSON in `path`, or one ActionsFileError line starting with `where`."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ActionsFileError(f"{where}: cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ActionsFileError(f"{where}: not a text file (not UTF-8)") from None
    except json.JSONDecodeError as exc:
        raise ActionsFileError(f"{where}: not valid JSON: {exc}") from None


def read_actions_file(model: Model, path: str | Path) -> list[int]:
    path = Path(path)
    return parse_actions(model, read_json_file(path, str(path)), str(path))


def simulate(model: Model, actions: list[int], state: State | None = None) -> Trace:
    """Apply `actions` slot by slot (checked) and trace every slot up to tau.

    A sequence that stops once the UAV has arrived is completed with (I, 0), the only action left;
    one that stops earlier, or runs past tau, is an error.
    """
    if len(actions) > model.tau:
        raise InfeasibleAction(f"{len(actions)} actions for tau = {model.tau} slots")
    state = state or model.initial_state()
    records, states = [], [state]
    for i in range(model.tau):
        if i < len(actions):
            action = actions[i]
        elif model.arrived(state):
            action = model.encode_action("I", 0)
        else:
            raise InfeasibleAction(
                f"slot {state.slot}: the actions end here, but the UAV is at "
                f"{list(state.cell)}, not at the final cell "
                f"{list(model.scenario.final)}, with {model.tau - i} slots left"
            )
        nxt, cost = model.step(state, action)
        records.append(
            SlotRecord(
                slot=state.slot,
                cell=list(state.cell),
                aoi=list(state.aoi),
                battery=list(state.battery),
                slack=model.slack(state),
                action=model.action_label(action),
                cost=cost,
            )
        )
        state = nxt
        states.append(state)
    return Trace(sum_aoi=model.sum_aoi_of_states(states), slots=records, final_cell=list(state.cell))


def actions_as_pairs(model: Model, actions: list[int]) -> list[list]:
    return [model.action_label(a) for a in actions]
