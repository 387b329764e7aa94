"""`planner reproduce`: the paper's figures, each from a sweep, as PNG + CSV + a markdown table.

| figure  | what it shows                                                            | sweep          |
| ------- | ------------------------------------------------------------------------ | -------------- |
| `fig3`  | DQN convergence on paper-1-y5..y10, the exact optimum as a line         | 6 scenarios x 5 seeds |
| `fig4`  | the DQN's paper-2 route on the grid, its scheduled updates marked       | paper-2 x 5 seeds |
| `fig5a` | G of DQN, distance, random walk, best known plan, certified lower bound vs e_max | paper-3-* |
| `fig5b` | the same against the horizon tau                                        | paper-4-*      |
| `fig5c` | the same against the spread k of the nodes                              | paper-5-*      |

Every figure runs through `planner.sweep.run_sweep`, so `--workers` and `--ray` apply, a stopped
run resumes where it stopped (the sweep database in OUT/sweeps/FIGURE/ keeps finished trials), and
`--quick` is the same pipeline on fewer instances with tiny budgets (for tests).
"""

from __future__ import annotations

import csv
import math
import re
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from planner.search.bounds import RELAXED_TABLE_ENTRIES
from planner.search.solver import EXACT_SEARCH_ENTRIES

FIGURES = ("fig3", "fig4", "fig5a", "fig5b", "fig5c")
DEFAULT_OUT = Path("reproduce")
# Scenarios 3-5 train the `demo` preset (DQfD on the stored best plan, BEST_PLANS below; its own
# length: 100 steps per slot, seconds at tau = 100), 3 seeds: without the plan the default preset's
# shipped models stay 10-35% above the best known plans at 3000 steps per slot
# (benchmarks/results/learner_gap.md).
FIG5_PRESET = "demo"
FIG5_SEEDS = 3
# The demonstration of each Fig. 5 instance: the repository's stored best plans (replayed, never
# trusted: tests/test_best_plans.py), where auto's deterministic plan is 5-25% worse (paper-4-tau60
# to tau100, paper-5-k4, paper-3-e16..e128); auto's plan where the file is not there.
BEST_PLANS = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "best_plans.json"
# The bound of each instance: the exact optimum where the exact search, pruned by auto's plan,
# proves it in FIG5_EXACT_SECONDS; it is tried only where it is known to end in minutes (tau <= 80,
# with the dual tables of FIG5_EXACT_ENTRIES, pruned by the stored plan: paper-4-tau60 in 54 s,
# tau70 in 137 s, tau80 in 170 s; or batteries of at most 4 quanta: paper-3-e4 proves in 92 s),
# elsewhere it runs out of memory or time. Everywhere else: `certified_lower_bound`.
FIG5_EXACT_SECONDS = 600.0
FIG5_EXACT_MAX_SLOTS = 80
# (up to tau, one slot's dual table): wider tables (a larger AoI cap) where the horizon is longer.
FIG5_EXACT_ENTRIES = ((40, RELAXED_TABLE_ENTRIES), (60, EXACT_SEARCH_ENTRIES), (80, 2_500_000))
FIG5_EXACT_MAX_BATTERY = 4
# States the lower-bound search of each Fig. 5 instance expands (certified_lower_bound: 2M took
# 16-160 s an instance, 26 min in all, at load 1.5-6.7; 500k keeps the certifier beside the
# sweep); the quick run takes only the rank relaxation and a short search.
FIG5_BOUND_STATES = 500_000
FIG5_BOUND_STATES_QUICK = 5_000
RANDOM_EPISODES = 1_000
QUICK = {"steps": 1_500, "random_episodes": 20, "seeds": 1}
# Colours and markers of a policy in every figure.
STYLE = {
    "dqn": ("tab:blue", "o", "DQN"),
    "distance": ("tab:orange", "s", "distance-based"),
    "random": ("tab:green", "^", "random walk"),
    "best": ("black", "", "best known plan"),
    "lower_bound": ("tab:red", "", "certified lower bound"),
}


@dataclass(frozen=True)
class Figure:
    name: str
    title: str
    spec: Callable[[bool], dict]  # quick -> sweep spec (as parsed from YAML)
    render: Callable[[list[dict], Path, bool], str]  # rows, out dir, quick -> markdown


