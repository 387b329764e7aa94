"""Learning from a demonstration (DQfD, issue 17): the plan's transitions, the margin loss, `--demo`."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch
from test_cli import PAPER_2_OPTIMUM, run

from planner.learning.dqn import DQNConfig, Learner, demonstration, large_margin_loss
from planner.learning.presets import preset_config
from planner.learning.train import demo_plan, train
from planner.policies.simulate import ActionsFileError, parse_actions
from twin.env import encode_observation
from twin.model import Model
from twin.scenario import PRESETS


def paper_2_plan() -> tuple[Model, list[int]]:
    model = Model(PRESETS["paper-2"])
    return model, model.complete(parse_actions(model, PAPER_2_OPTIMUM))


def test_margin_loss_is_zero_only_where_the_plans_action_is_a_margin_below_every_feasible_other():
    actions = torch.tensor([0, 0, 1])
    q = torch.tensor([[1.0, 2.5, 9.0], [1.0, 1.5, 9.0], [3.0, 1.0, 0.0]])
    mask = torch.tensor([[True, True, True], [True, True, True], [True, True, False]])
    per_row = [
        float(large_margin_loss(q[i : i + 1], actions[i : i + 1], mask[i : i + 1], 1.0)) for i in range(3)
    ]
    # row 0: 1.0 <= 2.5 - 1; row 1: 1.0 > 1.5 - 1 by 0.5; row 2: the 0.0 is infeasible, 1.0 <= 3.0 - 1
    assert per_row == pytest.approx([0.0, 0.5, 0.0])
    assert float(large_margin_loss(q, actions, mask, 1.0)) == pytest.approx(0.5 / 3)


def test_demonstration_rows_are_the_plans_cost_to_go_in_cost_units():
    model, actions = paper_2_plan()
    config = DQNConfig()
    demo = demonstration(model, actions, config, torch.device("cpu"))
    unit = float(model.weights @ model.aoi_max)
    states, _ = model.rollout(actions)
    slots = len(demo.costs)  # up to arrival at L_f, where the batched twin ends the episode
    assert model.arrived(states[slots]) and not any(model.arrived(s) for s in states[1:slots])
    assert float(demo.costs[0]) * unit == pytest.approx(82.0)  # from s(1): G itself
    assert bool(demo.dones.all())  # summed to the end: nothing to bootstrap
    assert torch.equal(demo.obs[3], torch.as_tensor(encode_observation(model, states[3])))
    assert demo.actions.tolist() == actions[:slots]
    assert bool(demo.mask[torch.arange(slots), demo.actions].all())  # every plan action feasible


def test_demonstration_n_step_rows_bootstrap_from_n_slots_later():
    model, actions = paper_2_plan()
    demo = demonstration(model, actions, replace(DQNConfig(), demo_n_step=2), torch.device("cpu"))
    states, costs = model.rollout(actions)
    unit = float(model.weights @ model.aoi_max)
    assert float(demo.costs[0]) * unit == pytest.approx(costs[0] + costs[1])
    assert float(demo.dones[0]) == 0.0 and float(demo.discounts[0]) == 1.0
    assert torch.equal(demo.next_obs[0], torch.as_tensor(encode_observation(model, states[2])))
    assert float(demo.dones[-1]) == 1.0


def test_pretraining_on_the_demonstration_makes_the_greedy_policy_follow_it():
    from planner.learning.dqn import greedy_episode

    model, actions = paper_2_plan()
    config = replace(DQNConfig(), demo="x", demo_pretrain_steps=300)
    learner = Learner(model, config, seed=0, device=torch.device("cpu"))
    learner.demo = demonstration(model, actions, config, learner.device)
    before, _ = greedy_episode(learner.online, model)
    learner.pretrain()
    after, greedy = greedy_episode(learner.online, model)
    assert before > 82.0 and after == 82.0
    assert greedy[: len(learner.demo.actions)] == learner.demo.actions.tolist()


def test_pretraining_stops_once_the_greedy_policy_plays_the_demonstration():
    from planner.learning.dqn import PRETRAIN_CHECK_STEPS, greedy_episode

    model, actions = paper_2_plan()
    config = replace(DQNConfig(), demo="x", demo_pretrain_steps=6 * PRETRAIN_CHECK_STEPS)
    learner = Learner(model, config, seed=0, device=torch.device("cpu"))
    learner.demo = demonstration(model, actions, config, learner.device)
    checks = []

    def follows() -> bool:
        checks.append(greedy_episode(learner.online, model)[0])
        return checks[-1] == 82.0

    taken = learner.pretrain(follows)
    # it stopped at the first check that saw the plan's G, well before the cap
    assert taken == len(checks) * PRETRAIN_CHECK_STEPS < config.demo_pretrain_steps
    assert checks[-1] == 82.0 and all(g > 82.0 for g in checks[:-1])
    assert learner.pretrain(lambda: False) == config.demo_pretrain_steps  # never follows: the cap


def test_pretraining_asks_at_the_first_step_where_every_demonstrated_action_is_greedy():
    from planner.learning.dqn import greedy_episode, masked_argmin

    model, actions = paper_2_plan()
    config = replace(DQNConfig(), demo="x")
    learner = Learner(model, config, seed=0, device=torch.device("cpu"))
    learner.demo = demonstration(model, actions, config, learner.device)
    checks = []

    def follows() -> bool:
        checks.append(greedy_episode(learner.online, model)[0])
        return checks[-1] <= 82.0

    taken = learner.pretrain(follows, 5_000, check_steps=5_000, learning_rate=3e-2, check_on_agreement=True)
    # never at a periodic check (5000): only where the greedy actions agreed, and it then plays the plan
    assert 0 < taken < 5_000 and checks[-1] == 82.0
    with torch.no_grad():
        greedy = masked_argmin(learner.online(learner.demo.obs), learner.demo.mask)
    assert torch.equal(greedy, learner.demo.actions)
    assert learner.optimizer.param_groups[0]["lr"] == config.learning_rate  # back to the TD learner's


def test_the_demonstrations_exact_rows_skip_the_bootstrap_with_the_same_loss():
    from planner.learning.dqn import td_target

    model, actions = paper_2_plan()
    config = replace(DQNConfig(), demo="x")
    learner = Learner(model, config, seed=0, device=torch.device("cpu"))
    exact = demonstration(model, actions, config, learner.device)
    assert exact.exact and not demonstration(model, actions, replace(config, demo_n_step=2)).exact
    learner.demo = exact
    d = exact
    bootstrapped = td_target(
        learner.online, learner.target, d.costs, d.next_obs, d.next_mask, d.dones, d.discounts
    )
    assert torch.equal(bootstrapped, d.costs)  # done rows: the target is the row's own cost
    q_all = learner.online(d.obs)
    q = q_all.gather(1, d.actions[:, None]).squeeze(1)
    expected = torch.nn.functional.smooth_l1_loss(q, bootstrapped) + large_margin_loss(
        q_all, d.actions, d.mask, config.demo_margin
    )
    assert float(learner.demo_loss().detach()) == pytest.approx(float(expected.detach()), rel=1e-6)


def test_demo_plan_reads_pairs_integers_and_plans_by_scenario_name(tmp_path):
    model, actions = paper_2_plan()
    pairs, ints, by_name = (tmp_path / f"{n}.json" for n in ("pairs", "ints", "by_name"))
    pairs.write_text(json.dumps(PAPER_2_OPTIMUM))
    ints.write_text(json.dumps(actions))
    by_name.write_text(json.dumps({"paper-2": {"sum_aoi": 82.0, "actions": actions}}))
    for path in (pairs, ints, by_name):
        assert demo_plan(model, str(path)) == (actions, 82.0)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"paper-1-y5": {"actions": [0]}}))
    with pytest.raises(ActionsFileError, match="no plan for paper-2"):
        demo_plan(model, str(other))


def test_train_with_demo_records_the_plans_g_and_starts_at_it(tmp_path):
    result = train("paper-2", preset="demo", steps=64, out_dir=tmp_path, progress=False, certify=False)
    metadata = json.loads((tmp_path / "dqn.json").read_text())
    assert metadata["demo_sum_aoi"] == 82.0 and metadata["config"]["demo"] == "auto"
    assert result.sum_aoi == 82.0 and result.lower_bound is None


def test_demo_preset_is_default_plus_the_demonstration_and_a_shorter_run():
    scenario = PRESETS["paper-4-tau20"]
    demo, default = preset_config("demo", scenario), preset_config("default", scenario)
    assert demo.demo == "auto" and default.demo == ""
    assert replace(demo, demo="", demo_pretrain_steps=0, total_steps=default.total_steps) == default


def test_cli_demo_file_that_is_missing_is_one_line_and_exit_2(capsys, tmp_path):
    code, _, err = run(
        capsys, "train", "paper-2", "--demo", str(tmp_path / "none.json"), "--out", str(tmp_path)
    )
    assert code == 2 and "none.json: cannot be read" in err and len(err.strip().splitlines()) == 1


def test_a_sweep_grid_may_name_the_demonstration_and_refuses_an_empty_one():
    from planner.experiments.sweep import SpecError, spec_from_dict

    spec = {"name": "d", "scenarios": ["paper-2"], "seeds": 1, "policies": ["dqn"], "bound": "none"}
    train_section = {"preset": "demo", "steps": 64, "grid": {"demo": ["plans.json", "auto"]}}
    assert spec_from_dict({**spec, "train": train_section}).grid == (("demo", ("plans.json", "auto")),)
    with pytest.raises(SpecError, match="'auto' or the path of a plan JSON"):
        spec_from_dict({**spec, "train": {**train_section, "grid": {"demo": [""]}}})


def test_cli_demo_file_that_is_not_text_is_one_line_and_exit_2(capsys, tmp_path):
    binary = tmp_path / "plan.json"
    binary.write_bytes(b"\xff\xfe\x00\x01 not a plan")
    code, _, err = run(capsys, "train", "paper-2", "--demo", str(binary), "--out", str(tmp_path))
    assert code == 2 and "plan.json: not a text file" in err and len(err.strip().splitlines()) == 1
