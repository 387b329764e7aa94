"""`planner train --general`: the general planner, trained once on a distribution of scenarios.

Imitation, the cheapest strong signal on a small machine: an expert plans each generated scenario
(`planner.learning.general_labels`: tours and local search, a fixed state budget), and the network
learns to choose the expert's action in every state of its plan (cross-entropy over the feasible
actions only: the mask stays where the network chooses). A run writes into its folder:

- `labels.jsonl`: the expert's plans, one line per scenario (resumable: labelled seeds are kept);
- `general.pt` + `general.json`: the network with the best validation gap so far (what
  `--policy general:PATH` plays; `--ship` copies it to planner/models/general.pt);
- `resume.pt` + `resume.json`: network, optimiser, generator and counters, every
  `checkpoint_interval` steps, at the end and on Ctrl-C; `--resume` goes on from there;
- `metrics.csv`: one row per validation (the greedy G's mean gap to the expert on held-out seeds).

`refit` trains a fresh network on every label a run folder already holds (`labels.jsonl` and the
DAgger rounds' `dagger-R.jsonl`), labelling nothing: the labels cost an hour of the expert, a
larger network or a longer schedule on them costs minutes. It resumes from `resume-refit.pt`.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from planner.learning.checkpoint import CheckpointError, _replace_atomically, load_tensors
from planner.learning.general import (
    NODE_FEATURES,
    NUM_MOVES,
    PAIR_FEATURES,
    GeneralConfig,
    GeneralNetwork,
    StateEncoder,
    general_episode,
    load_general,
    save_general,
)
from planner.learning.general_labels import (
    DAGGER_LOCAL_STATES,
    EXPERT_LOCAL_STATES,
    dagger_labels,
    label_scenarios,
    read_label_rows,
)
from planner.learning.train import _interrupt_flag
from twin.generator import GeneratorSettings, generate_scenario
from twin.model import Model

# Seeds of the generator: training scenarios from here on, validation from VALIDATION_SEED_BASE;
# the benchmark's held-out scenarios (seeds 0..) are never used in training.
TRAIN_SEED_BASE = 1_000_000
VALIDATION_SEED_BASE = 2_000_000
GENERAL_RUNS_DIR = Path("runs")
# What the general planner trains on: the generator's scenarios (the benchmark's held-out set is
# drawn from its defaults), a quarter of them with the plenty of battery the paper's scenarios 3-5
# have (32-1024 updates a node; the default generator's at most 40), each otherwise the same.
TRAIN_SETTINGS = GeneratorSettings(plenty_battery_share=0.25)
METRICS_FIELDS = ("steps", "epoch", "wall_s", "loss", "accuracy", "validation_gap", "best_gap", "phase")


@dataclass(frozen=True)
class GeneralTrainConfig:
    """One `planner train --general` run."""

    scenarios: int = 200
    """generated training scenarios labelled by the expert"""
    validation_scenarios: int = 32
    """held-out generated scenarios the greedy G is validated on"""
    steps: int = 4_000
    """gradient steps in all"""
    batch_size: int = 128
    """states per gradient step"""
    learning_rate: float = 1e-3
    """Adam step size (decayed by a cosine to a tenth)"""
    validation_interval: int = 500
    """gradient steps between validations"""
    checkpoint_interval: int = 1_000
    """gradient steps between resumable checkpoints"""
    torch_threads: int = 1
    """CPU threads for torch"""
    dagger_rounds: int = 0
    """DAgger rounds after the imitation: the best network so far plays every training scenario,
    the expert plans the rest from `dagger_states` states it visits, and `steps` more gradient
    steps learn from all labels (the learner's own mistakes are where pure imitation fails)"""
    dagger_states: int = 3
    """states per training scenario and round where DAgger asks the expert"""
    dagger_scenarios: int = 0
    """training scenarios DAgger plays each round, the first ones (0: all): each costs the expert
    a few seconds per state"""
    dagger_learning_rate: float = 0.0
    """Adam's step size in the DAgger rounds (0: `learning_rate`): each round starts from the best
    network so far, which a full step size soon overfits"""
    expert_seconds: float = 0.0
    """0: the fixed-budget expert (tours and local search, machine-independent labels); else
    `solve_auto` within this much wall time per scenario and per DAgger state (far stronger)"""
    width: int = 32
    """the network's units of every embedding (`GeneralConfig`)"""
    heads: int = 4
    """the network's attention heads"""
    layers: int = 2
    """the network's self-attention layers over the nodes"""
    ema: float = 0.0
    """0: validate and keep the trained weights; else their exponential moving average with this
    decay per gradient step (0.999: over about the last thousand steps), which plays steadier
    than the weights of any one step"""

    def network(self) -> GeneralConfig:
        return GeneralConfig(width=self.width, heads=self.heads, layers=self.layers)

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class Dataset:
    """States of the expert's plans, padded to the largest M: the network's inputs and targets."""

    nodes: torch.Tensor
    uav: torch.Tensor
    moves: torch.Tensor
    pairs: torch.Tensor
    valid: torch.Tensor
    mask: torch.Tensor  # (N, 5 (M_max + 1)) feasible actions, padded numbering
    target: torch.Tensor  # (N,) the expert's action, padded numbering
    experts: dict[str, int] = field(default_factory=dict)  # plans per rows' "expert" (unnamed: "fixed")

    def __len__(self) -> int:
        return int(self.target.shape[0])


def build_dataset(rows: list[dict], settings: GeneratorSettings) -> Dataset:
    """Every state of every labelled plan (after its unlabelled prefix) where the choice is not forced."""
    m_max = settings.nodes_max
    width = m_max + 1
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("nodes", "uav", "moves", "pairs", "valid", "mask")}
    targets = []
    for row in rows:
        model = Model(generate_scenario(int(row["seed"]), settings))
        encoder = StateEncoder(model)
        m = model.num_nodes
        state = model.initial_state()
        for action in row.get("prefix", []):  # DAgger's: the learner's way to the labelled state
            state, _ = model.step(state, action)
        for action in row["actions"]:
            if model.done(state) or model.arrived(state):
                break
            mask = model.action_mask(state)
            if mask.sum() > 1:
                nodes, uav, moves, pairs = encoder.encode(state)
                padded_nodes = np.zeros((m_max, NODE_FEATURES), np.float32)
                padded_nodes[:m] = nodes
                padded_pairs = np.zeros((NUM_MOVES, m_max, PAIR_FEATURES), np.float32)
                padded_pairs[:, :m] = pairs
                valid = np.zeros(m_max, bool)
                valid[:m] = True
                padded_mask = np.zeros((NUM_MOVES, width), bool)
                padded_mask[:, : m + 1] = mask.reshape(NUM_MOVES, m + 1)
                move, node = model.decode_action(action)
                parts["nodes"].append(padded_nodes)
                parts["uav"].append(uav)
                parts["moves"].append(moves)
                parts["pairs"].append(padded_pairs)
                parts["valid"].append(valid)
                parts["mask"].append(padded_mask.reshape(-1))
                targets.append(move * width + node)
            state, _ = model.step(state, action)
    stacked = {k: torch.from_numpy(np.stack(v)) for k, v in parts.items()}
    experts = dict(Counter(row.get("expert", "fixed") for row in rows))
    return Dataset(**stacked, target=torch.tensor(targets, dtype=torch.int64), experts=experts)


