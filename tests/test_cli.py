"""The `planner` CLI: JSON outputs, and one clear line with exit 2 for every user mistake."""

import json
import subprocess
import sys

import pytest
import yaml

from planner.cli import main
from twin.model import theorem1_bounds
from twin.scenario import PRESETS

# paper-2's optimal route (docs/model.md): north to y = 8, node 1 from (2, 8), node 2 from (8, 8), L_f.
PAPER_2_OPTIMUM = (
    [["N", 0]] * 3
    + [["E", 0]] * 2
    + [["E", 1]]
    + [["E", 0]] * 5
    + [["S", 2]]
    + [["S", 0]] * 2
    + [["E", 0]] * 2
)


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def actions_file(tmp_path, pairs):
    path = tmp_path / "actions.json"
    path.write_text(json.dumps(pairs))
    return str(path)


def test_scenarios_lists_every_preset(capsys):
    code, out, _ = run(capsys, "scenarios", "--json")
    assert code == 0
    assert [row["name"] for row in json.loads(out)] == list(PRESETS)


def test_scenarios_name_prints_yaml_that_loads_back(capsys):
    code, out, _ = run(capsys, "scenarios", "paper-4-tau30")
    assert code == 0
    assert yaml.safe_load(out) == PRESETS["paper-4-tau30"].to_dict()


def test_simulate_the_paper_2_optimum_gives_82(capsys, tmp_path):
    code, out, _ = run(
        capsys, "simulate", "paper-2", "--actions", actions_file(tmp_path, PAPER_2_OPTIMUM), "--json"
    )
    assert code == 0
    result = json.loads(out)
    assert result["sum_aoi"] == 82
    assert len(result["slots"]) == 16
    first, sixth = result["slots"][0], result["slots"][5]
    assert first == {
        "slot": 1,
        "cell": [0, 5],
        "aoi": [1, 1],
        "battery": [5, 5],
        "slack": 6,
        "action": ["N", 0],
        "cost": 1.0,
    }
    assert sixth["cell"] == [2, 8] and sixth["action"] == ["E", 1]
    assert result["slots"][6]["battery"] == [0, 5]  # e_T = 1 + 0 + 2^2 = 5 quanta from (2, 8)
    assert result["slots"][6]["aoi"] == [1, 7]


def test_simulate_fills_the_slots_after_arrival(capsys, tmp_path):
    pairs = [["E", 0]] * 10  # straight to L_f, arriving at slot 11 of 16
    code, out, _ = run(capsys, "simulate", "paper-2", "--actions", actions_file(tmp_path, pairs), "--json")
    assert code == 0
    result = json.loads(out)
    assert [s["action"] for s in result["slots"][10:]] == [["I", 0]] * 6
    assert result["sum_aoi"] == sum(range(1, 17))


def test_simulate_prints_a_trace_table(capsys, tmp_path):
    code, out, _ = run(capsys, "simulate", "paper-2", "--actions", actions_file(tmp_path, PAPER_2_OPTIMUM))
    assert code == 0
    assert out.splitlines()[-1] == "sum-AoI G = 82  (final cell (10, 5))"


@pytest.mark.parametrize(
    "pairs, message",
    [
        (
            [["I", 0]] * 7,
            "slot 7: move I to [0, 5] leaves 10 cells to the final cell [10, 5] with only 9 slots left",
        ),
        ([["E", 1]], "slot 1: node 1 needs 30 quanta to send from the UAV's cell [0, 5] but has 5"),
        ([["X", 0]], "entry 0 (slot 1): move 'X' is not one of N S E W I"),
        ([["E", 3]], "entry 0 (slot 1): node 3 is not an integer in 0..2"),
        ({"E": 0}, "expected a JSON list of [move, node] pairs"),
        ([["E", 0]] * 3, "slot 4: the actions end here, but the UAV is at [3, 5]"),
    ],
)
def test_simulate_refuses_bad_actions_with_exit_2(capsys, tmp_path, pairs, message):
    code, out, err = run(capsys, "simulate", "paper-2", "--actions", actions_file(tmp_path, pairs))
    assert code == 2
    assert out == ""
    assert message in err
    assert err.startswith("planner: error: ") and err.count("\n") == 1