def _paper1(quick: bool) -> dict:
    names = ["paper-1-y5", "paper-1-y10"] if quick else [f"paper-1-y{y}" for y in range(5, 11)]
    return {
        "name": "fig3",
        "scenarios": names,
        "seeds": QUICK["seeds"] if quick else 5,
        "policies": ["dqn"],
        "bound": "exact",
        "train": _train(quick, None),
    }


def _paper2(quick: bool) -> dict:
    return {
        "name": "fig4",
        "scenarios": ["paper-2"],
        "seeds": QUICK["seeds"] if quick else 5,
        "policies": ["dqn", "distance"],
        "bound": "exact",
        "train": _train(quick, None),
    }


def _family(name: str, family: str, quick_members: list[str]) -> Callable[[bool], dict]:
    def spec(quick: bool) -> dict:
        episodes = QUICK["random_episodes"] if quick else RANDOM_EPISODES
        return {
            "name": name,
            "scenarios": quick_members if quick else [family],
            "seeds": QUICK["seeds"] if quick else FIG5_SEEDS,
            "policies": ["dqn", "distance", "random"],
            "episodes": {"random": episodes},
            "bound": "auto",
            "train": {"preset": "default", "steps": QUICK["steps"]} if quick else _fig5_train(),
        }

    return spec


def _train(quick: bool, steps_per_slot: int | None) -> dict:
    """The default preset; its own length (stopping at a proven optimum) unless told otherwise."""
    if quick:  # the trials' certified lower bounds from the rank relaxation: the dual tables cost minutes
        return {"preset": "default", "steps": QUICK["steps"], "relaxations": False}
    if steps_per_slot is None:
        return {"preset": "default"}
    return {"preset": "default", "steps_per_slot": steps_per_slot}


def _fig5_train() -> dict:
    """The demo preset, learning from the stored best plan where the repository has the file."""
    if BEST_PLANS.exists():
        return {"preset": FIG5_PRESET, "grid": {"demo": [str(BEST_PLANS)]}}
    return {"preset": FIG5_PRESET}


def stored_plan(model) -> tuple[list[int], float] | None:
    """The stored best plan of `model`'s scenario and its G replayed in the twin, or None."""
    if not BEST_PLANS.exists():
        return None
    import json

    entry = json.loads(BEST_PLANS.read_text(encoding="utf-8")).get(model.scenario.name)
    if entry is None:
        return None
    actions = model.complete(list(entry["actions"]))
    return actions, model.sum_aoi(actions)


def certify_instance(name: str, quick: bool) -> tuple[float, str, float]:
    """(best G found here, its method, the bound) of one Fig. 5 instance, for the figures' two lines:
    auto's plan in its deterministic budget, then the exact optimum where it is proven within
    FIG5_EXACT_SECONDS (the bound is then the optimum itself), else `certified_lower_bound` pruned
    by auto's G. Run in a process of its own beside the sweep (`reproduce`)."""
    from planner.search.auto import solve_auto_fixed
    from planner.search.lower_bound import certified_lower_bound
    from planner.search.solver import Solution, SolverTimeout, solve_exact
    from twin.model import Model
    from twin.scenario import load_scenario

    model = Model(load_scenario(name))
    stored = None if quick else stored_plan(model)
    if stored is not None:  # its G prunes the searches below; auto's deterministic plan costs minutes
        planned = Solution(stored[1], stored[0], "stored best plan", False, 0.0, 0)
    else:
        planned = solve_auto_fixed(model).solution
        if planned.optimal:
            return planned.sum_aoi, "exact", planned.sum_aoi
    scenario = model.scenario
    if not quick and (
        scenario.tau <= FIG5_EXACT_MAX_SLOTS
        or max(node.battery_quanta for node in scenario.nodes) <= FIG5_EXACT_MAX_BATTERY
    ):
        try:
            entries = next(
                (n for slots, n in FIG5_EXACT_ENTRIES if scenario.tau <= slots), RELAXED_TABLE_ENTRIES
            )
            optimum = solve_exact(
                model,
                upper_bound=planned.sum_aoi,
                time_limit_s=FIG5_EXACT_SECONDS,
                table_entries=entries,
            )
            return optimum.sum_aoi, "exact", optimum.sum_aoi
        except SolverTimeout:
            pass
    found = certified_lower_bound(
        model,
        state_budget=FIG5_BOUND_STATES_QUICK if quick else FIG5_BOUND_STATES,
        upper_bound=planned.sum_aoi,
        wide_relaxation=not quick,
        relaxations=not quick,
    )
    if found.method == "exact":
        return found.value, "exact", found.value
    return planned.sum_aoi, planned.method if stored is not None else "auto", found.value


