"""The `planner` argument parser: every command, option and help text."""

from __future__ import annotations

import argparse
from importlib import metadata

from planner.cli.commands import (
    _cmd_reproduce,
    _cmd_sweep,
    _cmd_train,
    cmd_eval,
    cmd_fly,
    cmd_plan,
    cmd_scenarios,
    cmd_simulate,
    cmd_sitl,
    cmd_solve,
)
from planner.experiments.reproduce import FIGURES as REPRODUCE_FIGURES
from planner.learning import DEFAULT_GENERAL_BEAM, DEFAULT_GENERAL_POLISH
from planner.learning.train_args import add_train_arguments
from planner.search.bounds import RELAXED_TABLE_ENTRIES as SEARCH_ENTRIES
from planner.search.lower_bound import DEFAULT_STATE_BUDGET as LOWER_BOUND_STATES
from planner.search.lower_bound import WIDE_TABLE_ENTRIES as LOWER_BOUND_ENTRIES
from planner.search.solver import EXACT_SEARCH_ENTRIES


def _add_wind_argument(p) -> None:
    p.add_argument(
        "--wind",
        default=None,
        metavar="SPEED,FROM_DEG[,TURB]",
        help="simulated wind as ArduPilot SITL's SIM_WIND_SPD, SIM_WIND_DIR and SIM_WIND_TURB: "
        "m/s, the direction it blows from in degrees, turbulence in m/s (default: still air)",
    )


def _add_recording_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rrd",
        metavar="FILE",
        default=None,
        help="write a rerun recording (map, AoI, battery, events over a slot timeline)",
    )
    p.add_argument(
        "--spawn", action="store_true", help="open a rerun viewer on the recording (needs a display)"
    )


def _add_plan_seconds(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plan-seconds",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="the auto policy's planning budget (default 10): the exact optimum where it is "
        "proven in time, else the best plan of the shipped DQN, the beam search, tours and local search",
    )


def _add_general_beam(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--general-beam",
        type=int,
        default=DEFAULT_GENERAL_BEAM,
        metavar="WIDTH",
        help="states per slot of the general planner's beam (--policy general, and auto's general "
        f"candidate; default {DEFAULT_GENERAL_BEAM}): the best of two beams guided by the network "
        "and its greedy rollout, planned before the first slot; 1: the network's greedy rollout",
    )


def _add_general_polish(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--general-polish",
        type=int,
        default=DEFAULT_GENERAL_POLISH,
        metavar="STATES",
        help="with --policy general: states of local search around the general beam's plan before the "
        f"first slot (default {DEFAULT_GENERAL_POLISH:,}, deterministic, about 0.3 s on average); 0: "
        "the beam's plan as it is",
    )


POLICY_HELP = (
    "auto (the default: the best plan found within --plan-seconds), distance, random, exact, beam, "
    "dqn (the model shipped for the scenario) or dqn:PATH (a checkpoint of `planner train`), "
    "general (the shipped general planner: any field, no training) or general:PATH "
    "(a checkpoint of `planner train --general`)"
)

SCENARIO_HELP = "a preset name (`planner scenarios` lists them) or a path to a scenario YAML file"


def _add_pool_arguments(p: argparse.ArgumentParser) -> None:
    """Where the trials of a sweep run: --workers N here, or --ray ADDRESS."""
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="trials run at once on this machine (default: its cores)",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the trials as Ray tasks: auto (the running cluster), ray://HOST:PORT "
        "(Ray Client) or local (start Ray here); needs the ray extra",
    )


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def _home(text: str):
    from mission.geo import GeoOrigin

    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT_AMSL_M, got {text!r}") from None
    return GeoOrigin(lat, lon, alt)


