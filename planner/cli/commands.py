"""The commands of `planner`: each parses nothing, delegates to one function, and prints."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from planner.cli.errors import UsageError
from planner.learning import DEFAULT_GENERAL_BEAM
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
    from planner.search.bounds import RELAXED_TABLE_ENTRIES as SEARCH_ENTRIES
    from planner.search.lower_bound import certify
    from planner.search.solver import solve

    if args.upper_bound is not None and not (0 <= args.upper_bound < float("inf")):
        raise UsageError(f"--upper-bound must be a G >= 0, got {args.upper_bound:g}")
    if args.method == "auto" and (args.upper_bound is not None or args.search_entries != SEARCH_ENTRIES):
        raise UsageError("--upper-bound and --search-entries are for --method exact (or beam: --upper-bound)")
    if args.method == "beam" and args.search_entries != SEARCH_ENTRIES:
        raise UsageError("--search-entries is for --method exact")
    model = Model(load_scenario(args.scenario))
    started = time.perf_counter()
    auto = None
    if args.method == "auto":
        auto = plan_auto(model, args.plan_seconds, _stderr_log, args.general_beam)
        solution = auto.solution
    else:
        options = {"upper_bound": args.upper_bound}
        if args.method == "exact":
            options["table_entries"] = args.search_entries
        try:
            solution = solve(model, method=args.method, time_limit_s=args.time_limit, **options)
        except ValueError as exc:  # only an --upper-bound below every schedule's G gets here
            raise UsageError(f"--upper-bound {args.upper_bound:g}: {exc}") from None
    seconds = time.perf_counter() - started
    # a certified lower bound on G for every method: the plan is optimal only where they meet
    cert = certify(
        model,
        solution.sum_aoi,
        solution.optimal,
        state_budget=args.bound_states,
        wide_entries=args.bound_entries,
    )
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
                **({} if auto is None else {"reason": auto.reason, "candidates": auto.candidates}),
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
    if auto is not None:
        print(f"why: {auto.reason}")
    print("actions: " + json.dumps(pairs))
    return 0


# --- eval -----------------------------------------------------------------------------------------


# = planner.learning.checkpoint.SHIPPED_DIR, known here without importing torch
SHIPPED_MODELS = Path(__file__).resolve().parents[1] / "models"


def _stderr_log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _check_general_beam(width: int) -> int:
    if width < 1:
        raise UsageError(
            f"--general-beam must be a whole number of states per slot >= 1 (1: the general "
            f"network's greedy rollout), got {width}"
        )
    return width


def auto_policy(model: Model, plan_seconds: float | None, log=None, general_beam: int = DEFAULT_GENERAL_BEAM):
    """The `auto` policy, with the shipped DQN as a candidate where one exists for the scenario, and
    the shipped general model (its beam of `general_beam` states per slot) on every scenario."""
    from planner.policies.auto import AutoPolicy

    if plan_seconds is not None and not plan_seconds > 0:
        raise UsageError(f"--plan-seconds must be a number of seconds > 0, got {plan_seconds:g}")
    _check_general_beam(general_beam)
    budget_started = time.perf_counter()  # the DQN's load (torch: seconds) is part of the budget
    candidates = {}
    if (SHIPPED_MODELS / f"{model.scenario.name}.pt").exists():
        from planner.learning.dqn import make_dqn_policy

        candidates["dqn"] = make_dqn_policy("dqn", model.scenario)
    if (SHIPPED_MODELS / "general.pt").exists():  # the general planner: a seed on every scenario
        from planner.learning.general import make_general_policy

        candidates["general"] = make_general_policy("general", general_beam)
    return AutoPolicy(plan_seconds, candidates=candidates, progress=log, budget_started=budget_started)


def plan_auto(model: Model, plan_seconds: float | None, log, general_beam: int = DEFAULT_GENERAL_BEAM):
    """`auto`'s plan from s(1), its progress on `log`: the `AutoSolution` (what won and why)."""
    policy = auto_policy(model, plan_seconds, log, general_beam)
    log(f"-- Planning {model.scenario.name} (auto, budget {plan_seconds:g} s)")
    policy.reset(model)
    return policy.last


MAX_GENERAL_POLISH = 10_000_000  # local-search states: minutes of planning; more is a mistake


