"""Deep Q-learning for the twin: the paper's learner (Section III, Algorithm 1), made exact.

A Q-network estimates the cost-to-go Q(s, a) of every action; the UAV takes the feasible action of
least cost. We minimise cost with gamma = 1 over the finite horizon, as the paper: the slot is part
of the state (through the slack) and every episode ends by slot tau, so the undiscounted sum is
finite and nothing follows a terminal step. On top of the paper's learner (replay memory,
epsilon-greedy exploration, a target network) come Double DQN, n-step targets that stop before an
exploring action, and action masking wherever an action is chosen: the exploring action, the
greedy action, and the min over next actions in the target.

`DQNConfig` holds the hyperparameters (named sets in `planner/learning/presets.py`), `td_target` and
`Learner.update` are the learner's core, `DQNPolicy` plays a trained network in the twin.
"""

from __future__ import annotations

import copy
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import nn

from planner.learning.checkpoint import CheckpointError, check_scenario, load_checkpoint, shipped_path
from twin.env import encode_observation, observation_space
from twin.model import Model, State
from twin.scenario import Scenario, load_scenario

INIT_CHOICES = ("torch", "tf_agents")
# Pre-training steps between checks that the greedy policy plays the demonstration (one episode).
PRETRAIN_CHECK_STEPS = 500
"""DQNConfig.init: torch's nn.Linear default, or TF-Agents' QNetwork's (the authors' learner)"""


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of one training run; `planner/learning/presets.py` names the tested sets."""

    total_steps: int = 200_000
    """environment steps (transitions) of the whole run"""
    num_envs: int = 64
    """episodes stepped in parallel by the batched environment"""
    hidden_sizes: tuple[int, ...] = (200,)
    """units of each fully connected hidden layer (the paper: one layer of 200)"""
    learning_rate: float = 3e-3
    """Adam step size"""
    batch_size: int = 200
    """transitions sampled from the replay memory per gradient step"""
    buffer_size: int = 100_000
    """replay memory capacity, in transitions"""
    learning_starts: int = 1_000
    """transitions collected with random feasible actions before the first gradient step"""
    env_steps_per_gradient_step: int = 8
    """transitions collected per gradient step"""
    gamma: float = 1.0
    """discount factor; 1 over the finite horizon, as the paper"""
    n_step: int = 3
    """slots summed before bootstrapping: the target is n costs plus gamma^n min Q (1: the paper)"""
    n_step_greedy_only: bool = True
    """end an n-step sum before a later exploring action, so it follows the greedy policy only"""
    epsilon_start: float = 0.1
    """exploration probability when learning starts"""
    epsilon_end: float = 0.1
    """exploration probability after the decay"""
    exploration_fraction: float = 0.0
    """fraction of total_steps over which epsilon decays linearly (0: epsilon_end throughout)"""
    target_update_interval: int = 1
    """gradient steps between target network updates"""
    target_tau: float = 0.03
    """weight of the online network in each target update (1: a copy)"""
    double_dqn: bool = True
    """choose the next action with the online network, value it with the target network"""
    normalize_obs: bool = True
    """divide observations by their known bounds (G - 1, tau, A_max, e_max); the paper: raw"""
    normalize_cost: bool = True
    """divide slot costs by the largest slot cost sum_m lambda_m A_max,m; the paper: raw"""
    huber: bool = True
    """Huber (smooth L1) loss instead of the squared error"""
    init: str = "torch"
    """initial weights: "torch" (nn.Linear's default) or "tf_agents" (TF-Agents' QNetwork's)"""
    max_grad_norm: float = 10.0
    """clip the gradient to this norm (0: no clipping)"""
    eval_interval: int = 4_000
    """environment steps between greedy evaluations of G"""
    checkpoint_interval: int = 100_000
    """environment steps between resumable checkpoints"""
    stop_at_optimum: bool = True
    """stop as soon as the greedy G equals a proven optimum"""
    torch_threads: int = 1
    """CPU threads for torch (small networks run fastest on one)"""
    demo: str = ""
    """a demonstration kept whole beside the replay memory (DQfD): "" none, "auto" (`solve_auto`'s
    plan in its deterministic budget) or the path of a plan JSON ([move, node] pairs)"""
    demo_margin: float = 1.0
    """l(a_E, a) of the large-margin loss J_E, in cost units: how far below every other feasible
    action's Q the demonstrated action's must lie"""
    demo_weight: float = 1.0
    """weight of J_E next to the TD losses"""
    demo_n_step: int = 0
    """slots summed on the demonstration's transitions before bootstrapping (0: to the plan's end,
    its exact cost-to-go)"""
    demo_pretrain_steps: int = 0
    """gradient steps on the demonstration alone before the first environment step (DQfD's
    pre-training: the greedy policy starts near the plan, exploration then starts around it)"""

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, data: dict) -> DQNConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise CheckpointError(f"unknown hyperparameters {unknown}")
        values = dict(data)
        if "hidden_sizes" in values:
            values["hidden_sizes"] = tuple(values["hidden_sizes"])
        return cls(**values)


