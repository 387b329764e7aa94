"""The best plan known for each instance of scenarios 3-5: benchmarks/results/best_plans.json.

Run: .venv/bin/python benchmarks/best_plans.py [--plan-seconds S] [--only NAME ...] [--exact]
     [--lagrange N [--prices P..] [--seed K]] [--retime SOURCE]
     [--polish S] [--restarts S] [--polish-starts N --polish-radii R.. --polish-fractions F..
     --polish-width W --polish-scale M --polish-max-scale M] [--tours K] [--route S [--seed N]]
     [--waypoints S [--waypoints-from SOURCE]]
For each instance it runs `auto` (the shipped DQN as a seed, as `planner solve` does) with the
budget, and with `--exact` the unbudgeted exact search seeded with the best G known, and keeps a plan
only if its G, replayed in the twin, is below the one stored: the file only improves; each
paper-3 plan is offered to the next larger e_max too (still feasible: monotone in e_max). Each entry
holds the actions (the twin's action integers, and their [move, node] labels), G, the method that
found it, its seconds and whether it is proven optimal. tests/test_best_plans.py replays every plan.
The local search is deterministic: a second --polish from the plan it left finds nothing, so the
--polish-* options vary what it explores (restart slots, corridor radii and windows, widths), and
--restarts with --polish perturbs the plan (another action at a quarter and half of tau, auto for the
rest) and polishes each perturbed plan. --tours K offers the best waypoint tour of
planner/search/routes.py (`tour_search`, its K best pulled tours descended); --route S re-schedules
the stored plan's route node by node and anneals the route S seconds; --waypoints S anneals it as
waypoints (corners and stays; paper-4-tau90 503.67 -> 499.67); with --polish, the local search
follows any of them. --lagrange N starts instead from the routes of the dual relaxation
(planner/search/lagrange.py) at the root dual's prices and N + 2 prices around them, each repaired to
feasible and polished --polish seconds (paper-4-tau50 214 -> 210.33, tau80 449.67 -> 423.33, then 418
by --polish 60 --polish-radii 2 4 6 --polish-fractions 0.0625 0.125 --polish-width 800).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.cli.commands import auto_policy  # noqa: E402
from planner.search.auto import solve_auto  # noqa: E402
from planner.search.bounds import RELAXED_TABLE_ENTRIES, LowerBound, cost_units  # noqa: E402
from planner.search.lagrange import (  # noqa: E402
    ROUTE_TABLE_ENTRIES,
    dual_prices,
    lagrange_plans,
    price_family,
    schedule_on_route,
)
from planner.search.local import improve  # noqa: E402
from planner.search.routes import (  # noqa: E402
    RouteResult,
    anneal_route,
    anneal_waypoints,
    plan_waypoints,
    tour_search,
)
from planner.search.rows import RowBound  # noqa: E402
from planner.search.seeds import retimed_routes  # noqa: E402
from planner.search.solver import SolverTimeout, _Search, add_node_bound, solve_exact  # noqa: E402
from twin.model import Model  # noqa: E402
from twin.scenario import load_scenario  # noqa: E402

BEST_PLANS = ROOT / "benchmarks" / "results" / "best_plans.json"
INSTANCES = (
    [f"paper-3-e{2**k}" for k in range(11)]
    + [f"paper-4-tau{10 * k}" for k in range(1, 11)]
    + [f"paper-5-k{k}" for k in range(5)]
)


def load_best_plans(path: Path = BEST_PLANS) -> dict[str, dict]:
    if not path.exists():
        return {}
    return json.loads(path.read_text())


def offer(
    plans: dict[str, dict],
    name: str,
    model: Model,
    actions: list[int],
    method: str,
    seconds: float,
    optimal: bool,
) -> bool:
    """Store the plan if its replayed G beats the stored one (or proves the same G optimal)."""
    g = model.sum_aoi(actions)  # checked replay: raises on an infeasible plan
    old = plans.get(name)
    better = (
        old is None
        or g < old["sum_aoi"] - 1e-6  # the stored G is rounded to 6 decimals: a tie is no gain
        or (optimal and not old["optimal"] and g <= old["sum_aoi"] + 1e-6)
    )
    if better:
        plans[name] = {
            "sum_aoi": round(g, 6),
            "method": method,
            "seconds": round(seconds, 2),
            "optimal": optimal,
            "actions": [int(a) for a in actions],
            "labels": [model.action_label(a) for a in actions],
        }
    return better


def node_beam(model: Model, width: int) -> list[int] | None:
    """The beam of `width` ranked by the rank and per-node bounds (as `auto` ranks where batteries
    bind), without a time limit; None where the per-node bound is not built."""
    weights, _, _ = cost_units(model)
    bound, start = LowerBound(model, weights), model.initial_state()
    add_node_bound(model, start, bound, None)
    if not bound.extra:
        return None
    actions, _, _, _ = _Search(model, start, bound, width, math.inf, None).run()
    return actions


def warm_start(plans: dict[str, dict]) -> None:
    """Offer each paper-3 plan to the next larger e_max: the batteries only grow, so it stays feasible
    with the same G (replayed), and the stored G are monotone in e_max."""
    for k in range(10):
        small, large = f"paper-3-e{2**k}", f"paper-3-e{2 ** (k + 1)}"
        if small in plans:
            entry = plans[small]
            method = f"{small}'s plan ({entry['method']})"
            offer(
                plans, large, Model(load_scenario(large)), entry["actions"], method, entry["seconds"], False
            )


def restarts(
    model: Model, plan: list[int], seconds: float, deviations: int = 2, slots: int = 2
) -> list[tuple[list[int], str]]:
    """Plans that leave `plan` at `slots` slots spread over tau (2: a quarter and half of tau) by one
    of its first `deviations` other feasible actions, `solve_auto` (`seconds`) planning the rest: a
    perturbation that found paper-4-tau90 531 and tau60 292.33 below the stored 545.33 and 295.67
    (bench_off_plan.py)."""
    found = []
    spread = [model.tau * i // (2 * slots) for i in range(1, 2 * slots, 2)]
    for k in (model.tau // 4, model.tau // 2) if slots == 2 else spread:
        state = model.initial_state()
        for action in plan[: k - 1]:
            state, _ = model.step(state, action)
        others = [a for a in model.feasible_actions(state) if a != plan[k - 1]][:deviations]
        for action in others:
            after, _ = model.step(state, action)
            rest = solve_auto(model, after, seconds=seconds).actions
            found.append((plan[: k - 1] + [action] + rest, f"restart at slot {k} + auto {seconds:g} s"))
    return found


def auto_bound(model: Model) -> RowBound:
    """auto's bound from s(1): rank, per-node where the batteries bind, dual."""
    weights, _, _ = cost_units(model)
    start, bound = model.initial_state(), RowBound(model, weights)
    add_node_bound(model, start, bound, None)
    bound.add_dual(start, None)
    return bound