def make_cli_policy(
    name: str,
    model: Model,
    plan_seconds: float | None = None,
    log=None,
    general_beam: int = DEFAULT_GENERAL_BEAM,
    general_polish: int = 0,
    **kwargs,
):
    """A policy from its CLI name: auto, distance, random, exact, beam, dqn (the shipped model), dqn:PATH,
    general (the shipped general model, planning with its beam of `general_beam` states, then
    `general_polish` states of local search), general:PATH."""
    _check_general_beam(general_beam)  # whichever policy: a bad option is a mistake
    if not 0 <= general_polish <= MAX_GENERAL_POLISH:
        raise UsageError(
            f"--general-polish must be a whole number of local-search states from 0 (the general "
            f"beam's plan as it is) to {MAX_GENERAL_POLISH:,} (minutes), got {general_polish}"
        )
    if name == "auto":
        from planner.search.auto import DEFAULT_PLAN_SECONDS

        seconds = DEFAULT_PLAN_SECONDS if plan_seconds is None else plan_seconds
        return auto_policy(model, seconds, log, general_beam)
    if name == "dqn" or name.startswith("dqn:"):
        from planner.learning.dqn import make_dqn_policy

        return make_dqn_policy(name, model.scenario)
    if name == "general" or name.startswith("general:"):
        from planner.learning.general import make_general_policy

        return make_general_policy(name, general_beam, general_polish)
    from planner.policies.baselines import make_policy

    try:
        return make_policy(name, **kwargs)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_eval(args) -> int:
    from planner.policies.evaluate import DEFAULT_EPISODES, evaluate

    model = Model(load_scenario(args.scenario))
    policy = make_cli_policy(
        args.policy, model, args.plan_seconds, _stderr_log, args.general_beam, args.general_polish
    )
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
    from twin.vehicle import parse_fault, run_vehicle

    faults = [parse_fault(spec, args.fault_text) for spec in args.fault]
    if args.scenario:
        scenario = load_scenario(args.scenario)
        where = (
            f"with the start cell {list(scenario.start)} at this vehicle's home"
            if scenario.geo is None
            else f"at its geo origin ({scenario.geo.origin[0]:.7f}, {scenario.geo.origin[1]:.7f})"
        )
        print(
            f"scenario {scenario.name}: a planner anchors its {scenario.grid_size} x "
            f"{scenario.grid_size} grid of {scenario.cell_size_m:g} m cells {where}"
        )
    params = sitl_params(args.param, args.wind)
    run_vehicle(
        args.listen,
        args.speedup,
        prearm_failure=args.prearm_failure,
        schedule_supported=not args.no_schedule,
        params=params,
        faults=faults,
    )
    return 0


