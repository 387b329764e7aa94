"""`planner reproduce --quick`: every figure through the sweep, as PNG, CSV and markdown."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from planner.experiments.reproduce import FIGURE_TABLE, FIGURES, reproduce
from planner.experiments.sweep import read_results

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    # one worker: the sweep stores the same results from any number (test_sweep), and each figure's
    # pool spawns its workers afresh (torch's import, seconds each): 154 s -> 98 s at load 4.5-5
    seconds = reproduce(list(FIGURES), out, quick=True, workers=1, progress=False)
    return out, seconds


def rows_of(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_every_figure_is_a_png_a_csv_and_a_table(quick):
    out, seconds = quick
    assert set(seconds) == set(FIGURES)
    for name in FIGURES:
        assert (out / f"{name}.png").read_bytes()[:8] == PNG_SIGNATURE
        assert len(rows_of(out / f"{name}.csv")) >= 2
        text = (out / f"{name}.md").read_text()
        assert text.startswith(f"## {FIGURE_TABLE[name].title}\n")
        assert name == "fig4" or text.count("\n|---|") == 1 and text.count("\n| ") >= 3
    index = (out / "README.md").read_text()
    assert all(f"({name}.png)" in index for name in FIGURES)


@pytest.mark.slow
def test_fig3_curves_end_at_the_exact_optimum_the_sweep_stored(quick):
    out, _ = quick
    stored = {r["scenario"]: r for r in read_results(out / "sweeps" / "fig3-quick")}
    assert stored["paper-1-y5"]["bound"] == 14.0 and stored["paper-1-y10"]["bound"] == 31.0
    curves = rows_of(out / "fig3.csv")
    for name, row in stored.items():
        last = [r for r in curves if r["scenario"] == name][-1]
        assert float(last["greedy_sum_aoi"]) >= row["bound"]
        assert int(last["env_steps"]) == row["env_steps"]
    assert "| paper-1-y5 | 14 |" in (out / "fig3.md").read_text()


@pytest.mark.slow
def test_fig4_route_is_the_stored_policy_flown_in_the_twin(quick):
    out, _ = quick
    (row,) = read_results(out / "sweeps" / "fig4-quick")
    route = rows_of(out / "fig4.csv")
    assert len(route) == 16  # paper-2: tau = 16 slots
    assert (route[0]["x"], route[0]["y"]) == ("0", "5")  # L_i
    scheduled = [r for r in route if r["scheduled_node"] != "0"]
    text = (out / "fig4.md").read_text()
    g = f"{row['sum_aoi']['dqn']:.2f}".rstrip("0").rstrip(".")
    assert f"DQN G = {g} (seed 0)" in text
    if scheduled:
        assert len(scheduled) == text.count("\n| ") - 1  # the table: header, a row each
    else:
        assert "The route schedules no update." in text


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, axis, values",
    [("fig5a", "e_max", ["1", "1024"]), ("fig5b", "tau", ["10", "20"]), ("fig5c", "k", ["0", "4"])],
)
def test_fig5_tables_hold_the_sweep_g_of_every_policy(quick, name, axis, values):
    out, _ = quick
    stored = {r["scenario"]: r for r in read_results(out / "sweeps" / f"{name}-quick")}
    table = rows_of(out / f"{name}.csv")
    assert [r[axis] for r in table] == values
    for r in table:
        g = stored[r["scenario"]]["sum_aoi"]
        for policy, column in (("dqn", "DQN"), ("distance", "distance"), ("random", "random")):
            assert float(r[column]) == pytest.approx(g[policy], abs=0.005)
        # the best known plan is at least as good as the bound job's and the DQN's; the certified
        # lower bound lies below it
        best = float(r["best known"])
        assert best <= stored[r["scenario"]]["bound"] + 0.005 and best <= float(r["DQN"]) + 0.005
        assert float(r["lower bound"]) <= best + 0.005


@pytest.mark.slow
def test_fig5b_exact_bound_is_the_known_optimum(quick):
    out, _ = quick
    table = {r["scenario"]: r for r in rows_of(out / "fig5b.csv")}
    assert table["paper-4-tau10"]["best known method"] == "exact"
    assert float(table["paper-4-tau10"]["best known"]) == pytest.approx(20.67, abs=0.005)
    # the lower-bound search finishes on tau = 10: the bound is the optimum, the gap zero
    assert float(table["paper-4-tau10"]["lower bound"]) == pytest.approx(20.67, abs=0.005)
    assert table["paper-4-tau10"]["best known gap to lower bound"] == "+0.0%"


@pytest.mark.slow
def test_a_second_run_resumes_the_stored_sweeps(quick):
    out, _ = quick
    before = read_results(out / "sweeps" / "fig5b-quick")
    reproduce(["fig5b"], out, quick=True, progress=False)
    assert read_results(out / "sweeps" / "fig5b-quick") == before


def test_unknown_figure_is_refused_with_the_known_ones():
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "reproduce", "--figure", "fig9"], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert "fig3" in result.stderr and "fig5c" in result.stderr
    assert "Traceback" not in result.stderr