def observation_scale(model: Model, normalize: bool) -> np.ndarray:
    """Per-feature divisors of the observation: its known upper bounds (at least 1), or ones."""
    high = observation_space(model).high
    return np.maximum(high, 1.0) if normalize else np.ones_like(high)


def cost_unit(model: Model, config: DQNConfig) -> float:
    """What one unit of Q is worth in G: slot costs are divided by it in training."""
    return float(np.dot(model.weights, model.aoi_max)) if config.normalize_cost else 1.0


class QNetwork(nn.Module):
    """Observation -> Q(s, a) of every action: the cost-to-go, in cost units."""

    def __init__(self, obs_scale: np.ndarray, num_actions: int, hidden_sizes: tuple[int, ...]):
        super().__init__()
        self.register_buffer("obs_scale", torch.as_tensor(obs_scale, dtype=torch.float32))
        layers: list[nn.Module] = []
        width = len(obs_scale)
        for units in hidden_sizes:
            layers += [nn.Linear(width, units), nn.ReLU()]
            width = units
        layers.append(nn.Linear(width, num_actions))
        self.layers = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs / self.obs_scale)


def tf_agents_init_(network: QNetwork) -> None:
    """TF-Agents' QNetwork initialisation, for costs: He truncated normal hidden kernels, zero
    biases, output kernel uniform in +-0.03 and output bias +0.2 (their -0.2 is for rewards)."""
    linears = [layer for layer in network.layers if isinstance(layer, nn.Linear)]
    with torch.no_grad():
        for layer in linears[:-1]:
            # variance_scaling(scale 2, fan_in, truncated_normal): the std corrected for the cut at 2
            std = (2.0 / layer.in_features) ** 0.5 / 0.87962566103423978
            nn.init.trunc_normal_(layer.weight, std=std, a=-2 * std, b=2 * std)
            nn.init.zeros_(layer.bias)
        nn.init.uniform_(linears[-1].weight, -0.03, 0.03)
        nn.init.constant_(linears[-1].bias, 0.2)


def build_network(model: Model, config: DQNConfig) -> QNetwork:
    network = QNetwork(observation_scale(model, config.normalize_obs), model.num_actions, config.hidden_sizes)
    if config.init == "tf_agents":
        tf_agents_init_(network)
    elif config.init not in INIT_CHOICES:
        raise ValueError(f"init {config.init!r}: expected one of {', '.join(INIT_CHOICES)}")
    return network


