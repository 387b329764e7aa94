"""Named DQN hyperparameter sets for `planner train --preset NAME`.

- `paper`: the authors' TF-Agents learner (docs/model.md, "The paper's learner"), for side-by-side
  comparison: one hidden layer of 200, Adam 1e-3, batch 200, epsilon 0.1 fixed, the target network
  copied every gradient step (tau 1.0), gamma 1, 1000 random steps first, one gradient step per
  environment step, one environment, raw observations and costs, plain DQN, no gradient clipping,
  the plain squared error (their `element_wise_squared_loss`; Huber diverges at raw cost scale,
  benchmarks/bench_authors.md), TF-Agents' initial weights (for costs), greedy G every 500 steps
  as they evaluate. Its steps and replay size follow the paper's scenario: 50k steps and 1e5
  transitions for scenario 1, 500k and 2e6 for scenarios 3-4, 2M and 2e6 for scenario 5 (and any
  other scenario is given 500k and 2e6).
- `default`: the project's, tuned to reach the optimum fastest on a 2-core CPU: 64 parallel
  episodes with one gradient step per 8 transitions, inputs and costs normalised, Double DQN,
  3-step targets that stop before exploring actions, soft target updates, Adam 3e-3. Per
  scenario: 10k environment steps per slot of tau (stopping early at a proven optimum), a replay
  memory of 1000 transitions per slot (at least 20k), and epsilon = min(0.5, 5 / tau).
- `demo`: `default` learning from a demonstration too (DQfD, Hester et al. 2018, for costs): the
  plan `solve_auto` finds in its deterministic budget, its transitions (with their exact
  cost-to-go as targets) in every gradient step beside the replay batch, with the large-margin
  loss J_E toward its actions, and gradient steps on it alone (until the greedy network plays it,
  at most 16000) before the first environment step. 100 environment steps per slot. The greedy
  network acts alone when evaluated.
"""

from __future__ import annotations

from dataclasses import replace

from planner.learning.dqn import DQNConfig
from twin.scenario import Scenario

PAPER = DQNConfig(
    total_steps=500_000,
    num_envs=1,
    hidden_sizes=(200,),
    learning_rate=1e-3,
    batch_size=200,
    buffer_size=2_000_000,
    learning_starts=1_000,
    env_steps_per_gradient_step=1,
    gamma=1.0,
    n_step=1,
    epsilon_start=0.1,
    epsilon_end=0.1,
    exploration_fraction=0.0,
    target_update_interval=1,
    target_tau=1.0,
    double_dqn=False,
    normalize_obs=False,
    normalize_cost=False,
    huber=False,  # their element_wise_squared_loss: Huber diverges on raw costs (bench_authors.md)
    init="tf_agents",
    max_grad_norm=0.0,
    eval_interval=500,
)

DEFAULT = DQNConfig(
    num_envs=64,
    hidden_sizes=(200,),
    learning_rate=3e-3,
    batch_size=200,
    buffer_size=100_000,
    learning_starts=1_000,
    env_steps_per_gradient_step=8,
    gamma=1.0,
    n_step=3,
    n_step_greedy_only=True,
    epsilon_start=0.1,
    epsilon_end=0.1,
    exploration_fraction=0.0,
    target_update_interval=1,
    target_tau=0.03,
    double_dqn=True,
    normalize_obs=True,
    normalize_cost=True,
    huber=True,
    max_grad_norm=10.0,
    eval_interval=4_000,
)
# The default run scales with the horizon tau: its length, its replay memory (short horizons learn
# from fresher transitions) and its exploration (about five exploring actions per episode: a
# short horizon needs several deviations in one episode to find a better schedule, a long one is
# spoiled by many).
DEFAULT_STEPS_PER_SLOT = 10_000
DEFAULT_BUFFER_PER_SLOT = 1_000
DEFAULT_MIN_BUFFER = 20_000
DEFAULT_EXPLORING_ACTIONS_PER_EPISODE = 5.0
DEFAULT_MAX_EPSILON = 0.5

# Pre-training until the greedy policy plays the demonstration, checked every 500 steps, at most
# 16000: at a fixed 1000 it left the plan on paper-3-e2 (G 3775 against the plan's 1755.67); 4000
# followed it on e2, e16, e32, paper-4-tau90, tau100 and paper-5-k4 (5-6 s on one core) but not on
# 2 of 3 seeds of paper-3-e256 (416.67 and 481.67 against 406.33).
DEMO = replace(DEFAULT, demo="auto", demo_pretrain_steps=16_000)
# The demo preset is short: the plan's margin loss brings the greedy policy to it in the first
# thousands of steps (paper-3-e8: 1091 against the plan's 1085 after pre-training alone).
DEMO_STEPS_PER_SLOT = 100

TRAINING_PRESETS: dict[str, DQNConfig] = {"default": DEFAULT, "demo": DEMO, "paper": PAPER}


def paper_steps(scenario: Scenario) -> tuple[int, int]:
    """(environment steps, replay size) the authors used for a scenario of the paper."""
    if scenario.name.startswith("paper-1-"):
        return 50_000, 100_000
    if scenario.name.startswith("paper-5-"):
        return 2_000_000, 2_000_000
    return 500_000, 2_000_000


def preset_config(name: str, scenario: Scenario) -> DQNConfig:
    """The hyperparameters of preset `name` for `scenario`."""
    if name not in TRAINING_PRESETS:
        known = ", ".join(sorted(TRAINING_PRESETS))
        raise ValueError(f"unknown training preset {name!r}; known: {known}")
    config = TRAINING_PRESETS[name]
    if name == "paper":
        total_steps, buffer_size = paper_steps(scenario)
        return replace(config, total_steps=total_steps, buffer_size=buffer_size)
    epsilon = min(DEFAULT_MAX_EPSILON, DEFAULT_EXPLORING_ACTIONS_PER_EPISODE / scenario.tau)
    steps_per_slot = DEMO_STEPS_PER_SLOT if name == "demo" else DEFAULT_STEPS_PER_SLOT
    return replace(
        config,
        total_steps=steps_per_slot * scenario.tau,
        buffer_size=max(DEFAULT_MIN_BUFFER, DEFAULT_BUFFER_PER_SLOT * scenario.tau),
        epsilon_start=epsilon,
        epsilon_end=epsilon,
    )
