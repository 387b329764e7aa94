"""`planner train SCENARIO --init general`: the general model's plan distilled first, then training."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from test_cli import run

from planner.learning import DEFAULT_GENERAL_BEAM, DEFAULT_GENERAL_POLISH
from planner.learning.dqn import greedy_episode
from planner.learning.general import ENCODING_VERSION, GeneralNetwork, GeneralPolicy, save_general
from planner.learning.train import INIT_PRETRAIN_STEPS, train
from planner.policies.base import run_episode
from twin.model import Model
from twin.scenario import PRESETS


@pytest.fixture
def general_model(tmp_path):
    """An untrained general network's checkpoint (its plan on paper-2 is some feasible plan)."""
    torch.manual_seed(0)
    network = GeneralNetwork()
    return network, save_general(tmp_path / "general.pt", network, {"training_steps": 0})


def train_init(out, path, bound=(82.0, False), **kwargs):
    """A short paper-2 run from the general checkpoint at `path` (no certificate: fast). 82 is
    paper-2's optimum, passed as known but not proven: a proven one stops the run at once, as the
    untrained network's beam already plays it."""
    return train(
        "paper-2",
        out_dir=out,
        progress=False,
        certify=False,
        init=f"general:{path}",
        bound=bound,
        **kwargs,
    )


def metrics_rows(out):
    with open(out / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_init_general_starts_from_the_general_models_plan_and_records_it(tmp_path, general_model):
    network, path = general_model
    # the general planner's plan, as --policy general flies it: beam and local search, never worse than
    # its greedy rollout
    model = Model(PRESETS["paper-2"])
    general_g, _ = run_episode(
        model, GeneralPolicy(network, {}, DEFAULT_GENERAL_BEAM, DEFAULT_GENERAL_POLISH)
    )
    assert general_g <= run_episode(model, GeneralPolicy(network, {}))[0]
    out = tmp_path / "run"
    result = train_init(out, path, steps=128)
    init = json.loads((out / "dqn.json").read_text())["init"]
    assert init["init"] == f"general:{path}" and init["model"] == str(path)
    assert init["general_sum_aoi"] == general_g
    assert 0 < init["pretrain_steps"] < INIT_PRETRAIN_STEPS  # it stopped once the network played the plan
    assert init["seconds"] == pytest.approx(init["general_seconds"] + init["pretrain_seconds"])
    first = metrics_rows(out)[0]
    assert int(first["env_steps"]) == 0 and float(first["sum_aoi"]) <= general_g  # before any env step
    assert float(first["sum_aoi"]) == init["distilled_sum_aoi"]  # the last check's G is the step-0 G
    assert result.sum_aoi <= general_g and result.env_steps >= 128


def test_a_resumed_init_run_keeps_its_init_and_does_not_distil_again(tmp_path, general_model):
    _, path = general_model
    out = tmp_path / "run"
    train_init(out, path, steps=64)
    first = json.loads((out / "resume.json").read_text())["init"]
    result = train_init(out, path, steps=192, resume=True)
    assert json.loads((out / "resume.json").read_text())["init"] == first
    assert result.env_steps >= 192
    assert [int(r["env_steps"]) for r in metrics_rows(out)].count(0) == 1  # one distilled start only


def test_cli_init_general_mistakes_are_one_line_and_exit_2(capsys, tmp_path, general_model, monkeypatch):
    _, path = general_model
    meta = path.with_suffix(".json")
    data = json.loads(meta.read_text())
    outdated = tmp_path / "outdated.pt"
    outdated.write_bytes(path.read_bytes())
    outdated.with_suffix(".json").write_text(json.dumps({**data, "encoding_version": ENCODING_VERSION + 1}))
    monkeypatch.setattr("planner.learning.general.SHIPPED_GENERAL", tmp_path / "none" / "general.pt")
    cases = [
        (["--init", "general"], "no shipped general model"),
        (["--init", f"general:{tmp_path / 'missing.pt'}"], "missing.json"),
        (["--init", f"general:{outdated}"], f"encoding version {ENCODING_VERSION + 1}"),
        (["--init", "dqn"], "expected 'general' or 'general:PATH'"),
        (["--init", f"general:{path}", "--demo", "auto"], "both pre-train the network"),
    ]
    for extra, message in cases:
        code, _, err = run(capsys, "train", "paper-2", "--steps", "64", "--out", str(tmp_path / "r"), *extra)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (extra, err)
        assert not (tmp_path / "r").exists()  # refused before anything was trained or written
    code, _, err = run(capsys, "train", "--general", "--init", "general", "--out", str(tmp_path / "r"))
    assert code == 2 and "drop --general" in err and len(err.strip().splitlines()) == 1


def test_episodes_give_the_cheapest_ended_episode_below_the_demonstration():
    from planner.learning.train import _Episodes

    episodes = _Episodes(3)
    assert episodes.step(np.array([1, 2, 3]), np.array([-5.0, -1.0, -2.0]), np.zeros(3, bool), 10.0) is None
    ended = np.array([True, True, False])
    # env 0 ends at 9 (below 10), env 1 at 3 (cheaper): env 1's actions; env 2 goes on
    assert episodes.step(np.array([4, 5, 6]), np.array([-4.0, -2.0, -1.0]), ended, 10.0) == [2, 5]
    assert episodes.actions == [[], [], [3, 6]] and episodes.costs.tolist() == [0.0, 0.0, 3.0]
    # G of 10 (the demonstration's own), 11 and 3 + 7: none below it
    assert episodes.step(np.array([7, 8, 9]), np.array([-10.0, -11.0, -7.0]), np.ones(3, bool), 10.0) is None


def test_a_better_training_episode_replaces_the_demonstration_and_resume_keeps_it(
    tmp_path, general_model, monkeypatch
):
    from test_cli import PAPER_2_OPTIMUM

    from planner.learning.train import _Run
    from planner.policies.simulate import parse_actions

    # the untrained network's greedy rollout as the init plan: its beam already finds paper-2's optimum
    monkeypatch.setattr("planner.learning.DEFAULT_GENERAL_BEAM", 1)
    monkeypatch.setattr("planner.learning.DEFAULT_GENERAL_POLISH", 0)
    _, path = general_model
    model = Model(PRESETS["paper-2"])
    out = tmp_path / "run"
    train_init(out, path, steps=64)
    init = json.loads((out / "resume.json").read_text())["init"]
    general_g = init["general_sum_aoi"]
    assert (
        init["demonstrations"][0][:2] == [0, general_g] and model.sum_aoi(init["demo_actions"]) == general_g
    )
    config = json.loads((out / "resume.json").read_text())["config"]
    from planner.learning.dqn import DQNConfig

    run = _Run(model, DQNConfig.from_json(config), "default", 0, out, (82.0, True), certify=False)
    run.restore()
    assert run.learner.demo is not None  # the demonstration is back after a resume
    assert torch.equal(
        run.learner.demo.actions, torch.tensor(init["demo_actions"][: len(run.learner.demo.actions)])
    )
    optimum = parse_actions(model, PAPER_2_OPTIMUM)
    assert general_g > 82.0, "the untrained general model's plan is not the optimum"
    assert not run.imitate(init["demo_actions"])  # not better than itself
    assert run.imitate(optimum) and run.init["demonstrations"][-1][1] == 82.0
    assert run.init["demo_actions"] == model.complete(optimum)
    assert greedy_episode(run.learner.online, model)[0] == 82.0  # distilled: the network plays it
