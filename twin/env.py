"""The twin as a Gymnasium environment: one UAV mission of the paper's model, one slot per step.

`AoIEnv` is registered as `twin/AoI-v0` when `twin` is imported. Its docstring is its spec.
`observation_space(model)` and `encode_observation(model, state)` give the observation encoding
(version `OBS_VERSION`) that `twin.batched.BatchedAoIEnv` shares.
"""

from __future__ import annotations

import operator
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from twin.model import IDLE, MOVES, InfeasibleAction, Model, State
from twin.scenario import DEFAULT_SCENARIO, Scenario, load_scenario

# Observation layout [x, y, slack, A_1..A_M, e_1..e_M] as raw integers; bump on any change.
OBS_VERSION = 1


def observation_space(model: Model) -> spaces.Box:
    """The Box of observations [x, y, slack, A_1..A_M, e_1..e_M], float32, with exact bounds."""
    g, m = model.grid_size, model.num_nodes
    low = np.concatenate([[0, 0, 0], np.ones(m), np.zeros(m)]).astype(np.float32)
    high = np.concatenate([[g - 1, g - 1, model.tau], model.aoi_max, model.battery_max])
    return spaces.Box(low=low, high=high.astype(np.float32), dtype=np.float32)


def encode_observation(model: Model, state: State) -> np.ndarray:
    """The observation of `state`: [x, y, slack t_u(n), A_1..A_M, e_1..e_M] as float32."""
    return np.array((*state.cell, model.slack(state), *state.aoi, *state.battery), dtype=np.float32)


class FeasibleActions(spaces.Discrete):
    """Discrete(5 (M + 1)) whose `sample()` without a mask draws from A(s(n)) of the current state.

    `feasible` returns the int8 action mask of the environment's current state.
    """

    def __init__(self, n: int, feasible):
        super().__init__(n)
        self._feasible = feasible

    def sample(self, mask: np.ndarray | None = None, probability: np.ndarray | None = None) -> np.int64:
        if mask is None and probability is None:
            mask = self._feasible()
        return super().sample(mask=mask, probability=probability)


