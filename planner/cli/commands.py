"""The commands of `planner`: each parses nothing, delegates to one function, and prints."""

from __future__ import annotations

import json
import sys
import time

from planner.cli.errors import UsageError
from twin.model import Model
from twin.scenario import PRESETS, load_scenario


def _record_episode(args, model: Model, actions: list[int], policy: str) -> None:
    if not (args.rrd or args.spawn):
        return
    from planner.recording.recorder import record_trace

    actions = model.complete(actions)
    states, costs = model.rollout(actions)
    record_trace(args.rrd, model, states, actions, costs, policy=policy, spawn=args.spawn)


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=2))


def _fmt(value: float) -> str:
    return f"{value:.6g}" if value != int(value) else str(int(value))


# --- scenarios ------------------------------------------------------------------------------------


def cmd_scenarios(args) -> int:
    if args.name:
        print(load_scenario(args.name).to_yaml(), end="")
        return 0
    if args.json:
        _print_json(
            [
                {
                    "name": n,
                    "tau": s.tau,
                    "nodes": [list(x.cell) for x in s.nodes],
                    "battery_quanta": s.nodes[0].battery_quanta,
                }
                for n, s in PRESETS.items()
            ]
        )
        return 0
    print(f"{'name':<16} {'tau':>4} {'e_max':>6}  nodes (cells)")
    for name, s in PRESETS.items():
        cells = " ".join(f"({n.cell[0]},{n.cell[1]})" for n in s.nodes)
        print(f"{name:<16} {s.tau:>4} {s.nodes[0].battery_quanta:>6}  {cells}")
    print(f"\n{len(PRESETS)} presets; `planner scenarios NAME` prints one as YAML.")
    return 0


# --- simulate -------------------------------------------------------------------------------------


def cmd_simulate(args) -> int:
    from planner.policies.simulate import read_actions_file, simulate

    model = Model(load_scenario(args.scenario))
    actions = read_actions_file(model, args.actions)
    trace = simulate(model, actions)
    _record_episode(args, model, actions, policy="simulate " + str(args.actions))
    if args.json:
        _print_json({"sum_aoi": trace.sum_aoi, "slots": [r.__dict__ for r in trace.slots]})
        return 0
    print(f"{'slot':>4}  {'cell':<8} {'slack':>5}  {'action':<7} {'cost':>8}  aoi | battery")
    for r in trace.slots:
        action = f"{r.action[0]} {r.action[1]}"
        print(
            f"{r.slot:>4}  {str(tuple(r.cell)):<8} {r.slack:>5}  {action:<7} {_fmt(r.cost):>8}  "
            f"{' '.join(map(str, r.aoi))} | {' '.join(map(str, r.battery))}"
        )
    print(f"sum-AoI G = {_fmt(trace.sum_aoi)}  (final cell {tuple(trace.final_cell)})")
    return 0


# --- solve ----------------------------------------------------------------------------------------


def cmd_solve(args) -> int:
    from planner.policies.simulate import actions_as_pairs
    from planner.search.lower_bound import certify
    from planner.search.solver import solve

    model = Model(load_scenario(args.scenario))
    started = time.perf_counter()
    solution = solve(model, method=args.method, time_limit_s=args.time_limit)
    seconds = time.perf_counter() - started
    # a certified lower bound on G for every method: the plan is optimal only where they meet
    cert = certify(model, solution.sum_aoi, solution.optimal, state_budget=args.bound_states)
    pairs = actions_as_pairs(model, solution.actions)
    if args.json:
        _print_json(
            {
                "sum_aoi": solution.sum_aoi,
                "actions": pairs,
                "method": solution.method,
                "lower_bound": cert.lower_bound,
                "gap": cert.gap,
                "lower_bound_method": cert.method,
                "optimal": cert.optimal,
                "seconds": seconds,
                "lower_bound_seconds": cert.seconds,
            }
        )
        return 0
    kind = "optimal" if cert.optimal else "best found (not proved optimal)"
    print(
        f"{model.scenario.name}: sum-AoI G = {_fmt(solution.sum_aoi)}, {kind}, "
        f"{solution.method} in {seconds:.3f} s"
    )
    print(
        f"certified lower bound {_fmt(cert.lower_bound)} ({cert.method}, {cert.seconds:.3f} s): "
        f"gap {100.0 * cert.gap:.2f}%"
    )
    print("actions: " + json.dumps(pairs))
    return 0


# --- eval -----------------------------------------------------------------------------------------