# --- parser ---------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="planner",
        description="Plan UAV flights and radio schedules that keep the information from "
        "energy-limited ground sensors fresh (minimum weighted sum Age-of-Information), "
        "and fly them over MAVLink.",
        epilog="Example: planner solve paper-2 --json; planner eval paper-4-tau50 --policy random",
    )
    try:
        version = metadata.version("uav-aoi-planner")
    except metadata.PackageNotFoundError:
        version = "unknown"
    parser.add_argument("--version", action="version", version=f"%(prog)s {version}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "scenarios",
        help="list the paper's scenario presets, or print one as YAML",
        description="Without NAME: the presets. With NAME (a preset or a YAML "
        "file): the resolved scenario as YAML, ready to edit.",
    )
    p.add_argument("name", nargs="?", metavar="NAME", help=SCENARIO_HELP)
    p.add_argument("--json", action="store_true", help="machine-readable list")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser(
        "simulate",
        help="replay an action sequence in the twin, slot by slot",
        description="Replay FILE's actions in the twin and print G with the "
        "per-slot trace. An infeasible action is an error naming the "
        "slot and the reason (exit 2).",
    )
    p.add_argument("scenario", metavar="SCENARIO", help=SCENARIO_HELP)
    p.add_argument(
        "--actions",
        required=True,
        metavar="FILE",
        help='JSON list of [move, node] pairs, e.g. [["N", 0], ["E", 1]]: move one of '
        "N S E W I, node 0 for none or 1..M. After arrival at the final cell the "
        "list may stop: (I, 0) fills the remaining slots.",
    )
    p.add_argument("--json", action="store_true", help="print {sum_aoi, slots} as JSON")
    _add_recording_arguments(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "solve",
        help="the best plan of a scenario: auto (default), the exact optimum or the beam search",
        description="Auto: the best plan found within --plan-seconds (the exact optimum where it is "
        "proven in time, else the best of the shipped DQN, node tours, the beam search and local "
        "search), saying which won and why. Exact: dynamic programming over reachable states with "
        "dominance and bound pruning, proving optimality. Beam: the "
        "same expansion keeping the best states per slot (a G, not a "
        "proof), for instances too large for the exact solver.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help=SCENARIO_HELP)
    p.add_argument(
        "--method",
        choices=["auto", "exact", "beam"],
        default="auto",
        help="auto (default: the best plan within --plan-seconds, saying which candidate won and "
        "why), exact or beam",
    )
    _add_plan_seconds(p)
    _add_general_beam(p)
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="SECONDS",
        help="give up the exact search after this long (default: no limit)",
    )
    p.add_argument(
        "--upper-bound",
        type=float,
        default=None,
        metavar="G",
        help="exact: prune by this G, one a known plan achieves (a stored best plan's), instead of "
        "the beam search's: it proves that G optimal or finds a better schedule",
    )
    p.add_argument(
        "--search-entries",
        type=_positive_int,
        default=SEARCH_ENTRIES,
        metavar="N",
        help="exact: entries of one slot's table of the dual bound that prunes the search: more "
        "raise its AoI cap, fewer states, tables of tau x 3 x N x 4 bytes (default "
        f"{SEARCH_ENTRIES:,}; with --upper-bound, {EXACT_SEARCH_ENTRIES:,} proves paper-4-tau50 and "
        "tau60, 2,500,000 tau70 and tau80)",
    )
    p.add_argument(
        "--bound-states",
        type=_positive_int,
        default=LOWER_BOUND_STATES,
        metavar="N",
        help="states the lower-bound search may expand when the plan is not proved optimal "
        f"(default {LOWER_BOUND_STATES:,})",
    )
    p.add_argument(
        "--bound-entries",
        type=_positive_int,
        default=LOWER_BOUND_ENTRIES,
        metavar="N",
        help="entries of one slot's table of the wide dual relaxation: more raise its AoI cap, a "
        "tighter bound where ages grow long (scenario 3), and take longer "
        f"(default {LOWER_BOUND_ENTRIES:,})",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print {sum_aoi, actions, method, lower_bound, gap, lower_bound_method, optimal, "
        "seconds, lower_bound_seconds} as JSON",
    )
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser(
        "eval",
        help="the sum-AoI G of a policy, over episodes",
        description="Run POLICY in the twin and report the mean and spread of G.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help=SCENARIO_HELP)
    p.add_argument("--policy", default="auto", metavar="POLICY", help=POLICY_HELP)
    _add_plan_seconds(p)
    _add_general_beam(p)
    _add_general_polish(p)
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        metavar="K",
        help="episodes to average (default: 1000 for random, 1 otherwise)",
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the first episode; episode k uses S + k"
    )
    p.add_argument(
        "--json", action="store_true", help="print {policy, sum_aoi_mean, sum_aoi_std, episodes} as JSON"
    )
    _add_recording_arguments(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser(
        "train",
        help="train the DQN planner on a scenario",
        description="Deep Q-learning on the batched twin, with action masking, "
        "Double DQN and a target network; greedy evaluation against the "
        "exact optimum (or the beam search bound), checkpoints, CSV "
        "metrics. Ctrl-C saves a resumable checkpoint.",
    )
    add_train_arguments(p)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser(
        "sweep",
        help="run scenarios x seeds x hyperparameters as stored trials",
        description="Every trial of SPEC (training and evaluation runs) on a "
        "process pool over this machine's cores, or as Ray tasks; each "
        "one stored in DIR/sweep.db as it ends. Ctrl-C keeps what is "
        "stored; --resume runs the rest. The spec format: "
        "examples/sweeps/paper-4.yaml, `pydoc planner.experiments.sweep`.",
    )
    p.add_argument("spec", nargs="?", metavar="SPEC.yaml", help="the sweep spec (not needed with --report)")
    _add_pool_arguments(p)
    p.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="the sweep's folder (default: sweeps/NAME, NAME the spec's name)",
    )
    p.add_argument("--resume", action="store_true", help="run only the trials DIR does not hold as done")
    p.add_argument(
        "--report",
        default=None,
        metavar="DIR",
        help="print the sweep in DIR as a markdown table and write its plots there",
    )
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser(
        "reproduce",
        help="the paper's figures (3, 4, 5a-c) as PNG, CSV and markdown",
        description="Run the paper's figures through `planner sweep` and write "
        "OUT/FIGURE.png, .csv and .md, and OUT/README.md with every "
        "table: fig3 (DQN convergence on paper-1-y5..y10, 5 seeds, the "
        "exact optimum as a line), fig4 (the paper-2 route, scheduled "
        "updates marked), fig5a/b/c (G of the DQN, distance-based, "
        "random walk and the exact or beam bound against e_max, tau "
        "and the spread k). The sweeps live in OUT/sweeps/: a stopped "
        "run resumes where it stopped.",
    )
    p.add_argument(
        "--figure",
        default="all",
        choices=("all", *REPRODUCE_FIGURES),
        help="one figure, or all of them (default)",
    )
    p.add_argument(
        "--out", default="reproduce", metavar="DIR", help="where the figures go (default: reproduce/)"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="two instances per figure, tiny budgets, one seed: checks the pipeline in "
        "about a minute; the figures mean nothing",
    )
    _add_pool_arguments(p)
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser(
        "sitl",
        help="run the embedded MAVLink vehicle (ArduCopter conventions)",
        description="A simulated quadrotor speaking MAVLink as ArduCopter SITL does "
        "(modes, arming, take-off, GUIDED, missions in AUTO, telemetry), "
        "for any ground station. Ctrl-C stops it.",
    )
    p.add_argument("scenario", nargs="?", metavar="SCENARIO", help=SCENARIO_HELP + " (optional)")
    p.add_argument(
        "--listen",
        default="tcp:127.0.0.1:5760",
        metavar="URL",
        help="tcp:HOST:PORT serves TCP as SITL does on 5760 (default "
        "tcp:127.0.0.1:5760); udp:HOST:PORT listens on UDP and answers whoever "
        "talks to it; udpout:HOST:PORT sends to a ground station listening there",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="X",
        help="simulated time runs X times faster than wall time (default 1)",
    )
    p.add_argument(
        "--prearm-failure",
        default=None,
        metavar="TEXT",
        help='refuse to arm with "PreArm: TEXT" (to test a ground station)',
    )
    p.add_argument(
        "--no-schedule",
        action="store_true",
        help="answer the schedule command MAV_CMD_USER_1 UNSUPPORTED, as stock ArduPilot does",
    )
    _add_wind_argument(p)
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set an ArduPilot parameter at start, in its own units (repeatable): "
        "FS_GCS_ENABLE=1, BATT_FS_LOW_ACT=2, FENCE_ENABLE=1, WPNAV_SPEED=500 ...",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND[:ARG]@SECONDS",
        help="misbehave on purpose, SECONDS of simulated time after take-off (repeatable): "
        "mode:NAME (switch to LOITER, STABILIZE, RTL, ... as a pilot or failsafe would), "
        "position-nan, position-jump[:METRES] (default 5000), position-freeze, "
        "link-drop[:SECONDS] (of wall time, default 4), reboot, "
        "mission-clear, mission-replace (as another ground station would)",
    )
    p.add_argument(
        "--fault-text",
        default=None,
        metavar="TEXT",
        help="send this STATUSTEXT just before each fault, as a failsafe announces itself",
    )
    p.set_defaults(func=cmd_sitl)

    p = sub.add_parser(
        "fly",
        help="fly a policy online over MAVLink, the twin validating each slot",
        description="Each slot, the policy's action in the twin's state becomes "
        "MAVLink commands to the vehicle (guided: a reposition to the "
        "next cell plus the schedule command; mission: the whole plan "
        "uploaded and flown in AUTO); the twin advances with the "
        "vehicle's reported position. Without --connect it flies the "
        "embedded vehicle. The grid is placed with the start cell at "
        "the vehicle's home, or where the scenario's geo block puts it "
        "(then the vehicle first ferries from home to the start cell).",
    )
    p.add_argument(
        "scenario",
        nargs="?",
        default="paper-2",
        metavar="SCENARIO",
        help=SCENARIO_HELP + " (default paper-2)",
    )
    p.add_argument(
        "--twin",
        action="store_true",
        help="take the ground nodes' AoI and batteries from the twin (required for now)",
    )
    p.add_argument(
        "--connect",
        default=None,
        metavar="URL",
        help="fly a SITL there instead of the embedded vehicle: tcp:HOST:PORT "
        "connects (ArduPilot SITL: tcp:127.0.0.1:5760), udpin:HOST:PORT listens "
        "(MAVProxy's output, 14550), udpout:HOST:PORT sends first",
    )
    p.add_argument("--policy", default=None, metavar="POLICY", help=POLICY_HELP)
    _add_plan_seconds(p)
    _add_general_beam(p)
    _add_general_polish(p)
    p.add_argument(
        "--mode",
        choices=["guided", "mission"],
        default="guided",
        help="guided (default): decide slot by slot; mission: upload the whole plan and fly it in AUTO",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=20.0,
        metavar="X",
        help="the embedded vehicle's time speed-up (default 20); with --connect, the "
        "SITL's own speed-up, used to scale the slot timeouts",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="wait this long for the vehicle's heartbeat (default 10)",
    )
    p.add_argument(
        "--slot-seconds",
        type=float,
        default=None,
        metavar="S",
        help="a slot's duration in mission time (guided mode): the next slot starts when the cell "
        "is reached and the slot time is up (default: one cell at the vehicle's WPNAV_SPEED plus "
        "the speed ramps and 2 s settling, printed at the start)",
    )
    p.add_argument(
        "--max-ferry-m",
        type=float,
        default=2000.0,
        metavar="M",
        help="refuse to fly when the start cell of a scenario's geo block is further than this "
        "from the vehicle's home (default 2000)",
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="the policy's seed")
    _add_wind_argument(p)
    p.add_argument(
        "--no-fence",
        action="store_true",
        help="do not upload the geofence (the grid plus 20 m; FENCE_TYPE = 4, FENCE_ENABLE = 1) "
        "before arming",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the summary {policy, sum_aoi, predicted_sum_aoi, late_slots, "
        "mission_seconds, route, route_latlon, ferry_m, slot_seconds, aoi_seconds, "
        "weighted_mean_aoi_s} as JSON (progress goes to stderr)",
    )
    _add_recording_arguments(p)
    p.set_defaults(func=cmd_fly)

    p = sub.add_parser(
        "plan",
        help="write the planned mission as a QGC WPL 110, QGroundControl .plan or GeoJSON file",
        description="Plan the episode in the twin and write it as a mission that "
        "QGroundControl, Mission Planner and MAVProxy load: home, "
        "take-off, a waypoint per slot, the schedule as "
        "MAV_CMD_DO_SEND_SCRIPT_MESSAGE (217) items, land.",
    )
    p.add_argument("scenario", metavar="SCENARIO", help=SCENARIO_HELP)
    p.add_argument("--policy", default="auto", metavar="POLICY", help=POLICY_HELP)
    _add_plan_seconds(p)
    _add_general_beam(p)
    _add_general_polish(p)
    p.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        help="the file to write; its extension picks the format: .waypoints (QGC WPL 110), "
        ".plan (QGroundControl's JSON plan: mission, fence, rally points), .geojson (route, "
        "nodes and scheduled updates for GIS tools)",
    )
    p.add_argument(
        "--home",
        type=_home,
        default=None,
        metavar="LAT,LON,ALT",
        help="the vehicle's home, where the start cell is placed (default: ArduPilot "
        "SITL's CMAC, -35.363261,149.165230,584); a scenario's geo block places the grid instead",
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="the policy's seed")
    p.set_defaults(func=cmd_plan)
    return parser