def imitation_loss(
    network: GeneralNetwork, batch: tuple[torch.Tensor, ...]
) -> tuple[torch.Tensor, torch.Tensor]:
    """(cross-entropy of the expert's action among the feasible ones, accuracy): scores are costs."""
    nodes, uav, moves, pairs, valid, mask, target = batch
    scores = network(nodes, uav, moves, pairs, valid).reshape(len(target), -1)
    logits = (-scores).masked_fill(~mask, -1e9)
    loss = nn.functional.cross_entropy(logits, target)
    accuracy = (logits.argmax(dim=1) == target).float().mean()
    return loss, accuracy


def validation_gap(network: GeneralNetwork, models: list[Model], expert_g: list[float]) -> float:
    """Mean relative gap of the greedy G to the expert's G."""
    network.eval()
    gaps = [general_episode(network, model)[0] / g - 1.0 for model, g in zip(models, expert_g)]
    network.train()
    return float(np.mean(gaps))


def _seeds(base: int, count: int) -> range:
    return range(base, base + count)


def train_general(
    out_dir: str | Path | None = None,
    config: GeneralTrainConfig = GeneralTrainConfig(),
    settings: GeneratorSettings = TRAIN_SETTINGS,
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
    init: str | Path | None = None,
    refit: bool = False,
) -> dict:
    """Label, then imitate; returns the run's summary (also in general.json's metadata). `refit`:
    a fresh network on the folder's labels alone (the module docstring)."""
    out = (
        Path(out_dir)
        if out_dir is not None
        else GENERAL_RUNS_DIR / f"general__{seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    )
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.torch_threads)
    say = print if progress else (lambda *a, **k: None)
    summary: dict = {"out_dir": str(out)}
    with _interrupt_flag() as interrupt:
        started = time.perf_counter()
        labels = label_scenarios(
            out / "labels.jsonl",
            [
                *_seeds(TRAIN_SEED_BASE, config.scenarios),
                *_seeds(VALIDATION_SEED_BASE, config.validation_scenarios),
            ],
            settings,
            stop=interrupt.is_set,
            expert_seconds=config.expert_seconds,
            progress=lambda row: say(
                f"label {row['seed']}: expert G = {row['sum_aoi']:.6g} ({row['seconds']:.1f} s)", flush=True
            ),
        )
        label_seconds = time.perf_counter() - started  # this run's part; the labels' own total below
        if interrupt.is_set():
            say(f"interrupted while labelling ({len(labels)} labelled): resume with --resume --out {out}")
            return {**summary, "interrupted": True}
        train_rows = [labels[s] for s in _seeds(TRAIN_SEED_BASE, config.scenarios)]
        valid_seeds = list(_seeds(VALIDATION_SEED_BASE, config.validation_scenarios))
        validation_models = [Model(generate_scenario(s, settings)) for s in valid_seeds]
        validation_g = [float(labels[s]["sum_aoi"]) for s in valid_seeds]
        labelling_seconds = sum(
            float(labels[s]["seconds"]) for s in [*_seeds(TRAIN_SEED_BASE, config.scenarios), *valid_seeds]
        )
        validation = (validation_models, validation_g)
        run = (resume, interrupt, say, init)  # how the run goes: resumed, stopped, reported, started from
        if refit:
            return {
                **summary,
                **_refit(out, train_rows, validation, config, settings, seed, run, labelling_seconds),
            }
        dataset = build_dataset(train_rows, settings)
        say(
            f"{len(dataset)} states from {len(train_rows)} expert plans ({labelling_seconds:.0f} s of "
            f"labelling in all, {label_seconds:.0f} s of it in this run)"
        )
        summary.update(_imitate(out, dataset, validation, config, settings, seed, run, labelling_seconds))
        dagger_rows: list[dict] = []
        for phase in range(1, config.dagger_rounds + 1):
            if interrupt.is_set():
                break
            learner = load_general(out / "general.pt")[0]
            rounds = dagger_labels(
                out / f"dagger-{phase}.jsonl",
                lambda model: general_episode(learner, model)[1],
                _seeds(TRAIN_SEED_BASE, min(config.dagger_scenarios or config.scenarios, config.scenarios)),
                settings,
                states_per_scenario=config.dagger_states,
                stop=interrupt.is_set,
                expert_seconds=config.expert_seconds,
            )
            if interrupt.is_set():
                say(f"interrupted in DAgger round {phase}'s labelling: resume with --resume --out {out}")
                return {**summary, "interrupted": True}
            dagger_rows += [row for rows in rounds.values() for row in rows]
            labelling_seconds += sum(float(row["seconds"]) for rows in rounds.values() for row in rows)
            dataset = build_dataset(train_rows + dagger_rows, settings)
            say(f"DAgger round {phase}: {len(dagger_rows)} learner states labelled, {len(dataset)} states")
            run = (resume, interrupt, say, out / "general.pt")
            summary.update(
                _imitate(
                    out,
                    dataset,
                    validation,
                    config,
                    settings,
                    seed,
                    run,
                    labelling_seconds,
                    phase,
                    summary["best_gap"],
                )
            )
        summary["label_seconds"] = labelling_seconds
    return summary