class AoIEnv(gym.Env[np.ndarray, int]):
    """
    ## Description

    One mission of the model of Abd-Elmagid et al., "Deep Reinforcement Learning for Minimizing
    Age-of-Information in UAV-assisted Networks" (Globecom 2019), as made exact by docs/model.md. A UAV
    flies over a `G x G` grid from `L_i` to `L_f` in `tau` slots. In each slot it schedules at most
    one ground node to send a status update, paid from that node's battery (eqs. 3-5), then moves
    one cell. The goal is the least weighted sum-AoI `G = sum_n c(n)` (eq. 7). One step is one slot.

    ## Action Space

    `Discrete(5 * (M + 1))`: the action `move * (M + 1) + node`, `move` in N S E W I = 0..4 (eq. 2)
    and `node` in 0..M (0: schedule nobody), as `Model.encode_action` builds it. Only the actions of
    A(s(n)) are feasible: `info["action_mask"]` (int8, 1 = feasible) gives them, and stepping any
    other action raises `twin.model.InfeasibleAction`, as a mission planner must never take one.
    Without a mask, `action_space.sample()` draws uniformly from the feasible actions of the current
    state, so `check_env` and random agents only ever take feasible ones.

    ## Observation Space

    A float32 `ndarray` of shape `(3 + 2M,)` holding raw integers, as the authors' code does
    (observation version `OBS_VERSION = 1`):

    | Num        | Observation                                   | Min | Max         |
    |------------|-----------------------------------------------|-----|-------------|
    | 0          | x: the UAV's cell index, east                 | 0   | G - 1       |
    | 1          | y: the UAV's cell index, north                | 0   | G - 1       |
    | 2          | slack t_u(n) = (tau - n + 1) - D(L_u(n))      | 0   | tau         |
    | 3 .. 2+M   | A_m(n): AoI of node m                         | 1   | A_max,m     |
    | 3+M .. 2+2M| e_m(n): battery of node m, quanta             | 0   | e_max,m     |

    ## Rewards

    `-c(n)`, the negated cost of the slot: `c(n) = sum_m lambda_m A_m(n)`, the AoI before this
    slot's update (eq. 7). On the step that reaches `L_f` the reward also carries
    `-Model.tail_cost` of the next state, the cost of the remaining slots up to `tau`, which is
    fixed once the UAV has arrived (see Episode End). The undiscounted return is exactly `-G`.

    ## Starting State

    `s(1)`: the UAV at `L_i`, every `A_m = initial_aoi` (1), every battery full. `reset` accepts
    `options={"state": twin.model.State(...)}` to start from another valid state instead (a
    replanning point); at `L_f` in a slot `n >= 2` only `(I, 0)` is then feasible.

    ## Episode End

    Termination when the UAV reaches `L_f` (the paper's terminal case 1, docs/model.md "Arrival ends
    data collection"); masked moves make every episode end there, at slot `tau` at the latest.
    Running on to `tau` would only add slots where the UAV stays and schedules nobody, with a
    deterministic cost, so ending at arrival and paying that cost at once is a documented
    equivalent of the paper's episode: the return is still `-G`. After termination the mask is all
    zeros and every action raises. Truncation never happens (`truncated` is always False).

    ## Arguments

    ```python
    >>> import gymnasium, twin
    >>> env = gymnasium.make("twin/AoI-v0", scenario="paper-2")
    >>> obs, info = env.reset(seed=0)
    >>> obs
    array([0., 5., 6., 1., 1., 5., 5.], dtype=float32)
    >>> sorted(info)
    ['action_mask', 'slot']

    ```

    | Parameter     | Type                  | Default     | Description                                      |
    |---------------|-----------------------|-------------|--------------------------------------------------|
    | `scenario`    | **str** or `Scenario` | `"paper-2"` | a preset name, a YAML scenario path, a Scenario  |
    | `render_mode` | **str** or None       | None        | `"ansi"`: `render()` returns the grid as text    |

    `info` holds `action_mask` (int8, length `5 (M + 1)`) and `slot` (n of the returned state).

    ## Version History

    * v0: Initial version, observation version 1.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}
    action_space: FeasibleActions  # type: ignore[assignment]  # a Discrete that samples under the mask
    # The current state, as the hot path of `step` reads it.
    _slot: int
    _cell: int
    _aoi: list[int]
    _battery: list[int]
    _mask: np.ndarray

    def __init__(self, scenario: str | Scenario = DEFAULT_SCENARIO, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.model = model = Model(load_scenario(scenario))
        m = model.num_nodes
        self.observation_space = observation_space(model)
        self.action_space = FeasibleActions(model.num_actions, self._current_mask)

        # The model's tables as nested Python lists: indexing them is the hot path of `step`.
        self._tau = model.tau
        self._final = model.final_index
        self._grid_size = model.grid_size
        self._num_actions = model.num_actions
        self._weights = tuple(float(w) for w in model.weights)
        self._aoi_max = tuple(int(a) for a in model.aoi_max)
        self._decode = [model.decode_action(a) for a in range(model.num_actions)]
        self._next_cell = model.next_cell.tolist()
        self._quanta = model.transmit_quanta.tolist()
        self._distance = model.distance_to_final.tolist()
        self._run_total = model.aoi_run_total.tolist()
        # Bit v of move_code[n][cell] says whether move v is feasible at slot n (eq. 2 and slack).
        move_bits = 1 << np.arange(len(MOVES))
        self._move_code = (model.move_feasible * move_bits).sum(axis=2).tolist()
        self._masks: dict[int, np.ndarray] = {}
        self._no_actions = np.zeros(model.num_actions, dtype=np.int8)
        self._no_actions.flags.writeable = False
        self._node_bits = tuple(1 << (len(MOVES) + j) for j in range(m))

        self._set_state(model.initial_state())

    @property
    def state(self) -> State:
        """s(n), the state the next step acts in."""
        g = self._grid_size
        return State(
            slot=self._slot,
            cell=(self._cell // g, self._cell % g),
            aoi=tuple(self._aoi),
            battery=tuple(self._battery),
        )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(set(options) - {"state"})
        if unknown:
            raise ValueError(f"unknown reset options {unknown}: the only option is 'state'")
        state = options.get("state", self.model.initial_state())
        reason = self._invalid_state(state)
        if reason is not None:
            raise ValueError(f"reset state {state}: {reason}")
        self._set_state(state)
        return self._observation(), {"action_mask": self._mask.copy(), "slot": self._slot}

    def step(self, action: int):
        action = operator.index(action)
        if not (0 <= action < self._num_actions and self._mask[action]):
            raise InfeasibleAction(self._why_infeasible(action))
        move, node = self._decode[action]
        slot, cell, aoi, battery = self._slot, self._cell, self._aoi, self._battery

        cost = 0.0
        for w, a in zip(self._weights, aoi):  # eq. (7): c(n) before this slot's update
            cost += w * a
        # eq. (6): every AoI ages, capped at A_max; the scheduled node's resets to 1 below.
        aoi = [a + 1 if a < a_max else a_max for a, a_max in zip(aoi, self._aoi_max)]
        if node:
            aoi[node - 1] = 1
            battery[node - 1] -= self._quanta[cell][node - 1]  # eq. (5), sent before the move
        cell = self._next_cell[cell][move]  # eq. (2)
        slot += 1
        self._slot, self._cell, self._aoi = slot, cell, aoi

        # Masked moves put every slot n > tau at L_f, so arrival is the only way an episode ends.
        terminated = cell == self._final
        if terminated:
            remaining = self._tau - slot + 1
            tail = 0.0
            for w, run, a in zip(self._weights, self._run_total, aoi):  # Model.tail_cost's order
                tail += w * run[a][remaining]
            cost = cost + tail
            self._over = True
            self._mask = self._no_actions
        else:
            self._mask = self._mask_at(slot, cell, battery)
        obs = self._observation()
        return obs, -cost, terminated, False, {"action_mask": self._mask.copy(), "slot": slot}

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        g, model = self._grid_size, self.model
        marks = {model.scenario.final: "F"}
        marks.update({node.cell: str(j + 1)[-1] for j, node in enumerate(model.scenario.nodes)})
        marks[self.state.cell] = "U"
        rows = ["".join(marks.get((x, y), ".") for x in range(g)) for y in reversed(range(g))]
        state = self.state
        rows.append(
            f"slot {state.slot}/{self._tau}  slack {model.slack(state)}  "
            f"aoi {list(state.aoi)}  battery {list(state.battery)}"
        )
        return "\n".join(rows) + "\n"

    def _current_mask(self) -> np.ndarray:
        return self._mask

    def _set_state(self, state: State) -> None:
        model = self.model
        self._slot = state.slot
        self._cell = model.cell_index(state.cell)
        self._aoi = list(state.aoi)
        self._battery = list(state.battery)
        self._over = False
        if model.arrived(state):
            self._mask = self._mask_code(1 << IDLE)
        else:
            self._mask = self._mask_at(self._slot, self._cell, self._battery)

    def _mask_at(self, slot: int, cell: int, battery: list[int]) -> np.ndarray:
        """A(s(n)) away from L_f: feasible moves times affordable nodes (e_m >= e_T,m at L_u(n))."""
        code = self._move_code[slot][cell]
        for e, q, bit in zip(battery, self._quanta[cell], self._node_bits):
            if e >= q:
                code |= bit
        return self._mask_code(code)

    def _mask_code(self, code: int) -> np.ndarray:
        """The int8 mask of a code: bits 0..4 feasible moves, bit 5 + j node j + 1 affordable."""
        mask = self._masks.get(code)
        if mask is None:
            moves = [(code >> v) & 1 for v in range(len(MOVES))]
            nodes = [1] + [(code >> (len(MOVES) + j)) & 1 for j in range(self.model.num_nodes)]
            mask = np.outer(moves, nodes).astype(np.int8).reshape(-1)
            mask.flags.writeable = False
            self._masks[code] = mask
        return mask

    def _observation(self) -> np.ndarray:
        g, cell = self._grid_size, self._cell
        slack = self._tau - self._slot + 1 - self._distance[cell]
        return np.array((cell // g, cell % g, slack, *self._aoi, *self._battery), dtype=np.float32)

    def _why_infeasible(self, action: int) -> str:
        if self._over:
            return f"slot {self._slot}: the episode is over (the UAV is at the final cell); call reset()"
        return f"slot {self._slot}: {self.model.why_infeasible(self.state, action)}"

    def _invalid_state(self, state: Any) -> str | None:
        """None if `state` is a state an episode can be in, else why not."""
        model = self.model
        if not isinstance(state, State):
            return "expected a twin.model.State"
        if not 1 <= state.slot <= model.tau:
            return f"slot must be in 1..tau = {model.tau}"
        g = model.grid_size
        if len(state.cell) != 2 or not all(0 <= c < g for c in state.cell):
            return f"cell must be inside the {g} x {g} grid"
        m = model.num_nodes
        if len(state.aoi) != m or len(state.battery) != m:
            return f"aoi and battery need one value per node ({m})"
        if not all(1 <= a <= a_max for a, a_max in zip(state.aoi, self._aoi_max)):
            return f"each AoI must be in 1..A_max = {list(self._aoi_max)}"
        if not all(0 <= e <= e_max for e, e_max in zip(state.battery, model.battery_max)):
            return f"each battery must be in 0..e_max = {model.battery_max.tolist()}"
        if model.slack(state) < 0:
            return "the final cell is out of reach in the slots left (negative slack)"
        return None
