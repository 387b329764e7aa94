"""Exact solver and beam search times on the paper's scenarios, the baselines' G, and per instance of
scenarios 3-5 the best known G against a certified lower bound.

Run: .venv/bin/python benchmarks/bench_solver.py [--time-limit S] [--width W] [--episodes N]
     [--bound-states N] [--bound-entries N] [--figures DIR] [--known-g FILE ...]
     [--only certified] [--instances NAME ...] [--out FILE]
Prints, one line per instance:
- the exact optimum and its time on scenarios 1 and 2, and on scenario 4 by tau, each with a
  limit of S seconds ("solved in X s", or the reason it gave up);
- the beam search's G and time (width W) on every instance of scenarios 3, 4 and 5;
- beside them, the distance-based policy's G and the random walk's mean G over N episodes;
- the certified table: per instance of scenarios 3-5, the best G known (the least of the beam
  search's, the DQN's in DIR/fig5*.csv, the plans of benchmarks/results/best_plans.json, each
  replayed in the twin, and the lower-bound search's own plans), its method, the
  certified lower bound (`certified_lower_bound` with a budget of N states, pruned by the best
  G), how the bound was obtained, the gap (G - bound) / bound and the seconds the bound took.
  With --out FILE the table is also written there as markdown (benchmarks/results/).
Times are wall clock on whatever else the machine is running (the load is printed).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.policies.base import run_episode  # noqa: E402
from planner.policies.baselines import DistancePolicy, RandomWalkPolicy  # noqa: E402
from planner.search.bounds import RELAXED_TABLE_ENTRIES  # noqa: E402
from planner.search.lower_bound import (  # noqa: E402
    DEFAULT_STATE_BUDGET,
    OFFLINE_BATTERY_ENTRIES,
    OFFLINE_BUNDLE_STEPS,
    OFFLINE_SEARCH_ENTRIES,
    WIDE_EVALUATIONS,
    WIDE_TABLE_ENTRIES,
    certified_lower_bound,
    gap,
)
from planner.search.solver import DEFAULT_BEAM_WIDTH, SolverTimeout, solve_beam, solve_exact  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import PRESETS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def names(prefix: str) -> list[str]:
    return [name for name in PRESETS if name.startswith(prefix)]


def baselines(model: Model, episodes: int) -> str:
    distance_g, _ = run_episode(model, DistancePolicy())
    random_g = statistics.fmean(
        run_episode(model, RandomWalkPolicy(), seed=seed)[0] for seed in range(episodes)
    )
    return f"distance G = {distance_g:8.2f}   random G = {random_g:8.2f} (mean of {episodes})"


def exact_line(name: str, time_limit_s: float) -> tuple[str, bool]:
    """The report line of one exact search, and whether it proved the optimum in time."""
    model = Model(PRESETS[name])
    started = time.perf_counter()
    try:
        solution = solve_exact(model, time_limit_s=time_limit_s)
    except SolverTimeout as exc:
        return f"{name:<16} exact: timeout after {time.perf_counter() - started:6.1f} s ({exc})", False
    return (
        f"{name:<16} exact: G = {solution.sum_aoi:8.2f}  solved in {solution.seconds:7.3f} s "
        f"({solution.states_expanded:,} states expanded)"
    ), True


def beam_line(name: str, width: int, episodes: int) -> str:
    model = Model(PRESETS[name])
    solution = solve_beam(model, width=width)
    proved = " (optimal)" if solution.optimal else ""
    return (
        f"{name:<16} beam:  G = {solution.sum_aoi:8.2f}  in {solution.seconds:6.2f} s{proved}   "
        f"{baselines(model, episodes)}"
    )


def figure_g(figures: Path) -> dict[str, dict[str, float]]:
    """scenario -> {column: G} from the reproduced Fig. 5 tables (DQN and the beam's 'bound')."""
    known: dict[str, dict[str, float]] = {}
    for path in sorted(figures.glob("fig5*.csv")):
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                g = known.setdefault(row["scenario"], {})
                if row.get("DQN"):
                    g["dqn (docs/figures)"] = float(row["DQN"])
                if row.get("bound"):  # the G of a schedule the exact or beam search found
                    g[f"{row['bound method']} (docs/figures)"] = float(row["bound"])
    return known


def stored_plan_g(plans: dict[str, dict], name: str, model: Model) -> dict[str, float]:
    """{"<method> (best_plans.json)": G} of the instance's stored plan, replayed (never trusted)."""
    entry = plans.get(name)
    if entry is None:
        return {}
    return {f"{entry['method']} (best_plans.json)": model.sum_aoi(entry["actions"])}


def certified_row(
    name: str,
    known: dict[str, float],
    width: int | None,
    budget: int,
    plans: dict | None = None,
    entries: int = WIDE_TABLE_ENTRIES,
    bundle_steps: int = 0,
    search_entries: int = RELAXED_TABLE_ENTRIES,
    battery_entries: int = 0,
) -> list:
    """[scenario, best G, method, lower bound, bound method, gap, seconds] of one instance."""
    model = Model(PRESETS[name])
    started = time.perf_counter()
    candidates = dict(known) | stored_plan_g(plans or {}, name, model)
    if width is not None:
        candidates["beam"] = solve_beam(model, width=width).sum_aoi
    method, best = min(candidates.items(), key=lambda kv: kv[1])
    found = certified_lower_bound(
        model,
        state_budget=budget,
        upper_bound=best,
        wide_entries=entries,
        wide_bundle_steps=bundle_steps,
        search_entries=search_entries,
        battery_entries=battery_entries,
    )
    if found.method == "exact":  # the search finished: its value is the optimum
        if found.value < best - 1e-9:
            method, best = "exact", found.value
        else:
            method = f"{method}, proved optimal"
    seconds = time.perf_counter() - started
    return [name, best, method, found.value, found.method, gap(best, found.value), seconds]


def table_g(path: Path) -> dict[str, dict[str, float]]:
    """scenario -> {column: G} from the markdown tables of `path` whose second column's header
    ends in "G" and whose rows start `| paper-... | G | method |` (the README's per-instance table
    of auto's plans): the G of a schedule found. The G must be of schedules that exist: the bound
    search prunes by it, and calls it optimal when nothing beats it."""
    known: dict[str, dict[str, float]] = {}
    header: list[str] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.strip().startswith("|"):
            header = []
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not header:
            header = cells
            continue
        if len(cells) < 3 or cells[0] not in PRESETS or header[1].split()[-1:] != ["G"]:
            continue
        try:
            g = float(cells[1].split()[0])
        except (ValueError, IndexError):
            continue
        known.setdefault(cells[0], {})[f"{cells[2]} ({path.name})"] = g
    return known


def certified_table(args) -> list[list]:
    known = figure_g(Path(args.figures)) if args.figures else {}
    plans = json.loads(Path(args.plans).read_text()) if args.plans else {}
    for path in args.known_g or []:
        for name, columns in table_g(Path(path)).items():
            known.setdefault(name, {}).update(columns)
    width = None if args.no_beam else args.width
    print(
        f"-- certified lower bounds, scenarios 3-5 (budget {args.bound_states:,} states; "
        f"best G of {'the beam, ' if width else ''}the lower-bound search"
        f"{', ' + _shown(args.figures) if known else ''}); load {os.getloadavg()[0]:.2f}"
    )
    print(
        f"{'scenario':<16} {'best G':>9}  {'method':<32} {'lower bound':>11}  {'bound by':<10} "
        f"{'gap':>7} {'s':>7}",
        flush=True,
    )
    rows = []
    for name in names("paper-3-") + names("paper-4-") + names("paper-5-"):
        if args.instances and name not in args.instances:
            continue
        row = certified_row(
            name,
            known.get(name, {}),
            width,
            args.bound_states,
            plans,
            args.bound_entries,
            args.bound_bundle,
            args.search_entries,
            args.bound_battery,
        )
        rows.append(row)
        print(
            f"{row[0]:<16} {row[1]:9.2f}  {row[2]:<32} {row[3]:11.2f}  {row[4]:<10} "
            f"{100 * row[5]:6.2f}% {row[6]:7.1f}   (load {os.getloadavg()[0]:.2f})",
            flush=True,
        )
    return rows


def _shown(path: str) -> str:
    """A path as the command line of a rerun would give it: relative to the repository when inside."""
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return path


def markdown(rows: list[list], args) -> str:
    lines = [
        f"Certified lower bounds (benchmarks/bench_solver.py --only certified --bound-states "
        f"{args.bound_states} --bound-entries {args.bound_entries}"
        f"{f' --bound-bundle {args.bound_bundle}' if args.bound_bundle else ''}"
        f"{f' --bound-battery {args.bound_battery}' if args.bound_battery else ''}"
        f"{'' if args.search_entries == RELAXED_TABLE_ENTRIES else ' --search-entries '}"
        f"{'' if args.search_entries == RELAXED_TABLE_ENTRIES else args.search_entries}"
        f"{' --figures ' + _shown(args.figures) if args.figures else ''}"
        f"{' --plans ' + _shown(args.plans) if args.plans else ''}"
        f"{' --known-g ' + ' '.join(_shown(p) for p in args.known_g) if args.known_g else ''}"
        f"{' --no-beam' if args.no_beam else ''}); seconds are wall clock, load average at the "
        f"end {os.getloadavg()[0]:.2f}.",
        "",
        "| scenario | best G | method | lower bound | bound by | gap | seconds |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, best, method, lb, how, g, s in rows:
        lines.append(f"| {name} | {best:.2f} | {method} | {lb:.2f} | {how} | {100 * g:.2f}% | {s:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--time-limit", type=float, default=60.0, help="seconds allowed to each exact search (default 60)"
    )
    parser.add_argument(
        "--width", type=int, default=DEFAULT_BEAM_WIDTH, help=f"beam width (default {DEFAULT_BEAM_WIDTH})"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=1000,
        help="random-walk episodes per instance (default 1000, as the paper)",
    )
    parser.add_argument(
        "--bound-states",
        type=int,
        default=DEFAULT_STATE_BUDGET,
        help=f"states the lower-bound search may expand per instance (default {DEFAULT_STATE_BUDGET:,})",
    )
    parser.add_argument(
        "--bound-entries",
        type=int,
        default=WIDE_TABLE_ENTRIES,
        help="entries of the wide root dual relaxation's one-slot table: a larger AoI cap, tighter "
        f"where ages grow long, slower (default {WIDE_TABLE_ENTRIES:,})",
    )
    parser.add_argument(
        "--bound-bundle",
        type=int,
        default=0,
        metavar="STEPS",
        help="certified table: maximise the wide dual's prices by STEPS of the cutting-plane ascent "
        f"instead of the {WIDE_EVALUATIONS}-table climb (tighter, slower: {OFFLINE_BUNDLE_STEPS} for "
        "the shipped table; default 0, the climb)",
    )
    parser.add_argument(
        "--search-entries",
        type=int,
        default=RELAXED_TABLE_ENTRIES,
        help="certified table: entries of the one-slot tables of the bound search's dual bound "
        f"(default {RELAXED_TABLE_ENTRIES:,}, the searches' own; {OFFLINE_SEARCH_ENTRIES:,} for the shipped "
        "table: a tighter search bound, tau x 3 tables x 4 bytes each)",
    )
    parser.add_argument(
        "--bound-battery",
        type=int,
        default=0,
        metavar="ENTRIES",
        help="certified table: the wide dual once more with the dearest node's battery exact, tables of "
        f"ENTRIES entries (minutes per instance; {OFFLINE_BATTERY_ENTRIES:,} measured; default 0, none)",
    )
    parser.add_argument(
        "--figures",
        default=str(ROOT / "docs" / "figures"),
        help="where fig5*.csv give the DQN's G as candidates for the best G ('' for none)",
    )
    parser.add_argument(
        "--plans",
        default=str(ROOT / "benchmarks" / "results" / "best_plans.json"),
        help="stored best plans (replayed) as candidates for the best G ('' for none)",
    )
    parser.add_argument(
        "--known-g",
        nargs="*",
        default=None,
        metavar="FILE",
        help="certified table: markdown tables with rows `| scenario | G | method |` (the README's "
        "table of auto's plans) whose G are candidates for the best G too",
    )
    parser.add_argument(
        "--no-beam", action="store_true", help="certified table: take no fresh beam search as a candidate"
    )
    parser.add_argument("--only", choices=["certified"], default=None, help="only the certified table")
    parser.add_argument("--instances", nargs="*", default=None, help="certified table: only these presets")
    parser.add_argument("--out", default=None, help="also write the certified table as markdown here")
    args = parser.parse_args(argv)

    if args.only is None:
        print(f"-- exact optimum, {args.time_limit:g} s limit each")
        largest = "none"
        for name in names("paper-1-") + ["paper-2"] + names("paper-4-"):
            line, solved = exact_line(name, args.time_limit)
            print(line, flush=True)
            if solved and name.startswith("paper-4-"):
                largest = name
        print(f"largest scenario-4 instance solved exactly within {args.time_limit:g} s: {largest}")
        print(f"-- beam search (width {args.width}) and the baselines")
        for name in names("paper-3-") + names("paper-4-") + names("paper-5-"):
            print(beam_line(name, args.width, args.episodes), flush=True)
    rows = certified_table(args)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(markdown(rows, args))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