def sitl_params(assignments: list[str], wind: str | None) -> dict[str, float]:
    """`--param NAME=VALUE` and `--wind SPEED,FROM_DEG[,TURB]` as the vehicle's parameters."""
    params: dict[str, float] = {}
    for text in assignments:
        name, sep, value = text.partition("=")
        try:
            params[name.strip().upper()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise UsageError(f"--param must be NAME=VALUE with a number, got {text!r}")
    if wind is not None:
        params.update(zip(("SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_TURB"), parse_cli_wind(wind)))
    return params


def parse_cli_wind(text: str | None) -> tuple[float, float, float] | None:
    from twin.vehicle.wind import WindError, parse_wind

    if text is None:
        return None
    try:
        return parse_wind(text)
    except WindError as error:
        raise UsageError(str(error)) from None


def cmd_fly(args) -> int:
    from contextlib import ExitStack

    from mission.control import GroundLink
    from planner.flight.fly import FLIGHT_COMMAND_RETRIES, FlightOptions, fly

    if not args.twin:
        raise UsageError("ground-node state (AoI, batteries) comes only from the twin for now: add --twin")
    from planner.flight.plan import snapped_nodes

    if args.slot_seconds is not None and args.slot_seconds <= 0:
        raise UsageError(f"--slot-seconds: expected a number > 0, got {args.slot_seconds:g}")
    if args.max_ferry_m < 0:
        raise UsageError(f"--max-ferry-m: expected a distance >= 0, got {args.max_ferry_m:g}")
    model = Model(load_scenario(args.scenario))
    log = _stderr_log if args.json else (lambda line: print(line, flush=True))
    wind = parse_cli_wind(args.wind)
    for line in snapped_nodes(model.scenario):
        log(f"-- {line}")
    policy = make_cli_policy(
        args.policy or default_fly_policy(model),
        model,
        args.plan_seconds,
        log,
        args.general_beam,
        args.general_polish,
    )
    _plan_before_flight(model, policy, args.seed, log)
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
                Recorder(model, path=args.rrd, spawn=args.spawn, kind="flight", policy=policy.name)
            )
        options = FlightOptions(
            mode=args.mode,
            speedup_hint=args.speedup,
            slot_s=args.slot_seconds,
            max_ferry_m=args.max_ferry_m,
            wind=wind,
            fence_margin_m=None if args.no_fence else FlightOptions.fence_margin_m,
        )
        summary = fly(model, policy, link, options, seed=args.seed, recorder=recorder, log=log)
    if args.json:
        _print_json({"policy": policy.name, **summary.to_json()})
        return 0
    late = ", ".join(map(str, summary.late_slots)) or "none"
    ferry = f"; ferry {summary.ferry_m:.1f} m" if summary.ferry_m else ""
    print(
        f"flown G = {_fmt(summary.sum_aoi)} (the twin predicted {_fmt(summary.predicted_sum_aoi)} "
        f"for policy {policy.name}); late slots: {late}; mission time "
        f"{summary.mission_seconds:.1f} s{ferry}"
    )
    ages = ", ".join(
        f"node {m} mean {a['mean']:.1f} s, peak {a['peak']:.1f} s" for m, a in summary.aoi_seconds.items()
    )
    print(
        f"AoI in seconds ({summary.slot_seconds:g} s slots): weighted mean "
        f"{summary.weighted_mean_aoi_s:.1f} s; {ages}"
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
    """auto: the best plan in the budget (the shipped DQN among its candidates where there is one)."""
    return "auto"


def _plan_before_flight(model: Model, policy, seed: int, log) -> None:
    """Plan before any vehicle is started: a planning failure never leaves one flying."""
    if getattr(policy, "name", "") == "auto":
        log(f"-- Planning {model.scenario.name} (auto, budget {policy.seconds:g} s)")
    started = time.perf_counter()
    policy.reset(model, seed)  # a planning policy plans here, once per scenario
    last = getattr(policy, "last", None)
    if last is not None:
        log(
            f"-- Plan: G = {_fmt(last.sum_aoi)} by {last.solution.method} in "
            f"{time.perf_counter() - started:.1f} s: {last.reason}"
        )
    beam = getattr(policy, "plan", None) if getattr(policy, "name", "") == "general" else None
    if beam is not None:  # the general beam's, of --general-beam states per slot
        log(
            f"-- Plan: G = {_fmt(beam.sum_aoi)} by the general beam of width {policy.beam_width} "
            f"({beam.source}) in {time.perf_counter() - started:.1f} s"
        )


def cmd_plan(args) -> int:
    from pathlib import Path

    from planner.flight.plan import PLAN_FORMATS, grid_origin, plan_mission, snapped_nodes, write_planned
    from planner.policies.base import run_episode

    if Path(args.out).suffix.lower() not in PLAN_FORMATS:
        raise UsageError(
            f"--out {args.out}: expected a file ending in {', '.join(PLAN_FORMATS)} (the format follows it)"
        )
    model = Model(load_scenario(args.scenario))
    for line in snapped_nodes(model.scenario):
        print(line)
    policy = make_cli_policy(
        args.policy, model, args.plan_seconds, _stderr_log, args.general_beam, args.general_polish
    )
    _plan_before_flight(model, policy, args.seed, _stderr_log)
    sum_aoi, actions = run_episode(model, policy, seed=args.seed)
    origin = grid_origin(model.scenario, args.home)
    mission = plan_mission(model, actions, origin)
    kind = write_planned(args.out, model, mission, origin)
    suffix = "" if kind == "QGC WPL 110" else f" ({kind})"
    print(
        f"{args.out}: {len(mission.items)} mission items, {mission.slots} slots, policy "
        f"{policy.name}, planned G = {_fmt(sum_aoi)}{suffix}"
    )
    return 0