def _refit(out, train_rows, validation, config, settings, seed, run, labelling_seconds) -> dict:
    """A fresh network imitates every label in `out`: the expert's plans and every DAgger round's."""
    rounds = sorted(out.glob("dagger-*.jsonl"), key=lambda p: int(p.stem.split("-")[1]))
    dagger_rows = [row for path in rounds for row in read_label_rows(path)]
    dataset = build_dataset(train_rows + dagger_rows, settings)
    resume, interrupt, say, _ = run
    label_seconds = labelling_seconds + sum(float(row["seconds"]) for row in dagger_rows)
    say(
        f"refit on {len(dataset)} states: {len(train_rows)} expert plans and {len(dagger_rows)} DAgger "
        f"states of {len(rounds)} rounds ({label_seconds:.0f} s of labelling in all)"
    )
    return {
        **_imitate(
            out,
            dataset,
            validation,
            config,
            settings,
            seed,
            (resume, interrupt, say, None),
            label_seconds,
            "refit",
        ),
        "label_seconds": label_seconds,
    }


def _imitate(
    out, dataset, validation, config, settings, seed, run, labelling_seconds, phase=0, best_gap=math.inf
) -> dict:
    """The imitation loop: gradient steps, validations, checkpoints (the module docstring). Phase 0
    imitates the expert's plans; phase r >= 1 is DAgger round r, from the best network so far;
    phase "refit" a fresh network on every label."""
    validation_models, validation_g = validation
    resume, interrupt, say, init = run
    dagger = isinstance(phase, int) and phase > 0  # a DAgger round
    torch.manual_seed(seed + (phase if dagger else 0))
    network = GeneralNetwork(config.network())
    if init is not None:
        network.load_state_dict(load_general(init)[0].state_dict())
    average = copy.deepcopy(network)  # with `ema`, their moving average is what is validated and kept
    rate = config.dagger_learning_rate if dagger and config.dagger_learning_rate else config.learning_rate
    optimizer = torch.optim.Adam(network.parameters(), lr=rate)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda step: 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(step, config.steps) / config.steps)),
    )
    generator = torch.Generator().manual_seed(seed)
    steps, train_seconds = 0, 0.0
    resume_path = out / {0: "resume.pt", "refit": "resume-refit.pt"}.get(phase, f"resume-dagger-{phase}.pt")
    resume = resume and (phase == 0 or resume_path.exists())  # a DAgger round not begun starts afresh
    if resume:
        if not resume_path.exists():
            raise CheckpointError(f"nothing to resume in {out}: no resume.pt")
        state = load_tensors(resume_path)
        network.load_state_dict(state["network"])
        average.load_state_dict(state.get("average", state["network"]))
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        generator.set_state(state["generator"])
        steps, train_seconds, best_gap = (
            int(state["steps"]),
            float(state["train_seconds"]),
            float(state["best_gap"]),
        )
    kept = average if config.ema else network
    tensors = (
        dataset.nodes,
        dataset.uav,
        dataset.moves,
        dataset.pairs,
        dataset.valid,
        dataset.mask,
        dataset.target,
    )

    def metadata(gap: float) -> dict:
        return {
            "generator": settings.to_json(),
            "training": config.to_json(),
            "expert": (
                {"method": "solve_auto", "seconds": config.expert_seconds}
                if config.expert_seconds > 0
                else {
                    "method": "fallback + best tour + local search",
                    "local_states": EXPERT_LOCAL_STATES,
                    "dagger_local_states": DAGGER_LOCAL_STATES,
                }
            )
            | {"plans": dataset.experts},
            "dagger_round": phase,  # or "refit"
            "train_seeds": [TRAIN_SEED_BASE, TRAIN_SEED_BASE + config.scenarios],
            "validation_seeds": [VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + len(validation_models)],
            "training_states": len(dataset),
            "label_seconds": labelling_seconds,
            "training_steps": steps,
            "train_seconds": train_seconds,
            "validation_gap": gap,
            "seed": seed,
        }

    def save_resume() -> None:
        state = {
            "network": network.state_dict(),
            "average": average.state_dict(),
            "optimizer": optimizer.state_dict(),
            "schedule": schedule.state_dict(),
            "generator": generator.get_state(),
            "steps": steps,
            "train_seconds": train_seconds,
            "best_gap": best_gap,
        }
        _replace_atomically(resume_path, lambda p: torch.save(state, p))
        _replace_atomically(
            resume_path.with_suffix(".json"),
            lambda p: p.write_text(json.dumps(metadata(best_gap), indent=2) + "\n"),
        )

    metrics_path = out / "metrics.csv"
    new_metrics = not metrics_path.exists()
    loss_sum = accuracy_sum = 0.0
    count = 0
    network.train()
    with open(metrics_path, "a", newline="") as metrics_file:
        metrics = csv.writer(metrics_file)
        if new_metrics:
            metrics.writerow(METRICS_FIELDS)
        t0 = time.perf_counter() - train_seconds
        while steps < config.steps and not interrupt.is_set():
            index = torch.randint(0, len(dataset), (config.batch_size,), generator=generator)
            loss, accuracy = imitation_loss(network, tuple(t[index] for t in tensors))
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(network.parameters(), 1.0)
            optimizer.step()
            if config.ema:
                with torch.no_grad():
                    for mean, weight in zip(average.parameters(), network.parameters()):
                        mean.mul_(config.ema).add_(weight, alpha=1 - config.ema)
            schedule.step()
            steps += 1
            loss_sum, accuracy_sum, count = loss_sum + loss.item(), accuracy_sum + accuracy.item(), count + 1
            if steps % config.validation_interval == 0 or steps == config.steps:
                train_seconds = time.perf_counter() - t0
                gap = validation_gap(kept, validation_models, validation_g)
                if gap < best_gap:
                    best_gap = gap
                    save_general(out / "general.pt", kept, metadata(gap))
                metrics.writerow(
                    [
                        steps,
                        f"{steps * config.batch_size / len(dataset):.2f}",
                        f"{train_seconds:.1f}",
                        f"{loss_sum / count:.4f}",
                        f"{accuracy_sum / count:.4f}",
                        f"{gap:.4f}",
                        f"{best_gap:.4f}",
                        phase,
                    ]
                )
                metrics_file.flush()
                say(
                    f"{f'DAgger {phase}: ' if dagger else ''}{'refit: ' if phase == 'refit' else ''}"
                    f"step {steps}/{config.steps}: "
                    f"loss {loss_sum / count:.3f}, "
                    f"accuracy {accuracy_sum / count:.3f}, "
                    f"validation gap {100 * gap:.1f}% (best {100 * best_gap:.1f}%), {train_seconds:.0f} s",
                    flush=True,
                )
                loss_sum = accuracy_sum = 0.0
                count = 0
            if steps % config.checkpoint_interval == 0:
                train_seconds = time.perf_counter() - t0
                save_resume()
        train_seconds = time.perf_counter() - t0
        save_resume()
    return {
        "checkpoint": str(out / "general.pt"),
        "steps": steps,
        "train_seconds": train_seconds,
        "best_gap": best_gap,
        "interrupted": interrupt.is_set(),
    }


