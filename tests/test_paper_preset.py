"""The `paper` preset is the authors' TF-Agents learner, and it learns where theirs does (issue 14).

The full acceptance run (2 of 3 seeds at G = 14 within the preset's 50k steps on paper-1-y5) is
a benchmark: benchmarks/bench_authors.py, results in benchmarks/bench_authors.md.
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace

import pytest
import torch
from torch import nn

from planner.experiments.sweep import SpecError, spec_from_dict
from planner.learning.dqn import build_network
from planner.learning.presets import preset_config
from planner.learning.train import train
from twin.model import Model
from twin.scenario import PRESETS

# The squared error stays within a few units of G^2 once learning starts; the Huber loss the
# preset had before issue 14 is already above 900 after 1000 gradient steps and keeps growing.
BOUNDED_LOSS = 100.0


def test_paper_preset_is_the_authors_learner():
    config = preset_config("paper", PRESETS["paper-1-y5"])
    assert (config.hidden_sizes, config.learning_rate, config.batch_size, config.buffer_size) == (
        (200,),
        1e-3,
        200,
        100_000,
    )
    assert (config.learning_starts, config.num_envs, config.env_steps_per_gradient_step) == (1_000, 1, 1)
    assert (config.epsilon_start, config.epsilon_end, config.exploration_fraction) == (0.1, 0.1, 0.0)
    assert (config.target_update_interval, config.target_tau, config.gamma, config.n_step) == (1, 1.0, 1.0, 1)
    assert not (config.huber or config.double_dqn or config.normalize_obs or config.normalize_cost)
    assert config.max_grad_norm == 0.0  # no clipping, as TF-Agents' default
    assert config.init == "tf_agents"
    assert (config.total_steps, config.eval_interval) == (50_000, 500)


def test_paper_preset_reaches_the_paper_1_y5_optimum_with_a_bounded_loss(tmp_path):
    # seed 2 stops at G = 14 after 2500 steps (benchmarks/bench_authors.md); the budget leaves room
    # for another CPU's rounding (the slowest of 5 seeds needs 13000)
    result = train(
        "paper-1-y5",
        preset="paper",
        steps=15_000,
        seed=2,
        out_dir=tmp_path,
        progress=False,
        bound=(14.0, True),
    )
    assert result.sum_aoi == 14.0
    with open(tmp_path / "metrics.csv", newline="") as f:
        losses = [float(row["loss"]) for row in csv.DictReader(f)]
    learned = [loss for loss in losses if not math.isnan(loss)]
    assert learned and max(learned) < BOUNDED_LOSS


def test_tf_agents_initialisation_is_their_q_networks_for_costs():
    model = Model(PRESETS["paper-2"])
    torch.manual_seed(0)
    network = build_network(model, preset_config("paper", model.scenario))
    hidden, output = (layer for layer in network.layers if isinstance(layer, nn.Linear))
    std = (2.0 / hidden.in_features) ** 0.5 / 0.87962566103423978
    assert hidden.weight.abs().max() <= 2 * std and hidden.weight.std() > 0.5 * std
    assert torch.all(hidden.bias == 0)
    assert output.weight.abs().max() <= 0.03 and output.weight.std() > 0.01
    assert torch.all(output.bias == 0.2)  # TF-Agents' -0.2 for rewards, negated for costs


def test_the_huber_loss_the_preset_had_diverges_on_raw_costs(tmp_path):
    # what the bounded-loss check above guards against: 2000 steps, 1000 gradient steps
    before = dict(huber=True, init="torch")  # the preset until issue 14
    config = replace(preset_config("paper", PRESETS["paper-1-y5"]), **before, stop_at_optimum=False)
    train(
        "paper-1-y5",
        preset="paper",
        steps=2_000,
        seed=0,
        out_dir=tmp_path,
        progress=False,
        config=config,
        bound=(14.0, True),
    )
    with open(tmp_path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["loss"]) > BOUNDED_LOSS
    assert all(float(row["sum_aoi"]) > 14.0 for row in rows)


def test_a_sweep_grid_takes_the_initialisation_by_name():
    spec = {"scenarios": ["paper-1-y5"], "seeds": 1, "policies": ["dqn"], "train": {"steps": 100}}
    grid = spec_from_dict({**spec, "train": {**spec["train"], "grid": {"init": ["torch", "tf_agents"]}}}).grid
    assert grid == (("init", ("torch", "tf_agents")),)
    with pytest.raises(SpecError, match=r"train\.grid\.init\[0\].*one of torch, tf_agents"):
        spec_from_dict({**spec, "train": {**spec["train"], "grid": {"init": ["keras"]}}})
