"""`planner train`: a short run reaches the optimum, checkpoints resume, Ctrl-C saves, metrics."""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import threading
import time
from dataclasses import replace

import pytest

from planner.learning.checkpoint import CheckpointError
from planner.learning.dqn import DQNConfig, DQNPolicy
from planner.learning.presets import PAPER, preset_config
from planner.learning.train import add_train_arguments, cmd_train, epsilon_at, train
from planner.policies.base import run_episode
from twin.model import Model
from twin.scenario import PRESETS

# A few thousand steps: long enough to learn and checkpoint, short enough for a test.
SHORT = dict(num_envs=64, eval_interval=512, stop_at_optimum=False)


def metrics_rows(out_dir) -> list[dict]:
    with open(out_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_short_training_run_on_paper_1_y5_reaches_its_optimum_14(tmp_path):
    result = train("paper-1-y5", steps=100_000, seed=0, out_dir=tmp_path, progress=False)
    assert result.sum_aoi == 14.0
    assert (result.bound, result.bound_optimal) == (14.0, True)
    assert result.env_steps < 100_000  # it stopped at the proven optimum
    policy = DQNPolicy.from_checkpoint(result.checkpoint, PRESETS["paper-1-y5"])
    assert run_episode(Model(PRESETS["paper-1-y5"]), policy)[0] == 14.0


def test_resume_continues_the_step_count(tmp_path):
    config = replace(preset_config("default", PRESETS["paper-2"]), **SHORT)
    first = train(
        "paper-2", steps=2048, seed=1, out_dir=tmp_path, progress=False, config=config, bound=(82.0, True)
    )
    assert first.env_steps == 2048
    second = train(
        "paper-2",
        steps=4096,
        seed=1,
        out_dir=tmp_path,
        resume=True,
        progress=False,
        config=config,
        bound=(82.0, True),
    )
    assert second.env_steps == 4096
    assert second.gradient_steps > first.gradient_steps
    steps = [int(row["env_steps"]) for row in metrics_rows(tmp_path)]
    assert steps == sorted(steps)
    assert steps[-1] == 4096
    assert [s for s in steps if s <= 2048][-1] == 2048  # the first part ended there
    metadata = json.loads((tmp_path / "resume.json").read_text())
    assert metadata["env_steps"] == 4096


def test_resume_without_a_checkpoint_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match="nothing to resume"):
        train("paper-2", steps=1024, out_dir=tmp_path, resume=True, progress=False, bound=(82.0, True))


def test_resume_for_another_scenario_is_refused(tmp_path):
    config = replace(preset_config("default", PRESETS["paper-2"]), **SHORT)
    train("paper-2", steps=1024, out_dir=tmp_path, progress=False, config=config, bound=(82.0, True))
    with pytest.raises(CheckpointError, match="trained for scenario 'paper-2', not 'paper-1-y6'"):
        train(
            "paper-1-y6",
            steps=2048,
            out_dir=tmp_path,
            resume=True,
            progress=False,
            config=config,
            bound=(15.0, True),
        )


def press_ctrl_c_once_training(after_s: float) -> threading.Thread:
    """SIGINT to this process `after_s` seconds after `train` has installed its Ctrl-C handler."""
    default = signal.getsignal(signal.SIGINT)

    def press():
        while signal.getsignal(signal.SIGINT) is default:
            time.sleep(0.01)
        time.sleep(after_s)
        os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=press, daemon=True)
    thread.start()
    return thread


def test_ctrl_c_saves_a_resumable_checkpoint(tmp_path):
    config = replace(preset_config("default", PRESETS["paper-2"]), **SHORT)
    presser = press_ctrl_c_once_training(after_s=1.0)
    result = train(
        "paper-2", steps=10_000_000, out_dir=tmp_path, progress=False, config=config, bound=(82.0, True)
    )
    presser.join()
    assert result.interrupted
    metadata = json.loads((tmp_path / "resume.json").read_text())
    assert 0 < metadata["env_steps"] == result.env_steps < 10_000_000
    resumed = train(
        "paper-2",
        steps=result.env_steps + 1024,
        out_dir=tmp_path,
        resume=True,
        progress=False,
        config=config,
        bound=(82.0, True),
    )
    assert not resumed.interrupted
    assert resumed.env_steps == result.env_steps + 1024


def test_metrics_csv_has_one_row_per_greedy_evaluation(tmp_path):
    config = replace(preset_config("default", PRESETS["paper-2"]), **SHORT)
    train("paper-2", steps=2048, out_dir=tmp_path, progress=False, config=config, bound=(82.0, True))
    rows = metrics_rows(tmp_path)
    assert [int(r["env_steps"]) for r in rows] == [512, 1024, 1536, 2048]
    assert {r["bound"] for r in rows} == {"82.0"}
    assert {r["lower_bound"] for r in rows} == {"82.0"}  # proven optimal: its own bound
    best = [float(r["best_sum_aoi"]) for r in rows]
    assert best == sorted(best, reverse=True)
    assert best[-1] == min(float(r["sum_aoi"]) for r in rows)