def test_unknown_scenario_is_one_line_and_exit_2(capsys, tmp_path):
    code, _, err = run(capsys, "simulate", "nowhere.yaml", "--actions", actions_file(tmp_path, []))
    assert code == 2
    assert err == (
        "planner: error: nowhere.yaml: not a preset name and no such file "
        "(`planner scenarios` lists the presets)\n"
    )


def test_missing_actions_file_is_one_line_and_exit_2(capsys, tmp_path):
    code, _, err = run(capsys, "simulate", "paper-2", "--actions", str(tmp_path / "none.json"))
    assert code == 2
    assert "none.json: cannot be read: No such file or directory" in err


def test_console_script_runs_in_a_fresh_process():
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "scenarios", "paper-1-y5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0
    assert yaml.safe_load(result.stdout)["nodes"][0]["cell"] == [5, 5]


def test_the_train_command_offers_exactly_the_training_presets():
    from planner.learning.presets import TRAINING_PRESETS
    from planner.learning.train_args import TRAINING_PRESET_NAMES

    assert sorted(TRAINING_PRESET_NAMES) == sorted(TRAINING_PRESETS)


def test_solve_paper_2_proves_82_and_its_actions_simulate_to_82(capsys, tmp_path):
    code, out, _ = run(capsys, "solve", "paper-2", "--method", "exact", "--json")
    assert code == 0
    result = json.loads(out)
    assert (result["sum_aoi"], result["method"], result["optimal"]) == (82, "exact", True)
    assert set(result) == {
        "sum_aoi",
        "actions",
        "method",
        "lower_bound",
        "gap",
        "lower_bound_method",
        "optimal",
        "seconds",
        "lower_bound_seconds",
    }
    assert (result["lower_bound"], result["gap"]) == (82, 0.0)
    code, out, _ = run(
        capsys, "simulate", "paper-2", "--actions", actions_file(tmp_path, result["actions"]), "--json"
    )
    assert json.loads(out)["sum_aoi"] == 82


def test_solve_defaults_to_auto_which_proves_82_and_says_why(capsys, tmp_path):
    code, out, err = run(capsys, "solve", "paper-2", "--plan-seconds", "3", "--json")
    assert code == 0
    result = json.loads(out)
    assert result["sum_aoi"] == 82 and result["optimal"] is True
    assert "optimal" in result["reason"] and result["candidates"]["fallback"] > 82
    assert "-- Planning paper-2 (auto, budget 3 s)" in err
    code, out, _ = run(
        capsys, "simulate", "paper-2", "--actions", actions_file(tmp_path, result["actions"]), "--json"
    )
    assert json.loads(out)["sum_aoi"] == 82


@pytest.mark.parametrize("seconds", ["0", "-1", "nan"])
def test_a_plan_budget_that_is_not_positive_is_one_line_and_exit_2(capsys, seconds):
    code, _, err = run(capsys, "solve", "paper-2", "--plan-seconds", seconds)
    assert code == 2 and "--plan-seconds" in err and err.count("\n") == 1


@pytest.mark.parametrize("scenario, optimum", [("paper-1-y5", 14), ("paper-1-y10", 31)])
def test_solve_scenario_1_optima(capsys, scenario, optimum):
    code, out, _ = run(capsys, "solve", scenario, "--json")
    assert code == 0 and json.loads(out)["sum_aoi"] == optimum


def test_beam_on_paper_2_finds_at_best_the_optimum(capsys):
    code, out, _ = run(capsys, "solve", "paper-2", "--method", "beam", "--json")
    result = json.loads(out)
    assert code == 0 and result["method"] == "beam" and result["sum_aoi"] >= 82


def test_solve_beam_json_gives_a_certified_bound_and_gap_and_optimal_only_where_they_meet(capsys):
    """paper-4-tau20: the lower-bound search, pruned by the beam's G, finishes within the budget."""
    code, out, _ = run(capsys, "solve", "paper-4-tau20", "--method", "beam", "--json")
    result = json.loads(out)
    optimum = 158 / 3  # test_solver's test_scenario_4_tau_20_exact_optimum
    assert code == 0 and result["method"] == "beam"
    assert result["lower_bound"] == pytest.approx(optimum)
    assert result["gap"] == pytest.approx((result["sum_aoi"] - optimum) / optimum)
    assert result["optimal"] == (result["sum_aoi"] == pytest.approx(optimum))
    assert result["lower_bound_method"] == "exact"


