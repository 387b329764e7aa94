"""benchmarks/results/best_plans.json is verified, never trusted: every stored plan is replayed in
the twin (each action checked feasible) and must give the G stored beside it."""

import json
from pathlib import Path

import pytest

from twin.model import Model
from twin.scenario import load_scenario

BEST_PLANS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "best_plans.json"
PLANS = json.loads(BEST_PLANS.read_text())


def test_every_instance_of_scenarios_3_to_5_has_a_plan():
    expected = (
        [f"paper-3-e{2**k}" for k in range(11)]
        + [f"paper-4-tau{10 * k}" for k in range(1, 11)]
        + [f"paper-5-k{k}" for k in range(5)]
    )
    assert sorted(PLANS) == sorted(expected)


@pytest.mark.parametrize("name", sorted(PLANS))
def test_a_stored_plan_replays_to_its_stored_g(name):
    entry = PLANS[name]
    model = Model(load_scenario(name))
    assert len(entry["actions"]) == model.tau
    assert model.sum_aoi(entry["actions"]) == pytest.approx(
        entry["sum_aoi"], abs=1e-6
    )  # raises if infeasible
    assert [model.action_label(a) for a in entry["actions"]] == entry["labels"]


def test_the_stored_g_are_monotone_in_e_max():
    # a plan for e_max is feasible with the larger batteries of 2 e_max (benchmarks/best_plans.py
    # offers it there), so the best G known can only fall as e_max grows
    g = [PLANS[f"paper-3-e{2**k}"]["sum_aoi"] for k in range(11)]
    assert all(later <= earlier + 1e-9 for earlier, later in zip(g, g[1:]))