# --- rendering --------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    import matplotlib.pyplot as plt

    return plt


def _write_csv(path: Path, header: list[str], rows: list[list]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)


def _markdown(header: list[str], rows: list[list]) -> str:
    from planner.experiments.sweep import markdown_table

    return "\n".join(markdown_table(header, rows)) + "\n"


def _g(value: float | None) -> str:
    return "" if value is None else f"{value:.2f}".rstrip("0").rstrip(".")


def _same(a: float, b: float) -> bool:
    from planner.learning.train import same_g

    return same_g(a, b)


def _by_scenario(rows: list[dict]) -> dict[str, list[dict]]:
    grouped: dict[str, list[dict]] = {}
    for row in rows:
        grouped.setdefault(row["scenario"], []).append(row)
    return {name: sorted(group, key=lambda r: r["seed"]) for name, group in grouped.items()}


def _curve(row: dict) -> list[tuple[int, float, float]]:
    """(env steps, wall s, greedy G) of every evaluation of a trial's training run."""
    if not row.get("metrics") or not Path(row["metrics"]).exists():
        return []
    with open(row["metrics"], newline="") as f:
        return [(int(r["env_steps"]), float(r["wall_s"]), float(r["sum_aoi"])) for r in csv.DictReader(f)]


def render_fig3(rows: list[dict], out: Path, quick: bool = False) -> str:
    """Greedy G against environment steps per scenario and seed, the exact optimum dashed."""
    plt = _pyplot()
    groups = _by_scenario(rows)
    columns = min(3, len(groups))
    figure_rows = -(-len(groups) // columns)
    fig, axes = plt.subplots(figure_rows, columns, figsize=(4.2 * columns, 3.2 * figure_rows), squeeze=False)
    csv_rows, table = [], []
    for ax, (name, group) in zip(axes.flat, groups.items()):
        optimum = group[0]["bound"]
        reached_steps, reached_seconds = [], []
        for row in group:
            curve = _curve(row)
            csv_rows += [[name, row["seed"], steps, wall_s, g] for steps, wall_s, g in curve]
            if curve:
                # greedy G holds from one evaluation to the next: steps, with the evaluations marked
                ax.plot(
                    [c[0] for c in curve],
                    [c[2] for c in curve],
                    lw=1,
                    alpha=0.8,
                    marker="o",
                    ms=3,
                    drawstyle="steps-post",
                    label=f"seed {row['seed']}",
                )
            first = next((c for c in curve if _same(c[2], optimum)), None)
            if first is not None:
                reached_steps.append(first[0])
                reached_seconds.append(first[1])
        ax.axhline(optimum, color="black", ls="--", lw=1, label=f"exact optimum {_g(optimum)}")
        ax.set(title=name, xlabel="environment steps", ylabel="greedy G")
        ax.set_xlim(left=0)
        ax.legend(fontsize=7)
        table.append(
            [
                name,
                _g(optimum),
                f"{len(reached_steps)}/{len(group)}",
                " ".join(_g(r["sum_aoi"]["dqn"]) for r in group),
                _median(reached_steps, "{:.0f}"),
                _median(reached_seconds, "{:.1f}"),
            ]
        )
    for ax in list(axes.flat)[len(groups) :]:
        ax.set_visible(False)
    fig.suptitle("Fig. 3: DQN convergence (greedy G of the default preset)")
    fig.tight_layout()
    fig.savefig(out / "fig3.png", dpi=120)
    plt.close(fig)
    _write_csv(out / "fig3.csv", ["scenario", "seed", "env_steps", "wall_s", "greedy_sum_aoi"], csv_rows)
    return _markdown(
        [
            "scenario",
            "exact optimum",
            "seeds at the optimum",
            "G per seed",
            "median steps to the optimum",
            "median seconds to the optimum",
        ],
        table,
    )


def _median(values: list[float], fmt: str) -> str:
    return fmt.format(statistics.median(values)) if values else "not reached"


def render_fig4(rows: list[dict], out: Path, quick: bool = False) -> str:
    """The best seed's greedy route on the grid: start, final, nodes, and the scheduled updates."""
    from planner.learning.dqn import DQNPolicy
    from planner.policies.base import run_episode
    from twin.model import MOVES, Model
    from twin.scenario import load_scenario

    best = min(rows, key=lambda r: (r["sum_aoi"]["dqn"], r["seed"]))
    scenario = load_scenario(best["scenario"])
    model = Model(scenario)
    policy = DQNPolicy.from_checkpoint(best["checkpoint"], scenario)
    sum_aoi, actions = run_episode(model, policy)
    states, _ = model.rollout(actions)

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    size = scenario.grid_size
    ax.set(
        xlim=(-0.5, size - 0.5),
        ylim=(-0.5, size - 0.5),
        aspect="equal",
        xticks=range(size),
        yticks=range(size),
        xlabel="x (cell)",
        ylabel="y (cell)",
    )
    ax.grid(True, lw=0.3)
    cells = [s.cell for s in states]
    ax.plot(
        [c[0] for c in cells],
        [c[1] for c in cells],
        "-",
        color="tab:blue",
        lw=2,
        label=f"DQN route (seed {best['seed']}), G = {_g(sum_aoi)}",
    )
    ax.plot(*scenario.start, "o", color="tab:green", ms=11, label="start L_i")
    ax.plot(*scenario.final, "s", color="tab:red", ms=11, label="final L_f")
    for m, node in enumerate(scenario.nodes, start=1):
        ax.plot(*node.cell, "^", color="tab:purple", ms=12)
        ax.annotate(f"node {m}", node.cell, textcoords="offset points", xytext=(6, 6))
    csv_rows, updates = [], []
    for n, (action, state) in enumerate(zip(actions, states), start=1):
        move, node = model.decode_action(action)
        x, y = state.cell
        csv_rows.append([n, x, y, MOVES[move], node, *state.aoi, *state.battery])
        if node:
            updates.append([n, f"({x},{y})", node])
            ax.plot(x, y, "*", color="gold", mec="black", ms=16)
            ax.annotate(
                f"n={n}: node {node}", (x, y), textcoords="offset points", xytext=(-10, -16), fontsize=8
            )
    ax.plot([], [], "*", color="gold", mec="black", ms=12, label="scheduled update")
    ax.legend(fontsize=8, loc="lower left")
    optimum = best["bound"]
    ax.set_title(f"Fig. 4: {scenario.name} route (exact optimum {_g(optimum)})")
    fig.tight_layout()
    fig.savefig(out / "fig4.png", dpi=120)
    plt.close(fig)
    nodes = range(1, scenario.num_nodes + 1)
    _write_csv(
        out / "fig4.csv",
        [
            "slot",
            "x",
            "y",
            "move",
            "scheduled_node",
            *[f"aoi_{m}" for m in nodes],
            *[f"battery_{m}" for m in nodes],
        ],
        csv_rows,
    )
    at_optimum = sum(_same(r["sum_aoi"]["dqn"], optimum) for r in rows)
    header = (
        f"DQN G = {_g(sum_aoi)} (seed {best['seed']}); exact optimum {_g(optimum)}; "
        f"{at_optimum}/{len(rows)} seeds at the optimum; distance-based "
        f"{_g(best['sum_aoi'].get('distance'))}.\n\n"
    )
    if not updates:
        return header + "The route schedules no update.\n"
    return header + _markdown(["slot", "cell", "scheduled node"], updates)


_SPREAD = re.compile(r"-k(\d+)$")


def _family_renderer(name: str, axis: str, label: str, log: bool) -> Callable:
    def x_of(row: dict) -> float:
        from twin.scenario import load_scenario

        if axis == "k":
            match = _SPREAD.search(row["scenario"])
            return float(match.group(1)) if match else float("nan")
        scenario = load_scenario(row["scenario"])
        return float(scenario.tau if axis == "tau" else scenario.nodes[0].battery_quanta)

    def render(rows: list[dict], out: Path, quick: bool = False, certified: dict | None = None) -> str:
        plt = _pyplot()
        points = []
        for scenario, group in _by_scenario(rows).items():
            g = {p: statistics.median(r["sum_aoi"][p] for r in group) for p in ("dqn", "distance", "random")}
            found = (certified or {}).get(scenario) or certify_instance(scenario, quick)
            best, method, lower = _best_and_lower_bound(group, found)
            points.append((x_of(group[0]), scenario, g, best, method, lower))
        points.sort()
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        xs = [p[0] for p in points]
        seeds = max(len(group) for group in _by_scenario(rows).values())
        for policy in ("dqn", "distance", "random"):
            colour, marker, text = STYLE[policy]
            if policy == "dqn":
                text = _dqn_label(rows, seeds)
            ax.plot(xs, [p[2][policy] for p in points], marker=marker, color=colour, label=text)
        colour, _, text = STYLE["best"]
        methods = sorted({p[4] for p in points})
        ax.plot(xs, [p[3] for p in points], "--", color=colour, label=f"{text} ({', '.join(methods)})")
        colour, _, text = STYLE["lower_bound"]
        ax.plot(xs, [p[5] for p in points], ":", color=colour, label=f"{text} (the optimum where proven)")
        if log:
            ax.set_xscale("log", base=2)
        ax.set(xlabel=label, ylabel="G (weighted sum AoI)")
        ax.legend(fontsize=8)
        ax.set_title(f"Fig. {name[3:]}: G against {label}")
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=120)
        plt.close(fig)
        header = [
            axis,
            "scenario",
            "DQN",
            "distance",
            "random",
            "best known",
            "best known method",
            "lower bound",
            "DQN below distance",
            "DQN below random",
            "DQN gap to lower bound",
            "best known gap to lower bound",
        ]
        table = []
        for x, scenario, g, best, method, lower in points:
            table.append(
                [
                    f"{x:g}",
                    scenario,
                    _g(g["dqn"]),
                    _g(g["distance"]),
                    _g(g["random"]),
                    _g(best),
                    method,
                    _g(lower),
                    _percent(g["dqn"], g["distance"]),
                    _percent(g["dqn"], g["random"]),
                    _gap(g["dqn"], lower),
                    _gap(best, lower),
                ]
            )
        _write_csv(out / f"{name}.csv", header, table)
        return _markdown(header, table)

    return render


