"""The general planner: order invariance, masking, checkpoints, and a short training run."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from planner.learning.checkpoint import CheckpointError, load_tensors
from planner.learning.general import (
    ENCODING_VERSION,
    GeneralNetwork,
    GeneralPolicy,
    StateEncoder,
    general_episode,
    load_general,
    save_general,
    state_tensors,
)
from planner.learning.general_train import (
    TRAIN_SEED_BASE,
    VALIDATION_SEED_BASE,
    GeneralTrainConfig,
    build_dataset,
    train_general,
)
from planner.policies.base import run_episode
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model, State


def scores(network, model, state):
    with torch.no_grad():
        return network(*state_tensors(StateEncoder(model), state))[0]  # (5, M + 1)


def test_permuting_the_nodes_permutes_the_node_part_of_the_scores():
    torch.manual_seed(0)
    network = GeneralNetwork().eval()
    scenario = next(s for s in map(generate_scenario, range(11, 100)) if s.num_nodes >= 4)
    m = scenario.num_nodes
    model = Model(scenario)
    state = State(
        slot=3,
        cell=scenario.start,
        aoi=tuple(min(2 + j, n.aoi_max) for j, n in enumerate(scenario.nodes)),
        battery=tuple(n.battery_quanta - (j % 2) for j, n in enumerate(scenario.nodes)),
    )
    perm = np.random.default_rng(1).permutation(m)
    permuted = Model(dataclasses.replace(scenario, nodes=tuple(scenario.nodes[p] for p in perm)))
    permuted_state = dataclasses.replace(
        state, aoi=tuple(state.aoi[p] for p in perm), battery=tuple(state.battery[p] for p in perm)
    )
    q, q_perm = scores(network, model, state), scores(network, permuted, permuted_state)
    assert torch.allclose(q_perm[:, 1:], q[:, 1:][:, perm], atol=1e-5)
    assert torch.allclose(q_perm[:, 0], q[:, 0], atol=1e-5)  # "nobody" does not depend on the order
    assert not torch.allclose(q[:, 1:], q[:, 1:][:, np.roll(np.arange(m), 1)])  # nodes do differ


def test_padding_nodes_change_nothing():
    torch.manual_seed(0)
    network = GeneralNetwork().eval()
    model = Model(generate_scenario(5))
    inputs = state_tensors(StateEncoder(model), model.initial_state())
    nodes, uav, moves, pairs, valid = inputs
    pad = 3
    padded = (
        torch.cat([nodes, torch.randn(1, pad, nodes.shape[2])], dim=1),
        uav,
        moves,
        torch.cat([pairs, torch.randn(1, 5, pad, pairs.shape[3])], dim=2),
        torch.cat([valid, torch.zeros(1, pad, dtype=torch.bool)], dim=1),
    )
    with torch.no_grad():
        assert torch.allclose(network(*padded)[0, :, : model.num_nodes + 1], network(*inputs)[0], atol=1e-5)


def test_an_untrained_network_only_takes_feasible_actions_on_any_field():
    torch.manual_seed(0)
    policy = GeneralPolicy(GeneralNetwork(), {})
    for seed in range(3):
        model = Model(generate_scenario(seed))
        g, actions = run_episode(model, policy)  # checked steps: an infeasible action raises
        assert len(actions) == model.tau and g > 0


def test_a_checkpoint_loads_with_weights_only(tmp_path, monkeypatch):
    torch.manual_seed(0)
    network = GeneralNetwork()
    path = save_general(tmp_path / "general.pt", network, {"training_steps": 3})
    loads = []
    real_load = torch.load

    def spy(*args, **kwargs):
        loads.append(kwargs.get("weights_only"))
        return real_load(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    loaded, metadata = load_general(path)
    assert loads == [True] and metadata["training_steps"] == 3
    model = Model(generate_scenario(2))
    state = model.initial_state()
    assert torch.equal(scores(loaded, model, state), scores(network.eval(), model, state))


def test_a_foreign_or_outdated_checkpoint_is_refused_in_one_line(tmp_path):
    path = save_general(tmp_path / "g.pt", GeneralNetwork(), {})
    meta = path.with_suffix(".json")
    meta.write_text(
        meta.read_text().replace(f'"encoding_version": {ENCODING_VERSION}', '"encoding_version": 0')
    )
    with pytest.raises(CheckpointError, match="encoding version 0"):
        load_general(path)
    with pytest.raises(CheckpointError, match="no such"):
        load_general(tmp_path / "missing.pt")


SMALL = GeneratorSettings(grid_max=6, nodes_max=2, tau_max=20)


def test_a_short_training_run_improves_g_on_held_out_scenarios(tmp_path):
    # seeds 0..11: never training or validation seeds; one scenario alone is a coin toss against a
    # lucky random network (seed 2: 39.5 untrained, 39.7 trained), their sum is not
    held_out = [Model(generate_scenario(seed, SMALL)) for seed in range(12)]
    torch.manual_seed(0)
    untrained = GeneralNetwork()  # the network train_general starts from
    before = sum(general_episode(untrained, model)[0] for model in held_out)
    config = GeneralTrainConfig(
        scenarios=8, validation_scenarios=1, steps=150, batch_size=64, validation_interval=50
    )
    summary = train_general(tmp_path / "run", config, SMALL, seed=0, progress=False)
    network, metadata = load_general(summary["checkpoint"])
    after = sum(general_episode(network, model)[0] for model in held_out)
    assert metadata["training_steps"] > 0 and metadata["generator"]["grid_max"] == 6
    assert after < 0.9 * before
    assert (tmp_path / "run" / "labels.jsonl").read_text().count("\n") == 9
    assert (tmp_path / "run" / "metrics.csv").read_text().count("\n") == 4  # header + 3 validations


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--general", "paper-2"], "drop SCENARIO"),
        (["train", "--general", "--refit", "--out", "no-such-run"], "--refit needs --out DIR"),
        (["train", "--general", "--width", "30"], "must be a multiple of --heads 4"),
        (["train", "--general", "--ema", "1.5"], "--ema must be 0 (off) or a decay"),
        (["train", "--general", "--expert-seconds", "-1"], "--expert-seconds must be 0"),
        (["train"], "SCENARIO to train on is required"),
        (["eval", "paper-2", "--policy", "general:nowhere.pt"], "no such general-model metadata"),
        (["eval", "paper-2", "--policy", "general:"], "expected 'general' or 'general:PATH'"),
    ],
)
def test_cli_mistakes_about_the_general_planner_are_one_line_and_exit_2(capsys, argv, message):
    from planner.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_eval_plays_a_general_checkpoint_on_a_preset(capsys, tmp_path):
    from planner.cli import main

    torch.manual_seed(0)
    path = save_general(tmp_path / "g.pt", GeneralNetwork(), {})
    assert main(["eval", "paper-2", "--policy", f"general:{path}", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["policy"] == "general" and result["sum_aoi_mean"] >= 82  # paper-2's optimum is 82


def test_the_shipped_general_model_loads_and_says_how_it_was_trained():
    from planner.learning.general import SHIPPED_GENERAL, make_general_policy

    policy = make_general_policy("general")
    assert policy.metadata["path"] == str(SHIPPED_GENERAL)
    assert policy.metadata["generator"]["nodes_max"] == 8 and policy.metadata["training_steps"] > 0
    model = Model(generate_scenario(0))  # a held-out seed
    g, actions = run_episode(model, policy)  # checked in the twin
    assert len(actions) == model.tau and g > 0


def test_a_stopped_run_resumes_where_it_stopped(tmp_path):
    config = GeneralTrainConfig(
        scenarios=2,
        validation_scenarios=1,
        steps=10,
        batch_size=16,
        validation_interval=10,
        checkpoint_interval=5,
        ema=0.9,
    )
    first = train_general(tmp_path, config, SMALL, seed=0, progress=False)
    assert first["steps"] == 10
    saved = load_tensors(tmp_path / "resume.pt")  # the weights and their moving average, both kept
    assert any(not torch.equal(saved["average"][k], saved["network"][k]) for k in saved["network"])
    labels = (tmp_path / "labels.jsonl").read_text()
    more = dataclasses.replace(config, steps=20)
    second = train_general(tmp_path, more, SMALL, seed=0, progress=False, resume=True)
    assert second["steps"] == 20 and second["train_seconds"] >= first["train_seconds"]
    assert (tmp_path / "labels.jsonl").read_text() == labels  # labelled seeds are not planned again
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in rows[1:]] == ["10", "20"]


def test_dagger_labels_the_learners_own_states_no_worse_than_it_plays(tmp_path):
    config = GeneralTrainConfig(
        scenarios=3,
        validation_scenarios=1,
        steps=20,
        batch_size=16,
        validation_interval=10,
        dagger_rounds=1,
        dagger_states=2,
        dagger_learning_rate=3e-4,
    )
    summary = train_general(tmp_path, config, SMALL, seed=0, progress=False)
    rates = [  # the imitation's step size, then the DAgger round's own
        load_tensors(tmp_path / name)["optimizer"]["param_groups"][0]["initial_lr"]
        for name in ("resume.pt", "resume-dagger-1.pt")
    ]
    assert rates == [pytest.approx(1e-3), pytest.approx(3e-4)]
    rows = [json.loads(line) for line in (tmp_path / "dagger-1.jsonl").read_text().splitlines()]
    assert {row["seed"] for row in rows} == set(range(TRAIN_SEED_BASE, TRAIN_SEED_BASE + 3))
    for row in rows:
        model = Model(generate_scenario(row["seed"], SMALL))
        assert row["prefix"]  # a state the learner reached, not s(1)
        g = model.sum_aoi(model.complete(row["prefix"] + row["actions"]))  # feasible, checked
        assert g == pytest.approx(row["sum_aoi"]) and g <= row["learner_sum_aoi"] + 1e-9
    metrics = (tmp_path / "metrics.csv").read_text().splitlines()
    assert [row.split(",")[-1] for row in metrics[1:]] == ["0", "0", "1", "1"]  # imitation, then DAgger
    assert load_general(summary["checkpoint"])[1]["training"]["dagger_rounds"] == 1
    # a refit: a fresh, wider network on every label the folder holds, labelling nothing
    labels = {name: (tmp_path / name).read_text() for name in ("labels.jsonl", "dagger-1.jsonl")}
    wider = dataclasses.replace(config, width=16, heads=2, dagger_rounds=0)
    refit = train_general(tmp_path, wider, SMALL, seed=0, progress=False, refit=True)
    network, metadata = load_general(refit["checkpoint"])
    assert network.config.width == 16 and metadata["dagger_round"] == "refit"
    assert metadata["training_states"] == len(build_dataset(rows_of(tmp_path), SMALL))
    assert {name: (tmp_path / name).read_text() for name in labels} == labels
    assert (tmp_path / "metrics.csv").read_text().splitlines()[-1].endswith(",refit")


def rows_of(run: Path) -> list[dict]:
    """The training plans of a run folder (its validation seeds left out) and its DAgger rows."""
    rows = [
        json.loads(line) for path in (run / "labels.jsonl", run / "dagger-1.jsonl") for line in open(path)
    ]
    return [row for row in rows if row["seed"] < VALIDATION_SEED_BASE]


def test_the_auto_expert_labels_feasible_plans_that_say_so(tmp_path):
    from planner.learning.general_labels import label_scenarios

    seeds = [TRAIN_SEED_BASE, TRAIN_SEED_BASE + 1]
    fixed = label_scenarios(tmp_path / "fixed.jsonl", seeds, SMALL)
    auto = label_scenarios(tmp_path / "auto.jsonl", seeds, SMALL, expert_seconds=0.5)
    for seed in seeds:
        model = Model(generate_scenario(seed, SMALL))
        assert auto[seed]["expert"] == "auto 0.5 s" and fixed[seed]["expert"] == "fixed"
        assert model.sum_aoi(model.complete(auto[seed]["actions"])) == pytest.approx(auto[seed]["sum_aoi"])


def test_best_labels_keep_the_least_replayed_g_per_seed_and_name_its_source():
    from planner.learning.general_labels import best_labels
    from planner.policies.baselines import make_policy
    from planner.search.auto import fallback_plan

    seed = TRAIN_SEED_BASE
    model = Model(generate_scenario(seed, SMALL))
    distance = model.complete(run_episode(model, make_policy("distance"))[1])
    fallback = model.complete(fallback_plan(model, model.initial_state()))
    liar = {"seed": seed, "sum_aoi": -1.0, "actions": distance, "seconds": 1.0, "expert": "liar"}
    dagger = {"seed": seed, "prefix": [0], "sum_aoi": -2.0, "actions": fallback, "seconds": 1.0}
    rows = best_labels([[liar, dagger]], [seed], SMALL, {"fallback": lambda m: fallback})
    replayed = {"liar": model.sum_aoi(distance), "fallback": model.sum_aoi(fallback)}
    # the claimed G (-1) is not trusted, DAgger's row (a prefix) is not an s(1) plan
    assert rows[0]["sum_aoi"] == pytest.approx(min(replayed.values()))
    assert rows[0]["expert"] == min(replayed, key=lambda name: (replayed[name], name != "liar"))
    assert rows[0]["seconds"] >= 1.0  # what every candidate cost
    with pytest.raises(KeyError, match=str(seed + 1)):
        best_labels([[liar]], [seed + 1], SMALL)


def test_dagger_with_the_auto_expert_is_never_worse_than_the_learners_own_rest(tmp_path):
    from planner.learning.general_labels import dagger_labels

    torch.manual_seed(0)
    learner = GeneralNetwork()  # untrained: its rest is easy to beat, but must never be beaten by less
    seeds = [TRAIN_SEED_BASE, TRAIN_SEED_BASE + 1]
    done = dagger_labels(
        tmp_path / "dagger.jsonl",
        lambda model: general_episode(learner, model)[1],
        seeds,
        SMALL,
        states_per_scenario=2,
        expert_seconds=0.3,
    )
    rows = [row for seed in seeds for row in done[seed]]
    assert rows
    for row in rows:
        model = Model(generate_scenario(row["seed"], SMALL))
        g = model.sum_aoi(model.complete(row["prefix"] + row["actions"]))
        assert g == pytest.approx(row["sum_aoi"]) and g <= row["learner_sum_aoi"] + 1e-9