def polish(
    model: Model, plan: list[int], seconds: float, bound: RowBound | None = None, **explore
) -> tuple[list[int], int]:
    """`plan` after `seconds` of auto's local search (corridors and restarts) ranked by auto's bound
    (`auto_bound`), `explore` passed to `improve` (its restart slots, radii, window fractions,
    widths): (the plan, its improvements)."""
    bound = bound or auto_bound(model)
    deadline = time.perf_counter() + seconds
    result = improve(model, model.initial_state(), plan, deadline=deadline, bound=bound, **explore)
    return result.actions, result.improvements


def explore_options(args: argparse.Namespace) -> dict:
    """`improve`'s exploration keywords from the --polish-* options given (the defaults: auto's)."""
    given = {
        "starts": args.polish_starts,
        "radii": tuple(args.polish_radii) if args.polish_radii else None,
        "fractions": tuple(args.polish_fractions) if args.polish_fractions else None,
        "width": args.polish_width,
        "scale": args.polish_scale,
        "max_scale": args.polish_max_scale,
    }
    return {key: value for key, value in given.items() if value is not None}


def polish_seed(
    plans: dict[str, dict],
    name: str,
    model: Model,
    seed: list[int],
    what: str,
    seconds: float,
    bound: RowBound,
    explore: dict,
    started: float,
) -> None:
    """`seed` (a feasible plan, made as `what` says) polished `seconds`, offered, printed and saved."""
    actions, _ = polish(model, seed, seconds, bound, **explore)
    method = f"{what}, local search {seconds:g} s"
    kept = offer(plans, name, model, actions, method, time.perf_counter() - started, False)
    print(
        f"{name:<16} {method}: seed G = {model.sum_aoi(seed):8.2f}, polished {model.sum_aoi(actions):8.2f}"
        f" {'kept' * kept} ({time.perf_counter() - started:.0f} s, load {os.getloadavg()[0]:.1f})",
        flush=True,
    )
    save(plans)