def _best_and_lower_bound(group: list[dict], certified: tuple[float, str, float]) -> tuple[float, str, float]:
    """(best known G, the method that reached it, its bound) of one Fig. 5 instance: the least G of
    the sweep's bound job, every plan its trials flew and `certify_instance`'s, and that bound."""
    found_g, found_method, lower = certified
    plans = {group[0]["bound_method"]: group[0]["bound"]} if group[0]["bound"] is not None else {}
    for policy in ("dqn", "distance"):
        plans[policy] = min(min(r["sum_aoi"][policy] for r in group), plans.get(policy, math.inf))
    method, best = min(plans.items(), key=lambda kv: kv[1])
    if found_g < best or _same(found_g, best):  # a tie credits the certifier's plan: the DQN learned it
        method, best = found_method, min(found_g, best)
    return best, method, lower


def _dqn_label(rows: list[dict], seeds: int) -> str:
    """The DQN line's name with how it was trained: its preset, and the demonstration if any."""
    presets = sorted({r.get("preset") or "default" for r in rows})
    demos = {(r.get("hyperparameters") or {}).get("demo", "auto") for r in rows}
    source = (
        "auto's plan" if demos == {"auto"} else "the stored best plans" if "auto" not in demos else "plans"
    )
    text = (
        f"DQN + demonstrations (DQfD on {source})" if presets == ["demo"] else f"DQN ({', '.join(presets)})"
    )
    return f"{text}, median of {seeds} seeds" if seeds > 1 else text