def make_cli_policy(name: str, model: Model, **kwargs):
    """A policy from its CLI name: distance, random, exact, beam, dqn (the shipped model), dqn:PATH."""
    if name == "dqn" or name.startswith("dqn:"):
        from planner.learning.dqn import make_dqn_policy

        return make_dqn_policy(name, model.scenario)
    from planner.policies.baselines import make_policy

    try:
        return make_policy(name, **kwargs)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_eval(args) -> int:
    from planner.policies.evaluate import DEFAULT_EPISODES, evaluate

    model = Model(load_scenario(args.scenario))
    policy = make_cli_policy(args.policy, model)
    episodes = args.episodes or DEFAULT_EPISODES.get(args.policy, 1)
    bar = None
    if episodes > 1 and not args.json:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"eval {args.policy}", unit="ep", leave=False, disable=None)
    result = evaluate(
        model, policy, episodes, seed=args.seed, progress=(lambda k, n: bar.update(1)) if bar else None
    )
    if bar:
        bar.close()
    if args.rrd or args.spawn:  # the first episode, replayed with its seed
        from planner.policies.base import run_episode

        _record_episode(args, model, run_episode(model, policy, seed=args.seed)[1], policy.name)
    if args.json:
        _print_json(result.to_json())
        return 0
    spread = f" +- {_fmt(result.sum_aoi_std)} over {episodes} episodes" if episodes > 1 else ""
    print(f"{model.scenario.name}: policy {result.policy}: sum-AoI G = {_fmt(result.sum_aoi_mean)}{spread}")
    return 0


# --- sitl, fly, plan -----------------------------------------------------------------------------


def cmd_sitl(args) -> int:
    from twin.vehicle import run_vehicle

    if args.scenario:
        scenario = load_scenario(args.scenario)
        print(
            f"scenario {scenario.name}: a planner anchors its {scenario.grid_size} x "
            f"{scenario.grid_size} grid of {scenario.cell_size_m:g} m cells with the start cell "
            f"{list(scenario.start)} at this vehicle's home"
        )
    run_vehicle(
        args.listen, args.speedup, prearm_failure=args.prearm_failure, schedule_supported=not args.no_schedule
    )
    return 0


def cmd_fly(args) -> int:
    from contextlib import ExitStack

    from mission.control import GroundLink
    from planner.flight.fly import FLIGHT_COMMAND_RETRIES, FlightOptions, fly

    if not args.twin:
        raise UsageError("ground-node state (AoI, batteries) comes only from the twin for now: add --twin")
    model = Model(load_scenario(args.scenario))
    policy = make_cli_policy(args.policy or default_fly_policy(model), model)
    log = (
        (lambda line: print(line, file=sys.stderr, flush=True))
        if args.json
        else (lambda line: print(line, flush=True))
    )
    with ExitStack() as stack:
        url = args.connect
        if url is None:
            from twin.vehicle import EmbeddedVehicle

            vehicle = stack.enter_context(EmbeddedVehicle("udp:127.0.0.1:0", speedup=args.speedup))
            url = f"udpout:127.0.0.1:{vehicle.port}"
            log(f"-- Embedded vehicle (ArduCopter conventions) on {vehicle.url}, speed-up {args.speedup:g}x")
        link = stack.enter_context(
            GroundLink.connect(url, timeout_s=args.timeout, command_retries=FLIGHT_COMMAND_RETRIES)
        )
        recorder = None
        if args.rrd or args.spawn:
            from planner.recording.recorder import Recorder

            recorder = stack.enter_context(
                Recorder(model, path=args.rrd, spawn=args.spawn, policy=policy.name)
            )
        options = FlightOptions(mode=args.mode, speedup_hint=args.speedup)
        summary = fly(model, policy, link, options, seed=args.seed, recorder=recorder, log=log)
    if args.json:
        _print_json({"policy": policy.name, **summary.to_json()})
        return 0
    late = ", ".join(map(str, summary.late_slots)) or "none"
    print(
        f"flown G = {_fmt(summary.sum_aoi)} (the twin predicted {_fmt(summary.predicted_sum_aoi)} "
        f"for policy {policy.name}); late slots: {late}; mission time "
        f"{summary.mission_seconds:.1f} s"
    )
    return 0


def _cmd_train(args) -> int:
    from planner.learning.train import cmd_train

    return cmd_train(args)


def _cmd_sweep(args) -> int:
    from planner.experiments.sweep import cmd_sweep

    return cmd_sweep(args)


def _cmd_reproduce(args) -> int:
    from planner.experiments.reproduce import cmd_reproduce

    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers must be at least 1")
    return cmd_reproduce(args)


def default_fly_policy(model: Model) -> str:
    """dqn where a model is shipped for the scenario, else the exact optimum."""
    from planner.learning.checkpoint import SHIPPED_DIR

    return "dqn" if (SHIPPED_DIR / f"{model.scenario.name}.pt").exists() else "exact"


def cmd_plan(args) -> int:
    from mission.wpl import write_wpl
    from planner.flight.plan import grid_origin, plan_mission
    from planner.policies.base import run_episode

    model = Model(load_scenario(args.scenario))
    policy = make_cli_policy(args.policy, model)
    sum_aoi, actions = run_episode(model, policy, seed=args.seed)
    mission = plan_mission(model, actions, grid_origin(model.scenario, args.home))
    write_wpl(args.out, mission.items)
    print(
        f"{args.out}: {len(mission.items)} mission items, {mission.slots} slots, policy "
        f"{policy.name}, planned G = {_fmt(sum_aoi)}"
    )
    return 0
