"""The arguments of `planner train`, kept free of torch so that every other command starts fast."""

from __future__ import annotations

# The names of planner.presets.TRAINING_PRESETS (tests/test_cli.py keeps the two in step).
TRAINING_PRESET_NAMES = ("default", "demo", "paper")


def add_train_arguments(parser) -> None:
    """The arguments of `planner train SCENARIO [--preset NAME] [--steps N] [--seed S] [--out DIR]
    [--resume]`."""
    parser.add_argument(
        "scenario",
        nargs="?",
        metavar="SCENARIO",
        help="a preset name (`planner scenarios` lists them) or a scenario YAML file (none with --general)",
    )
    parser.add_argument(
        "--general",
        action="store_true",
        help="train the general planner instead, once for every field: an expert plans --scenarios "
        "generated scenarios, the set network imitates it (runs/general__SEED__TIME; --ship makes it "
        "planner/models/general.pt, `--policy general`)",
    )
    parser.add_argument(
        "--scenarios",
        type=int,
        default=None,
        metavar="N",
        help="with --general: generated training scenarios the expert labels (default 200)",
    )
    parser.add_argument(
        "--dagger-rounds",
        type=int,
        default=None,
        metavar="R",
        help="with --general: DAgger rounds after the imitation (default 0): the best network so far "
        "plays every training scenario, the expert plans on from a few states it reached, and "
        "--steps more gradient steps learn from all labels",
    )
    parser.add_argument(
        "--dagger-scenarios",
        type=int,
        default=None,
        metavar="N",
        help="with --dagger-rounds: the first N training scenarios are played each round (default 0: "
        "all of them; the expert takes a few seconds per state)",
    )
    parser.add_argument(
        "--dagger-learning-rate",
        type=float,
        default=None,
        metavar="LR",
        help="with --dagger-rounds: Adam's step size in the DAgger rounds (default: the imitation's "
        "1e-3); each round starts from the best network so far, so a smaller one (3e-4) overfits later",
    )
    parser.add_argument(
        "--expert-seconds",
        type=float,
        default=None,
        metavar="S",
        help="with --general: the expert is `planner solve --method auto` within S seconds a scenario "
        "(and a DAgger state) instead of the fixed-budget tours and local search (default 0: fixed); "
        "far better plans to imitate, labels that depend on this machine's speed",
    )
    parser.add_argument(
        "--refit",
        action="store_true",
        help="with --general and --out DIR: train a fresh network on every label DIR already holds "
        "(labels.jsonl, dagger-R.jsonl), labelling nothing: minutes for a larger network or a longer "
        "schedule on labels that cost the expert an hour",
    )
    parser.add_argument(
        "--width",
        type=int,
        default=None,
        metavar="N",
        help="with --general: units of every embedding of the set network (default 32)",
    )
    parser.add_argument(
        "--heads", type=int, default=None, metavar="N", help="with --general: attention heads (default 4)"
    )
    parser.add_argument(
        "--layers",
        type=int,
        default=None,
        metavar="N",
        help="with --general: self-attention layers over the nodes (default 2)",
    )
    parser.add_argument(
        "--batch-size",
        type=int,
        default=None,
        metavar="N",
        help="with --general: states per gradient step (default 128)",
    )
    parser.add_argument(
        "--learning-rate",
        type=float,
        default=None,
        metavar="LR",
        help="with --general: Adam's step size, decayed by a cosine to a tenth (default 1e-3)",
    )
    parser.add_argument(
        "--ema",
        type=float,
        default=None,
        metavar="DECAY",
        help="with --general: validate and keep the moving average of the weights, this decay per "
        "gradient step (0.999: about the last thousand steps; default 0: the weights themselves)",
    )
    parser.add_argument(
        "--preset",
        choices=TRAINING_PRESET_NAMES,
        default="default",
        help="hyperparameters: 'default' (tuned to reach the optimum fastest), 'demo' (default "
        "plus the best plan auto finds as a demonstration, for the large instances of scenarios 3-5) or "
        "'paper' (the authors' settings)",
    )
    parser.add_argument(
        "--demo",
        default=None,
        metavar="auto|PLAN.json",
        help="learn from a demonstration as well (DQfD: its transitions in every gradient step, with a "
        "large-margin loss toward its actions): 'auto' (the plan `planner solve --method auto` finds "
        "in its deterministic budget) or a plan JSON of [move, node] pairs; the greedy network still "
        "acts alone when evaluated",
    )
    parser.add_argument(
        "--init",
        default=None,
        metavar="general|general:PATH",
        help="start from the general planner (the shipped model, or a checkpoint of `planner train "
        "--general`): before the first step the per-field network is pre-trained on the general "
        "planner's plan on this field (as --policy general flies it; its cost-to-go and a margin toward "
        "its actions) until it "
        "plays it, then trains as usual with that plan as a demonstration (DQfD), replaced by any "
        "training episode that beats it; the run's metadata records the init and each demonstration",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        metavar="N",
        help="environment steps in total (default: the preset's for the scenario); with --general, "
        "gradient steps (default 4000)",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="random seed")
    parser.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="run folder (default: runs/SCENARIO__dqn-PRESET__SEED__TIME)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out (default: the newest matching run)"
    )
    parser.add_argument(
        "--ship",
        action="store_true",
        help="also copy the trained policy to planner/models/SCENARIO.pt, the "
        "model `--policy dqn` and `planner fly` use (for maintainers)",
    )
    parser.add_argument(
        "--rrd",
        metavar="FILE",
        default=None,
        help="write a rerun recording of the training curves (loss, greedy G, epsilon on a step timeline)",
    )
    parser.add_argument(
        "--spawn", action="store_true", help="open a rerun viewer on the recording (needs a display)"
    )