def _percent(ours: float, theirs: float) -> str:
    """How much lower ours is than theirs, in percent of theirs."""
    return f"{100.0 * (theirs - ours) / theirs:.1f}%"


def _gap(ours: float, bound: float | None) -> str:
    """Ours above a certified lower bound, in percent of it."""
    return "" if bound is None else f"{100.0 * (ours - bound) / bound:+.1f}%"


FIGURE_TABLE: dict[str, Figure] = {
    "fig3": Figure("fig3", "Fig. 3: convergence on scenario 1", _paper1, render_fig3),
    "fig4": Figure("fig4", "Fig. 4: the paper-2 route", _paper2, render_fig4),
    "fig5a": Figure(
        "fig5a",
        "Fig. 5a: G against e_max (scenario 3)",
        _family("fig5a", "paper-3-*", ["paper-3-e1", "paper-3-e1024"]),
        _family_renderer("fig5a", "e_max", "e_max (battery quanta)", log=True),
    ),
    "fig5b": Figure(
        "fig5b",
        "Fig. 5b: G against tau (scenario 4)",
        _family("fig5b", "paper-4-*", ["paper-4-tau10", "paper-4-tau20"]),
        _family_renderer("fig5b", "tau", "tau (slots)", log=False),
    ),
    "fig5c": Figure(
        "fig5c",
        "Fig. 5c: G against the spread k (scenario 5)",
        _family("fig5c", "paper-5-*", ["paper-5-k0", "paper-5-k4"]),
        _family_renderer("fig5c", "k", "spread k (cells)", log=False),
    ),
}