def lagrange(
    plans: dict[str, dict],
    name: str,
    model: Model,
    count: int,
    seconds: float,
    seed: int,
    explore: dict,
    prices: list[float] | None = None,
    route_entries: int = ROUTE_TABLE_ENTRIES,
) -> None:
    """The Lagrangian primal heuristic (planner/search/lagrange.py): the root dual's prices, the
    relaxed routes at those and at `count` prices around them, each repaired to feasible and then
    polished `seconds` by the local search; each offered. `prices` given: those instead of the dual's
    (the dual's at a small AoI cap can be far off on long horizons: paper-4-tau100 mu_3 1.42, where
    tau70-90 have 1.0-1.13)."""
    started = time.perf_counter()
    mu = np.array(prices) if prices else dual_prices(model)[0]
    print(f"{name:<16} prices {np.round(mu, 4)} ({time.perf_counter() - started:.0f} s)", flush=True)
    bound = auto_bound(model)
    family = price_family(mu, (0.9, 1.1), np.random.default_rng(seed), count)
    for plan in lagrange_plans(model, family, bound=bound, table_entries=route_entries):
        what = f"Lagrangian route at prices {np.round(plan.prices, 3).tolist()}, repaired"
        polish_seed(plans, name, model, plan.actions, what, seconds, bound, explore, started)


def retime(
    plans: dict[str, dict], name: str, model: Model, source: str, count: int, seconds: float, explore: dict
) -> None:
    """The routes of `source`'s stored plan made to `name`'s horizon (planner/search/seeds.py), the
    `count` of least G (unpaid updates dropped) re-scheduled on their route and polished `seconds`."""
    started = time.perf_counter()
    other = Model(load_scenario(source))
    seeds = sorted(
        (
            (model.sum_aoi(r.actions), r.actions, r.describe())
            for r in retimed_routes(model, other, plans[source]["actions"])
        ),
        key=lambda seed: seed[0],
    )
    print(f"{name:<16} {len(seeds)} routes from {source}", flush=True)
    bound = auto_bound(model)
    root = model.initial_state()
    for g, actions, how in seeds[:count]:
        searched = schedule_on_route(model, root, actions, bound=bound)
        if searched is not None and model.sum_aoi(searched) < g:
            actions, g = searched, model.sum_aoi(searched)
        what = f"{source}'s route, {how}, re-scheduled"
        polish_seed(plans, name, model, actions, what, seconds, bound, explore, started)


def waypoints(
    plans: dict[str, dict],
    name: str,
    model: Model,
    seconds: float,
    source: str | None,
    seed: int,
    polish_seconds: float,
    explore: dict,
) -> None:
    """`anneal_waypoints` for `seconds` from the stored route of `source` (default `name`), then
    `polish_seconds` of the local search; offered and saved."""
    started = time.perf_counter()
    source = source or name
    other = Model(load_scenario(source))
    points = plan_waypoints(other, other.initial_state(), other.complete(list(plans[source]["actions"])))
    found = anneal_waypoints(model, model.initial_state(), points, seconds=seconds, seed=seed)
    where = "the stored plan's route" if source == name else f"{source}'s route"
    method = f"waypoint annealing {seconds:g} s (seed {seed}) from {where}"
    offer_route(plans, name, model, found, method, started, polish_seconds, explore)