def masked_argmin(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The feasible action of least Q in each row (A(s(n)) is never empty before the end)."""
    return q.masked_fill(~mask, torch.inf).argmin(dim=1)


def td_target(
    online: QNetwork,
    target: QNetwork,
    costs: torch.Tensor,
    next_obs: torch.Tensor,
    next_mask: torch.Tensor,
    dones: torch.Tensor,
    gamma: float | torch.Tensor,
    double_dqn: bool = True,
) -> torch.Tensor:
    """Bellman target of cost minimisation: c + gamma * min over feasible a' of Q(s', a').

    Double DQN: a' is the online network's feasible argmin, valued by the target network; plain
    DQN takes the target network's feasible min. Masked actions are never chosen. A terminal row
    (done = 1) has no next term, whatever its next observation and mask hold. `gamma` may be one
    discount per row (gamma^k after k summed slots).
    """
    with torch.no_grad():
        next_q = target(next_obs)
        chooser = online(next_obs) if double_dqn else next_q
        next_action = masked_argmin(chooser, next_mask | dones.bool()[:, None])
        target_min = next_q.gather(1, next_action[:, None]).squeeze(1)
        # c + gamma (1 - done) min Q in one call; (1 - done) is exactly 0 or 1
        return torch.addcmul(costs, gamma * (1 - dones), target_min)


def clip_grads_(grads: tuple[torch.Tensor, ...], max_norm: float) -> None:
    """nn.utils.clip_grad_norm_'s arithmetic on a list of gradients, in place, in four calls:
    scale by min(1, max_norm / (total 2-norm + 1e-6))."""
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, torch.clamp(max_norm / (total + 1e-6), max=1.0))


def fused_adam_step(optimizer: torch.optim.Adam) -> None:
    """optimizer.step() of a fused Adam over one device without its Python bookkeeping (41 against
    110 us a step measured on this network): the same two kernels on the optimizer's own state,
    so its state_dict (and a checkpoint) is what step() would leave. The first step creates the
    state; any other Adam (AMSGrad, several groups, not fused) takes step()."""
    group = optimizer.param_groups[0]
    states = [optimizer.state[p] for p in group["params"]]
    plain = group["fused"] and not (group["amsgrad"] or group["decoupled_weight_decay"])
    if len(optimizer.param_groups) > 1 or not plain or not all(states):
        optimizer.step()
        return
    steps = [state["step"] for state in states]
    torch._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    torch._fused_adam_(
        group["params"],
        [p.grad for p in group["params"]],
        [state["exp_avg"] for state in states],
        [state["exp_avg_sq"] for state in states],
        [],
        steps,
        amsgrad=False,
        lr=group["lr"],
        beta1=beta1,
        beta2=beta2,
        weight_decay=group["weight_decay"],
        eps=group["eps"],
        maximize=group["maximize"],
        grad_scale=None,
        found_inf=None,
    )


class ReplayMemory:
    """Preallocated ring buffer of transitions (s, a, c, s', A(s'), done, gamma^k), on `device`.

    For an n-step transition c is the sum of the k <= n slot costs and s' the state after them.
    One transition is one row of bytes in a single storage (floats: s, s', c, done, gamma^k; then
    a as int32 and A(s') as bools), so a batch is one index_select, not one gather per field; the
    fields (`obs`, `actions`, ...) are typed views of it.
    """

    _FIELDS = ("obs", "actions", "costs", "next_obs", "next_mask", "dones", "discounts")

    def __init__(self, capacity: int, obs_size: int, num_actions: int, device: torch.device):
        self.capacity = capacity
        self.obs_size, self.num_actions = obs_size, num_actions
        self._action_byte = 4 * (2 * obs_size + 3)  # after the floats
        self._mask_byte = self._action_byte + 4
        width = -(-(self._mask_byte + num_actions) // 4) * 4  # rows of whole floats: views stay aligned
        self.rows = torch.zeros((capacity, width), dtype=torch.uint8, device=device)
        self.position = 0
        self.size = 0

    def fields(self, rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Views of `rows` (the storage or a sample of it) in _FIELDS order; actions as int32."""
        o, a, m = self.obs_size, self._action_byte, self._mask_byte
        floats = rows[:, :a].view(torch.float32)
        return (
            floats[:, :o],
            rows[:, a : a + 4].view(torch.int32)[:, 0],
            floats[:, 2 * o],
            floats[:, o : 2 * o],
            rows[:, m : m + self.num_actions].view(torch.bool),
            floats[:, 2 * o + 1],
            floats[:, 2 * o + 2],
        )

    def __getattr__(self, name: str) -> torch.Tensor:
        if name in ReplayMemory._FIELDS:
            return self.fields(self.rows)[ReplayMemory._FIELDS.index(name)]
        raise AttributeError(name)

    def add(self, *transitions: torch.Tensor) -> None:
        """Store a batch: obs, actions, costs, next_obs, next_mask, dones, discounts (first dim k)."""
        k = transitions[0].shape[0]
        rows = torch.zeros((k, self.rows.shape[1]), dtype=torch.uint8, device=self.rows.device)
        for view, value in zip(self.fields(rows), transitions):
            view.copy_(value)
        end = self.position + k
        if end <= self.capacity:
            self.rows[self.position : end] = rows
        else:
            self.rows[torch.arange(self.position, end, device=self.rows.device) % self.capacity] = rows
        self.position = end % self.capacity
        self.size = min(self.size + k, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        """A uniform batch with replacement, in _FIELDS order (actions int64 for `gather`)."""
        index = torch.randint(0, self.size, (batch_size,), generator=generator, device=self.rows.device)
        obs, actions, *rest = self.fields(self.rows.index_select(0, index))
        return (obs, actions.long(), *rest)

    def state_dict(self) -> dict:
        """The filled part, one tensor per field (actions int64), and the ring position, loadable
        with weights_only=True."""
        filled = dict(zip(self._FIELDS, self.fields(self.rows[: self.size])))
        filled["actions"] = filled["actions"].long()
        return {
            # copies: tensors that view one storage as several dtypes cannot be saved
            **{
                name: view.to("cpu", memory_format=torch.contiguous_format, copy=True)
                for name, view in filled.items()
            },
            "position": self.position,
            "size": self.size,
        }

    def load_state_dict(self, state: dict) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise CheckpointError(
                f"the replay memory holds {size} transitions, more than buffer_size = {self.capacity}"
            )
        for name, view in zip(self._FIELDS, self.fields(self.rows[:size])):
            view.copy_(state[name])
        self.size = size
        self.position = int(state["position"]) % self.capacity


class NStepWindow:
    """The last n batched steps of every env, folded into n-step transitions.

    The transition from s(k) sums the costs of slots k..k+j-1 and bootstraps from s(k+j) with
    gamma^j, where j = n, or less where the episode ends first (the batched env resets an env that
    terminates: the rest of its row belongs to another episode), or, with `greedy_only`, where a
    later action explored: the sum then estimates Q of the greedy policy, not of the exploring one.
    """

    def __init__(self, n: int, gamma: float, greedy_only: bool):
        self.gamma, self.greedy_only = gamma, greedy_only
        self.steps: deque = deque(maxlen=n)

    def push(self, obs, actions, explored, costs, next_obs, next_mask, dones) -> tuple | None:
        """Add one batched step; returns the transitions from the oldest one once n are held."""
        self.steps.append((obs, actions, explored, costs, next_obs, next_mask, dones))
        if len(self.steps) < self.steps.maxlen:
            return None
        first_obs, first_actions, _, total, last_obs, last_mask, done = self.steps[0]
        total, done = total.clone(), done.clone()
        discount = torch.full_like(total, self.gamma)
        summing = done == 0
        for _, _, step_explored, step_costs, step_next_obs, step_next_mask, step_dones in list(self.steps)[
            1:
        ]:
            if self.greedy_only:
                summing &= ~step_explored
            total += torch.where(summing, discount * step_costs, 0.0)
            last_obs = torch.where(summing[:, None], step_next_obs, last_obs)
            last_mask = torch.where(summing[:, None], step_next_mask, last_mask)
            done = torch.where(summing, step_dones, done)
            discount = torch.where(summing, discount * self.gamma, discount)
            summing &= step_dones == 0
        return first_obs, first_actions, total, last_obs, last_mask, done, discount


@dataclass(frozen=True)
class Demonstration:
    """One plan's transitions (s, a_E, c, s', A(s'), done, gamma^k) and A(s), as tensors on a device.

    Kept whole beside the replay memory and used in every gradient step (DQfD: Hester et al. 2018).
    """

    obs: torch.Tensor
    actions: torch.Tensor
    costs: torch.Tensor
    next_obs: torch.Tensor
    next_mask: torch.Tensor
    dones: torch.Tensor
    discounts: torch.Tensor
    mask: torch.Tensor  # A(s): the feasible actions the margin is taken over
    exact: bool  # every row sums to the plan's end (demo_n_step 0): its TD target is its own cost


def demonstration(
    model: Model, actions: list[int], config: DQNConfig, device: torch.device | None = None
) -> Demonstration:
    """The plan's n-step transitions as the batched twin would give them, costs in cost units.

    As in `BatchedAoIEnv` the episode ends at arrival at L_f, whose step also pays the tail cost;
    the plan's actions after it are never taken. `demo_n_step` 0 sums to the end: the target of
    each row is then the plan's own cost-to-go.
    """
    state, unit = model.initial_state(), cost_unit(model, config)
    states, costs = [state], []
    for action in actions:
        state, cost = model.step(state, action)
        arrived = model.arrived(state)
        costs.append((cost + (model.tail_cost(state) if arrived else 0.0)) / unit)
        states.append(state)
        if arrived:
            break
    slots = len(costs)
    n = config.demo_n_step or slots
    rows: dict[str, list] = {
        f: [] for f in ("obs", "costs", "next_obs", "next_mask", "dones", "discounts", "mask")
    }
    for k in range(slots):
        end = min(k + n, slots)
        rows["obs"].append(encode_observation(model, states[k]))
        rows["mask"].append(model.action_mask(states[k]))
        rows["costs"].append(sum(config.gamma**j * costs[k + j] for j in range(end - k)))
        rows["next_obs"].append(encode_observation(model, states[end]))
        rows["next_mask"].append(
            model.action_mask(states[end]) if end < slots else np.ones(model.num_actions, bool)
        )
        rows["dones"].append(float(end == slots))
        rows["discounts"].append(config.gamma ** (end - k))
    device = device or default_device()
    tensors = {name: torch.as_tensor(np.array(value), device=device) for name, value in rows.items()}
    return Demonstration(
        obs=tensors["obs"].float(),
        actions=torch.as_tensor(actions[:slots], dtype=torch.int64, device=device),
        costs=tensors["costs"].float(),
        next_obs=tensors["next_obs"].float(),
        next_mask=tensors["next_mask"].bool(),
        dones=tensors["dones"].float(),
        discounts=tensors["discounts"].float(),
        mask=tensors["mask"].bool(),
        exact=all(rows["dones"]),
    )


def large_margin_loss(
    q: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor, margin: float
) -> torch.Tensor:
    """DQfD's J_E for costs: Q(s, a_E) - min over feasible a of [Q(s, a) - l(a_E, a)], meaned.

    l is `margin` for a != a_E and 0 for a_E, so J_E >= 0, and it is 0 where a_E's cost-to-go lies
    at least `margin` below every other feasible action's: the greedy argmin then takes a_E.
    """
    margins = torch.full_like(q, margin).scatter_(1, actions[:, None], 0.0)
    best = (q - margins).masked_fill(~mask, torch.inf).min(dim=1).values
    return (q.gather(1, actions[:, None]).squeeze(1) - best).mean()


def default_device() -> torch.device:
    """CUDA when present, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class Learner:
    """Online and target Q-networks, their optimiser and the replay memory of one scenario."""

    def __init__(self, model: Model, config: DQNConfig, seed: int, device: torch.device | None = None):
        self.config = config
        self.device = device or default_device()
        torch.manual_seed(seed)
        self.online = build_network(model, config).to(self.device)
        self.target = copy.deepcopy(self.online)
        self.optimizer = torch.optim.Adam(
            self.online.parameters(), lr=config.learning_rate, fused=True
        )  # one kernel for all parameters
        self.memory = ReplayMemory(
            config.buffer_size, len(self.online.obs_scale), model.num_actions, self.device
        )
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        self.cost_unit = cost_unit(model, config)
        self.window = NStepWindow(config.n_step, config.gamma, config.n_step_greedy_only)
        self.gradient_steps = 0
        self.demo: Demonstration | None = None  # set by train() where config.demo names a plan

    def act(self, obs: torch.Tensor, mask: torch.Tensor, epsilon: float) -> tuple[torch.Tensor, torch.Tensor]:
        """epsilon-greedy over A(s(n)): a uniform feasible action with probability epsilon.

        Returns the actions and whether each differs from the greedy one (it explored).
        """
        with torch.no_grad():
            greedy = masked_argmin(self.online(obs), mask)
        noise = torch.rand(mask.shape, generator=self.generator, device=self.device)
        uniform_feasible = noise.masked_fill(~mask, -1.0).argmax(dim=1)
        explore = torch.rand(mask.shape[0], generator=self.generator, device=self.device) < epsilon
        actions = torch.where(explore, uniform_feasible, greedy)
        return actions, actions != greedy

    def observe(self, obs, actions, explored, costs, next_obs, next_mask, dones) -> None:
        """Record one batched step (costs in cost units) as n-step transitions in the memory."""
        transitions = self.window.push(obs, actions, explored, costs, next_obs, next_mask, dones)
        if transitions is not None:
            self.memory.add(*transitions)

    def loss(self, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """The TD loss of a sampled batch: Huber (or squared) error of Q(s, a) to `td_target`."""
        obs, actions, costs, next_obs, next_mask, dones, discounts = batch
        c = self.config
        td = td_target(self.online, self.target, costs, next_obs, next_mask, dones, discounts, c.double_dqn)
        q = self.online(obs).gather(1, actions[:, None]).squeeze(1)
        return nn.functional.smooth_l1_loss(q, td) if c.huber else nn.functional.mse_loss(q, td)

    def update(self) -> torch.Tensor:
        """One gradient step on a sampled batch; returns the loss (a detached scalar tensor).

        The arithmetic of zero_grad, backward, clip_grad_norm_, Adam's step and one lerp_ per
        parameter, in fewer torch calls (here each call costs more than its arithmetic): the
        batch is one index_select, the gradients come from autograd.grad, the clipping, Adam and
        the target update are one foreach or fused call each.
        """
        c = self.config
        loss = self.loss(self.memory.sample(c.batch_size, self.generator))
        if self.demo is not None:
            loss = loss + self.demo_loss()
        self._gradient_step(loss)
        self.gradient_steps += 1
        if self.gradient_steps % c.target_update_interval == 0:
            self._update_target()
        return loss.detach()

    def _gradient_step(self, loss: torch.Tensor) -> None:
        """zero_grad, backward, clip_grad_norm_ and Adam's step in fewer torch calls."""
        params = list(self.online.parameters())
        grads = torch.autograd.grad(loss, params)
        if self.config.max_grad_norm > 0:
            clip_grads_(grads, self.config.max_grad_norm)
        for param, grad in zip(params, grads):
            param.grad = grad
        fused_adam_step(self.optimizer)

    def pretrain(
        self,
        follows: Callable[[], bool] | None = None,
        steps: int | None = None,
        *,
        check_steps: int = PRETRAIN_CHECK_STEPS,
        learning_rate: float | None = None,
        check_on_agreement: bool = False,
    ) -> int:
        """DQfD's pre-training: up to `steps` (default `demo_pretrain_steps`) gradient steps on the
        demonstration's losses, stopping early once `follows()` (checked every `check_steps`) says
        the greedy policy plays the demonstration. `check_on_agreement` asks `follows()` too at any
        step where the greedy action of every demonstrated state is the demonstrated one (read off
        the loss's own forward pass: the network then plays the plan, up to float ties). Adam runs
        at `learning_rate` (default the config's) and goes back to the config's after. Returns the
        steps taken."""
        steps = self.config.demo_pretrain_steps if steps is None else steps
        group = self.optimizer.param_groups[0]
        group["lr"] = self.config.learning_rate if learning_rate is None else learning_rate
        try:
            for step in range(steps):
                loss, q_all = self._demo_losses()
                due = step % check_steps == 0 and step > 0
                if check_on_agreement and not due:
                    due = bool(torch.equal(masked_argmin(q_all.detach(), self.demo.mask), self.demo.actions))
                if follows is not None and due and follows():
                    return step
                self._gradient_step(loss)
                self._update_target()
            return steps
        finally:
            group["lr"] = self.config.learning_rate

    def demo_loss(self) -> torch.Tensor:
        """DQfD's terms on the whole demonstration: its n-step TD loss plus demo_weight x J_E."""
        return self._demo_losses()[0]

    def _demo_losses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(demo_loss, Q of every action at the demonstration's states)."""
        c, d = self.config, self.demo
        assert d is not None
        if d.exact:  # every row sums to the plan's end: the target is its cost-to-go, no bootstrap
            td = d.costs
        else:
            td = td_target(
                self.online, self.target, d.costs, d.next_obs, d.next_mask, d.dones, d.discounts, c.double_dqn
            )
        q_all = self.online(d.obs)
        q = q_all.gather(1, d.actions[:, None]).squeeze(1)
        td_loss = nn.functional.smooth_l1_loss(q, td) if c.huber else nn.functional.mse_loss(q, td)
        return td_loss + c.demo_weight * large_margin_loss(q_all, d.actions, d.mask, c.demo_margin), q_all

    def _update_target(self) -> None:
        """Polyak averaging: target <- target + target_tau (online - target); 1 copies."""
        with torch.no_grad():
            torch._foreach_lerp_(
                list(self.target.parameters()), list(self.online.parameters()), self.config.target_tau
            )

    def state_dict(self) -> dict:
        """Everything training needs to go on, loadable with weights_only=True."""
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "memory": self.memory.state_dict(),
            "generator": self.generator.get_state(),
            "gradient_steps": self.gradient_steps,
        }

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.memory.load_state_dict(state["memory"])
        self.generator.set_state(state["generator"])
        self.gradient_steps = int(state["gradient_steps"])


def greedy_action(network: QNetwork, model: Model, state: State) -> int:
    """The feasible action of least Q at `state`."""
    device = network.obs_scale.device
    with torch.no_grad():
        q = network(torch.from_numpy(encode_observation(model, state)).to(device)[None])
        mask = torch.from_numpy(model.action_mask(state)).to(device)[None]
        return int(masked_argmin(q, mask)[0])


def greedy_episode(network: QNetwork, model: Model) -> tuple[float, list[int]]:
    """One deterministic episode of the greedy policy in the scalar twin: (G, its tau actions)."""
    state = model.initial_state()
    states, actions = [state], []
    while not model.done(state):
        action = greedy_action(network, model, state)
        state, _ = model.step(state, action)  # checked: a masked choice that is infeasible is a bug
        states.append(state)
        actions.append(action)
    return model.sum_aoi_of_states(states), actions


class DQNPolicy:
    """The greedy policy of a trained Q-network (name "dqn"): the feasible action of least Q."""

    name = "dqn"

    def __init__(self, network: QNetwork, metadata: dict):
        self.network = network.eval()
        self.metadata = metadata
        self._model: Model | None = None

    @classmethod
    def from_checkpoint(cls, path, scenario: Scenario | None = None) -> DQNPolicy:
        """Weights + JSON metadata; a CheckpointError for a scenario they were not trained for."""
        state_dict, metadata = load_checkpoint(path)
        if scenario is not None:
            check_scenario(metadata, scenario, metadata["path"])
        config = DQNConfig.from_json(metadata["config"])
        try:
            network = QNetwork(
                state_dict["obs_scale"].numpy(), int(metadata["num_actions"]), config.hidden_sizes
            )
            network.load_state_dict(state_dict)
        except (KeyError, RuntimeError) as exc:
            reason = str(exc).strip().splitlines()[0]
            raise CheckpointError(
                f"{metadata['path']}: the weights do not fit the network its metadata describes ({reason})"
            ) from None
        return cls(network, metadata)

    def reset(self, model: Model, seed: int | None = None) -> None:
        check_scenario(self.metadata, model.scenario, self.metadata["path"])
        self._model = model

    def act(self, state: State) -> int:
        return greedy_action(self.network, self._model, state)


def load_shipped(scenario: Scenario | str) -> DQNPolicy:
    """The model shipped in planner/models/ for `scenario` (by name), checked against its content."""
    scenario = load_scenario(scenario)
    return DQNPolicy.from_checkpoint(shipped_path(scenario.name), scenario)


def make_dqn_policy(spec: str, scenario: Scenario) -> DQNPolicy:
    """`dqn` (the shipped model of `scenario`) or `dqn:PATH` (a checkpoint), as the CLI names them."""
    if spec == "dqn":
        return load_shipped(scenario)
    prefix = "dqn:"
    if not spec.startswith(prefix) or not spec[len(prefix) :]:
        raise CheckpointError(f"policy {spec!r}: expected 'dqn' or 'dqn:PATH' to a checkpoint")
    return DQNPolicy.from_checkpoint(spec[len(prefix) :], scenario)