def test_a_best_known_plan_not_proven_optimal_gets_a_certified_bound_below_it():
    from planner.learning.train import certified_bound
    from twin.model import Model

    model = Model(PRESETS["paper-4-tau20"])  # optimum 158/3, proven in test_solver
    lower = certified_bound(model, (60.0, False))
    assert 0.9 * 158 / 3 < lower <= 158 / 3 + 1e-9
    assert certified_bound(model, (158 / 3, True)) == 158 / 3
    assert certified_bound(model, (None, False)) is None


def test_epsilon_is_one_before_learning_then_decays_linearly():
    config = DQNConfig(
        total_steps=10_000,
        learning_starts=1_000,
        epsilon_start=1.0,
        epsilon_end=0.2,
        exploration_fraction=0.5,
    )
    assert [epsilon_at(config, s) for s in (0, 999, 1_000, 3_500, 6_000, 9_000)] == [
        1.0,
        1.0,
        1.0,
        0.6,
        0.2,
        0.2,
    ]


def test_paper_preset_takes_the_authors_steps_per_scenario():
    assert preset_config("paper", PRESETS["paper-1-y7"]).total_steps == 50_000
    assert preset_config("paper", PRESETS["paper-1-y7"]).buffer_size == 100_000
    assert preset_config("paper", PRESETS["paper-4-tau50"]).total_steps == 500_000
    assert preset_config("paper", PRESETS["paper-5-k2"]).total_steps == 2_000_000
    assert (PAPER.hidden_sizes, PAPER.learning_rate, PAPER.batch_size, PAPER.epsilon_end) == (
        (200,),
        1e-3,
        200,
        0.1,
    )


def test_default_preset_scales_length_memory_and_exploration_with_the_horizon():
    short, long = (preset_config("default", PRESETS[n]) for n in ("paper-1-y5", "paper-4-tau100"))
    assert (short.total_steps, short.buffer_size, short.epsilon_end) == (100_000, 20_000, 0.5)
    assert (long.total_steps, long.buffer_size, long.epsilon_end) == (1_000_000, 100_000, 0.05)
    assert preset_config("default", PRESETS["paper-2"]).epsilon_end == 5 / 16


def test_unknown_preset_is_refused():
    with pytest.raises(ValueError, match="unknown training preset 'fast'; known: default, demo, paper"):
        preset_config("fast", PRESETS["paper-2"])


def test_cmd_train_prints_the_policy_path(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    args = parser.parse_args(["paper-1-y5", "--steps", "100000", "--out", str(tmp_path)])
    assert cmd_train(args) == 0
    out = capsys.readouterr().out
    assert "greedy sum-AoI G = 14 (best known 14 (optimal))" in out
    assert f"--policy dqn:{tmp_path / 'dqn.pt'}" in out


def test_resume_takes_the_hyperparameters_the_run_started_with(tmp_path):
    config = replace(preset_config("default", PRESETS["paper-2"]), **SHORT)
    train("paper-2", steps=1024, out_dir=tmp_path, progress=False, config=config, bound=(82.0, True))
    resumed = train("paper-2", steps=2048, out_dir=tmp_path, resume=True, progress=False)
    assert resumed.env_steps == 2048
    assert [int(r["env_steps"]) for r in metrics_rows(tmp_path)] == [512, 1024, 1536, 2048]
    assert (resumed.bound, resumed.bound_optimal) == (82.0, True)  # from the checkpoint


def test_resume_with_another_preset_is_refused(tmp_path):
    config = replace(preset_config("default", PRESETS["paper-2"]), **SHORT)
    train("paper-2", steps=1024, out_dir=tmp_path, progress=False, config=config, bound=(82.0, True))
    with pytest.raises(CheckpointError, match="started with --preset default, not paper"):
        train("paper-2", preset="paper", steps=2048, out_dir=tmp_path, resume=True, progress=False)


def test_a_training_recording_holds_the_greedy_g_epsilon_and_loss_on_the_step_timeline(tmp_path):
    from test_recorder import scalars, verify

    rrd = tmp_path / "train.rrd"
    result = train("paper-1-y5", steps=100_000, seed=0, out_dir=tmp_path / "run", progress=False, rrd=rrd)
    verify(rrd)
    greedy = scalars(rrd, "train/greedy_sum_aoi", timeline="step")
    assert greedy[-1] == (result.env_steps, 14.0)  # the last evaluation found the optimum
    assert [step for step, _ in greedy] == sorted(step for step, _ in greedy)
    epsilon = preset_config("default", PRESETS["paper-1-y5"]).epsilon_end
    assert {value for _, value in scalars(rrd, "train/epsilon", timeline="step")} == {epsilon}
    assert len(scalars(rrd, "train/loss", timeline="step")) >= 1
    best_known = scalars(rrd, "train/best_known_sum_aoi", timeline="step")
    assert best_known == [(step, result.bound) for step, _ in greedy]  # the line G is measured against
    # paper-1-y5's certified lower bound is its proven optimum, 14: the line below the curves
    assert result.lower_bound == 14.0
    lower = scalars(rrd, "train/lower_bound_sum_aoi", timeline="step")
    assert lower == [(step, 14.0) for step, _ in greedy]