def offer_route(
    plans: dict[str, dict],
    name: str,
    model: Model,
    found: RouteResult,
    method: str,
    started: float,
    polish_seconds: float,
    explore: dict,
) -> None:
    """A route search's plan, after `polish_seconds` of the local search (if any), offered, printed
    and saved."""
    actions = found.actions
    if polish_seconds:
        actions, _ = polish(model, actions, polish_seconds, **explore)
        method += f", local search {polish_seconds:g} s"
    kept = offer(plans, name, model, actions, method, time.perf_counter() - started, False)
    print(
        f"{name:<16} {method}: G = {model.sum_aoi(actions):8.2f} ({found.evaluations} routes, "
        f"{found.improvements} better) {'kept' * kept}  load {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    save(plans)


def save(plans: dict[str, dict], path: Path = BEST_PLANS) -> None:
    ordered = {name: plans[name] for name in INSTANCES if name in plans}
    path.write_text(json.dumps(ordered, indent=1) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--plan-seconds", type=float, default=60.0)
    parser.add_argument("--only", nargs="*", default=None)
    parser.add_argument("--exact", action="store_true", help="also the unbudgeted exact search")
    parser.add_argument("--exact-seconds", type=float, default=300.0)
    parser.add_argument(
        "--exact-entries",
        type=int,
        default=RELAXED_TABLE_ENTRIES,
        help="--exact: one slot's table of the dual bound that prunes (700,000 proves paper-4-tau50 "
        "and tau60 from their stored plans; default the searches' own)",
    )
    parser.add_argument("--node-beam", type=int, default=0, help="also the per-node beam of this width")
    parser.add_argument(
        "--restarts",
        type=float,
        default=0.0,
        help="only restarts from the stored plan (see `restarts`), auto with this many seconds each",
    )
    parser.add_argument("--deviations", type=int, default=2, help="other actions per restart slot")
    parser.add_argument("--restart-slots", type=int, default=2, help="slots the restarts leave the plan at")
    polish_help = (
        "only auto's local search from the stored plan, for this many seconds each (with --restarts:"
        " from each restart's plan)"
    )
    parser.add_argument("--polish", type=float, default=0.0, help=polish_help)
    parser.add_argument(
        "--route",
        type=float,
        default=0.0,
        metavar="S",
        help="only the route search from the stored plan (planner/search/routes.py: its route re-scheduled"
        " node by node, then S seconds of annealing over the route; with --polish, the local search after)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="the random seed of the route search and of --lagrange's prices"
    )
    parser.add_argument(
        "--tours",
        type=int,
        default=0,
        metavar="K",
        help="only the waypoint tours (planner/search/routes.py: tour_search, its K best pulled tours"
        " descended); with --polish, the local search from the best",
    )
    parser.add_argument(
        "--waypoints",
        type=float,
        default=0.0,
        metavar="S",
        help="only the waypoint annealing (planner/search/routes.py: anneal_waypoints) for S seconds from"
        " the stored plan's route as corners and stays (or --waypoints-from's); with --polish, the local"
        " search after",
    )
    parser.add_argument(
        "--waypoints-from",
        metavar="SOURCE",
        help="start --waypoints from SOURCE's stored plan (another tau of the field; stays fitted to tau)",
    )
    # what the polish explores (the search is deterministic: the same ones again find nothing)
    parser.add_argument("--polish-starts", type=int, help="restart slots per cycle (auto: 8)")
    parser.add_argument("--polish-radii", type=int, nargs="+", help="corridor radii (auto: 1 2 3)")
    parser.add_argument(
        "--polish-fractions",
        type=float,
        nargs="+",
        help="window lengths, shares of the rest (auto: 1 0.5 0.25)",
    )
    parser.add_argument("--polish-width", type=int, help="corridor beam width (auto: 400)")
    parser.add_argument("--polish-scale", type=int, help="the first cycle's width multiple (auto: 1)")
    parser.add_argument("--polish-max-scale", type=int, help="the widest multiple (auto: 16)")
    parser.add_argument(
        "--lagrange",
        type=int,
        default=0,
        help="only the Lagrangian primal heuristic: the dual's prices, x0.9, x1.1 and this many random"
        " prices around them, each route repaired and polished --polish seconds (default 20)",
    )
    parser.add_argument(
        "--retime",
        metavar="SOURCE",
        help="only seeds from SOURCE's stored plan (another tau of the same field): its route with a"
        " closed segment flown twice, a hover, or a segment cut; the --retime-count best polished",
    )
    parser.add_argument("--retime-count", type=int, default=4, help="seeds polished (--retime)")
    parser.add_argument(
        "--prices",
        type=float,
        nargs="+",
        help="the prices per node to start from (--lagrange; default: the dual's)",
    )
    parser.add_argument(
        "--route-entries",
        type=int,
        default=ROUTE_TABLE_ENTRIES,
        help="one slot's relaxed table for the routes (--lagrange; memory tau x this x 4 bytes)",
    )
    args = parser.parse_args()
    print("load:", os.getloadavg(), flush=True)
    plans = load_best_plans()
    for name in args.only or INSTANCES:
        model = Model(load_scenario(name))
        if args.retime:
            retime(
                plans, name, model, args.retime, args.retime_count, args.polish or 20.0, explore_options(args)
            )
            continue
        if args.lagrange:
            lagrange(
                plans,
                name,
                model,
                args.lagrange,
                args.polish or 20.0,
                args.seed,
                explore_options(args),
                args.prices,
                args.route_entries,
            )
            continue
        if args.tours:
            started = time.perf_counter()
            value, actions, method, _ = tour_search(model, model.initial_state(), keep=args.tours)[0]
            method += f" ({args.tours} tours descended)"
            if args.polish:
                actions, _ = polish(model, actions, args.polish, **explore_options(args))
                method += f", local search {args.polish:g} s"
            kept = offer(plans, name, model, actions, method, time.perf_counter() - started, False)
            print(f"{name:<16} {method}: G = {model.sum_aoi(actions):8.2f} {'kept' * kept}", flush=True)
            save(plans)
            continue
        if args.waypoints:
            waypoints(
                plans,
                name,
                model,
                args.waypoints,
                args.waypoints_from,
                args.seed,
                args.polish,
                explore_options(args),
            )
            continue
        if args.route:
            started = time.perf_counter()
            stored = model.complete(list(plans[name]["actions"]))
            found = anneal_route(model, model.initial_state(), stored, seconds=args.route, seed=args.seed)
            method = f"route search {args.route:g} s (seed {args.seed}) from the stored plan"
            offer_route(plans, name, model, found, method, started, args.polish, explore_options(args))
            continue
        if args.polish and not args.restarts:
            started = time.perf_counter()
            explore = explore_options(args)
            stored = model.complete(list(plans[name]["actions"]))
            actions, improvements = polish(model, stored, args.polish, **explore)
            method = f"local search {args.polish:g} s from the stored plan"
            if explore:
                method += " (" + ", ".join(f"{key} {value}" for key, value in explore.items()) + ")"
            kept = improvements > 0 and offer(
                plans, name, model, actions, method, time.perf_counter() - started, False
            )
            print(f"{name:<16} {method}: G = {model.sum_aoi(actions):8.2f} {'kept' * kept}", flush=True)
            save(plans)
            continue
        if args.restarts:
            started = time.perf_counter()
            stored = model.complete(list(plans[name]["actions"]))
            bound = auto_bound(model) if args.polish else None
            for actions, method in restarts(
                model, stored, args.restarts, args.deviations, args.restart_slots
            ):
                if bound is not None:  # a perturbation, then the local search from it
                    actions, _ = polish(model, actions, args.polish, bound, **explore_options(args))
                    method += f", local search {args.polish:g} s"
                kept = offer(plans, name, model, actions, method, time.perf_counter() - started, False)
                print(f"{name:<16} {method}: G = {model.sum_aoi(actions):8.2f} {'kept' * kept}", flush=True)
            save(plans)
            continue
        started = time.perf_counter()
        policy = auto_policy(model, args.plan_seconds)
        policy.reset(model)
        auto = policy.last
        seconds = time.perf_counter() - started
        method = f"auto {args.plan_seconds:g} s ({auto.solution.method})"
        kept = offer(plans, name, model, auto.actions, method, seconds, auto.solution.optimal)
        print(
            f"{name:<16} auto G = {auto.sum_aoi:8.2f} in {seconds:5.1f} s  {method}  {'kept' * kept}",
            flush=True,
        )
        if args.node_beam:
            started = time.perf_counter()
            actions = node_beam(model, args.node_beam)
            if actions is not None:
                seconds = time.perf_counter() - started
                method = f"beam {args.node_beam} ranked by the rank + per-node bounds"
                kept = offer(plans, name, model, actions, method, seconds, False)
                print(
                    f"{name:<16} {method}: G = {model.sum_aoi(actions):8.2f} in {seconds:5.1f} s "
                    f"{'kept' * kept}"
                )
        if args.exact:
            started = time.perf_counter()
            try:
                exact = solve_exact(
                    model,
                    upper_bound=plans[name]["sum_aoi"],
                    time_limit_s=args.exact_seconds,
                    table_entries=args.exact_entries,
                )
                method = (
                    "exact"
                    if args.exact_entries == RELAXED_TABLE_ENTRIES
                    else (
                        f"exact (dual tables of {args.exact_entries:,} entries), "
                        f"pruned by {plans[name]['sum_aoi']:.2f}"
                    )
                )
                kept = offer(plans, name, model, exact.actions, method, time.perf_counter() - started, True)
                print(
                    f"{name:<16} exact G = {exact.sum_aoi:8.2f} in {exact.seconds:5.1f} s "
                    f"({exact.states_expanded:,} states)  {'kept' * kept}  load {os.getloadavg()[0]:.1f}"
                )
            except (SolverTimeout, ValueError) as exc:
                seconds = time.perf_counter() - started
                print(f"{name:<16} exact: {exc} ({seconds:.0f} s, load {os.getloadavg()[0]:.1f})", flush=True)
        save(plans)
    warm_start(plans)
    save(plans)
    print("load:", os.getloadavg())


if __name__ == "__main__":
    main()