def cmd_train_general(args) -> int:
    """`planner train --general`: run `train_general` and say where the model is; 130 after Ctrl-C."""
    if args.scenario is not None:
        raise CheckpointError(
            f"planner train --general trains on generated scenarios, not on {args.scenario!r}: "
            "drop SCENARIO (or drop --general to train on it)"
        )
    if args.scenarios is not None and args.scenarios < 1:
        raise CheckpointError("--scenarios must be at least 1")
    config = GeneralTrainConfig()
    if args.scenarios is not None:
        config = replace(config, scenarios=args.scenarios)
    if args.steps is not None:
        config = replace(config, steps=args.steps)
    if args.dagger_rounds is not None:
        if args.dagger_rounds < 0:
            raise CheckpointError("--dagger-rounds must be 0 or more")
        config = replace(config, dagger_rounds=args.dagger_rounds)
    if args.dagger_scenarios is not None:
        if args.dagger_scenarios < 0:
            raise CheckpointError("--dagger-scenarios must be 0 (all) or more")
        config = replace(config, dagger_scenarios=args.dagger_scenarios)
    if args.dagger_learning_rate is not None:
        if args.dagger_learning_rate <= 0:
            raise CheckpointError("--dagger-learning-rate must be above 0")
        config = replace(config, dagger_learning_rate=args.dagger_learning_rate)
    for name in ("width", "heads", "layers", "batch_size", "learning_rate"):
        value = getattr(args, name)
        if value is not None:
            if value <= 0:
                raise CheckpointError(f"--{name.replace('_', '-')} must be above 0")
            config = replace(config, **{name: value})
    if args.expert_seconds is not None:
        if not 0 <= args.expert_seconds <= 3600:
            raise CheckpointError("--expert-seconds must be 0 (the fixed-budget expert) up to 3600")
        config = replace(config, expert_seconds=args.expert_seconds)
    if args.ema is not None:
        if not 0 <= args.ema < 1:
            raise CheckpointError("--ema must be 0 (off) or a decay in (0, 1), such as 0.999")
        config = replace(config, ema=args.ema)
    if config.width % config.heads:
        raise CheckpointError(f"--width {config.width} must be a multiple of --heads {config.heads}")
    if args.refit and args.dagger_rounds:
        raise CheckpointError(
            "--refit trains on the labels in --out and labels nothing: drop --dagger-rounds"
        )
    if args.refit and (args.out is None or not (Path(args.out) / "labels.jsonl").exists()):
        raise CheckpointError("--refit needs --out DIR, a run folder with the expert's labels.jsonl")
    out = args.out
    if args.resume and out is None:
        runs = sorted(GENERAL_RUNS_DIR.glob(f"general__{args.seed}__*"))
        if not runs:
            raise CheckpointError(
                f"nothing to resume: no run folder {GENERAL_RUNS_DIR}/general__{args.seed}__*"
            )
        out = runs[-1]
    resume_name = "resume-refit" if args.refit else "resume"
    if args.resume:
        saved = Path(out) / f"{resume_name}.json"
        if saved.exists():  # the run goes on with the settings it was started with
            training = json.loads(saved.read_text())["training"]
            given = {  # what the command line changes
                "steps": args.steps,
                "dagger_rounds": args.dagger_rounds,
                "dagger_scenarios": args.dagger_scenarios,
                "dagger_learning_rate": args.dagger_learning_rate,
                "expert_seconds": args.expert_seconds,
            }
            config = GeneralTrainConfig(**{**training, **{k: v for k, v in given.items() if v is not None}})
    summary = train_general(
        out,
        config,
        seed=args.seed,
        resume=args.resume and (Path(out) / f"{resume_name}.pt").exists(),
        refit=args.refit,
    )
    if summary.get("interrupted"):
        print(
            f"interrupted: resume with `planner train --general --seed {args.seed} "
            f"--out {summary['out_dir']} --resume{' --refit' if args.refit else ''}`"
        )
        return 130
    print(
        f"{summary['out_dir']}: general model after {summary['steps']} gradient steps "
        f"({summary['train_seconds']:.0f} s training, {summary['label_seconds']:.0f} s labelling): "
        f"validation gap to the expert {100 * summary['best_gap']:.1f}%"
    )
    print(
        f"policy: {summary['checkpoint']} (`planner eval SCENARIO --policy general:{summary['checkpoint']}`)"
    )
    if args.ship:
        from planner.learning.general import SHIPPED_GENERAL

        network, metadata = load_general(summary["checkpoint"])
        metadata.pop("path", None)
        for key in ("format", "encoding_version", "network"):
            metadata.pop(key, None)
        print(f"shipped: {save_general(SHIPPED_GENERAL, network, metadata)}")
    return 0