def reproduce(
    figures: list[str],
    out: str | Path = DEFAULT_OUT,
    quick: bool = False,
    workers: int = 1,
    ray_address: str | None = None,
    progress: bool = True,
) -> dict[str, float]:
    """Run and render `figures` into `out`; returns the wall seconds of each figure.

    Writes OUT/FIGURE.png, .csv and .md per figure and OUT/README.md with every table; the sweeps
    live in OUT/sweeps/FIGURE/ and a rerun with the same settings resumes them.
    """
    from planner.experiments.sweep import read_results, run_sweep, spec_from_dict

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    specs = {
        name: spec_from_dict(FIGURE_TABLE[name].spec(quick), source=f"planner reproduce {name}")
        for name in figures
    }
    # The Fig. 5 bounds (exact searches and certified lower bounds, minutes in all) run in one
    # process of their own beside the sweeps, started first: the figure waits for its own only.
    family = [s.name for name in figures if name.startswith("fig5") for s in specs[name].scenarios]
    executor, pool = _certifier(family, quick)
    seconds: dict[str, float] = {}
    try:
        for name in figures:
            figure = FIGURE_TABLE[name]
            started = time.perf_counter()
            sweep_dir = out / "sweeps" / (f"{name}-quick" if quick else name)
            resume = (sweep_dir / "sweep.db").exists()  # the sweep refuses one of other settings
            if progress:
                print(f"planner: {figure.title}", flush=True)
            run_sweep(
                specs[name],
                sweep_dir,
                workers=workers,
                ray_address=ray_address,
                resume=resume,
                progress=progress,
            )
            rows = [r for r in read_results(sweep_dir) if r["status"] == "done"]
            if name.startswith("fig5"):
                certified = {s.name: pool[s.name].result() for s in specs[name].scenarios}
                markdown = figure.render(rows, out, quick, certified)
            else:
                markdown = figure.render(rows, out, quick)
            (out / f"{name}.md").write_text(f"## {figure.title}\n\n{markdown}")
            seconds[name] = time.perf_counter() - started
    finally:
        if executor is not None:  # a stopped run leaves no certifier behind (it is rerun on resume)
            for process in list(getattr(executor, "_processes", {}).values()):
                process.terminate()
            executor.shutdown(wait=True, cancel_futures=True)
    _write_index(out)
    return seconds


def _certifier(scenarios: list[str], quick: bool) -> tuple:
    """(the pool, {scenario: future}): `certify_instance` of every scenario in one spawned process."""
    if not scenarios:
        return None, {}
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    executor = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    return executor, {
        name: executor.submit(certify_instance, name, quick) for name in dict.fromkeys(scenarios)
    }


def _write_index(out: Path) -> None:
    """OUT/README.md: every rendered figure's table and image."""
    parts = ["# The paper's figures, reproduced by `planner reproduce`\n"]
    for name in FIGURES:
        md = out / f"{name}.md"
        if md.exists():
            parts.append(md.read_text() + f"\n![{name}]({name}.png)\n")
    (out / "README.md").write_text("\n".join(parts))


def cmd_reproduce(args) -> int:
    from planner.experiments.sweep import SweepInterrupted, default_workers

    figures = list(FIGURES) if args.figure == "all" else [args.figure]
    workers = args.workers or (1 if args.ray else default_workers())
    try:
        seconds = reproduce(figures, args.out, quick=args.quick, workers=workers, ray_address=args.ray)
    except SweepInterrupted as exc:
        print(f"planner: {exc}; the same `planner reproduce` command resumes", file=sys.stderr)
        return 130
    for name, wall_s in seconds.items():
        print(f"{name}: {wall_s:.1f} s -> {Path(args.out) / name}.png, .csv, .md")
    print(f"all tables: {Path(args.out) / 'README.md'}; total {sum(seconds.values()):.1f} s")
    return 0
