"""`planner train SCENARIO --init general`: the general model's plan distilled first, then training."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from test_cli import run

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


def metrics_rows(out):
    with open(out / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_init_general_starts_from_the_general_models_plan_and_records_it(tmp_path, general_model):
    network, path = general_model
    general_g, _ = run_episode(Model(PRESETS["paper-2"]), GeneralPolicy(network, {}))
    out = tmp_path / "run"
    result = train(
        "paper-2",
        steps=128,
        out_dir=out,
        progress=False,
        certify=False,
        init=f"general:{path}",
        bound=(82.0, True),
    )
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
    kwargs = dict(out_dir=out, progress=False, certify=False, init=f"general:{path}", bound=(82.0, True))
    train("paper-2", steps=64, **kwargs)
    first = json.loads((out / "resume.json").read_text())["init"]
    result = train("paper-2", steps=192, resume=True, **kwargs)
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