def test_exact_pruned_by_a_given_g_proves_it_or_finds_better_and_tables_can_be_wider(capsys):
    """paper-2's optimum 82: pruned by 82 the exact search proves it (with wider tables too), pruned
    by 84 it finds 82, and below 82 no schedule exists: one line, exit 2."""
    for bound, entries in [("82", "150000"), ("84", "150000"), ("82", "400000")]:
        code, out, _ = run(
            capsys,
            "solve",
            "paper-2",
            "--method",
            "exact",
            "--upper-bound",
            bound,
            "--search-entries",
            entries,
            "--json",
        )
        result = json.loads(out)
        assert code == 0 and (result["sum_aoi"], result["optimal"]) == (82, True)
    code, out, err = run(capsys, "solve", "paper-2", "--method", "exact", "--upper-bound", "81.5")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("planner: error: --upper-bound 81.5: no schedule has G <= 81.5")


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--upper-bound", "90"], "are for --method exact"),
        (["--search-entries", "300000"], "are for --method exact"),
        (["--method", "beam", "--search-entries", "300000"], "--search-entries is for --method exact"),
        (["--method", "exact", "--upper-bound", "-1"], "--upper-bound must be a G >= 0, got -1"),
        (["--method", "exact", "--upper-bound", "inf"], "--upper-bound must be a G >= 0, got inf"),
    ],
)
def test_exact_only_options_elsewhere_or_absurd_are_one_line_and_exit_2(capsys, argv, says):
    code, out, err = run(capsys, "solve", "paper-2", *argv)
    assert code == 2 and out == "" and err.count("\n") == 1 and says in err


@pytest.mark.parametrize("option", ["--bound-states", "--bound-entries", "--search-entries"])
def test_solve_bound_budgets_must_be_positive_numbers(option):
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "solve", "paper-2", option, "0"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert f"{option}: expected a positive whole number, got '0'" in result.stderr


def test_eval_reports_the_policy_mean_spread_and_episodes(capsys):
    code, out, _ = run(
        capsys, "eval", "paper-4-tau20", "--policy", "random", "--episodes", "50", "--seed", "3", "--json"
    )
    assert code == 0
    result = json.loads(out)
    assert result["policy"] == "random" and result["episodes"] == 50
    assert result["sum_aoi_std"] > 0
    lo, hi = theorem1_bounds(3, 20, 50)
    assert lo <= result["sum_aoi_min"] <= result["sum_aoi_mean"] <= result["sum_aoi_max"] <= hi
    again = json.loads(
        run(
            capsys, "eval", "paper-4-tau20", "--policy", "random", "--episodes", "50", "--seed", "3", "--json"
        )[1]
    )
    assert again == result  # seeded: the same episodes


def test_eval_exact_is_the_optimum(capsys):
    code, out, _ = run(capsys, "eval", "paper-2", "--policy", "exact", "--json")
    assert code == 0
    assert json.loads(out) == {
        "policy": "exact",
        "sum_aoi_mean": 82.0,
        "sum_aoi_std": 0.0,
        "episodes": 1,
        "sum_aoi_min": 82.0,
        "sum_aoi_max": 82.0,
    }


def test_eval_unknown_policy_is_one_line_and_exit_2(capsys):
    code, _, err = run(capsys, "eval", "paper-2", "--policy", "greedy")
    assert code == 2 and err.startswith("planner: error: ") and "greedy" in err


def test_an_exact_solve_past_its_time_limit_is_one_line_pointing_to_beam(capsys):
    code, out, err = run(capsys, "solve", "paper-4-tau100", "--method", "exact", "--time-limit", "0.5")
    assert code == 2 and out == ""
    assert err.startswith("planner: error: the exact search ") and "--method beam" in err
    assert err.count("\n") == 1
