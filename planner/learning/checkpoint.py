"""DQN checkpoints: weights as a torch state dict, metadata as a JSON side file.

`NAME.pt` holds only tensors (and, for a resumable training state, plain numbers), read back with
`torch.load(..., weights_only=True)`: nothing is ever unpickled. `NAME.json` says what the weights
are for: the scenario and its content hash, the observation encoding version, the hyperparameters,
the steps trained and the greedy G. A checkpoint is refused, with a one-line `CheckpointError`, for
another scenario, another observation encoding, or a file that cannot be read.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from twin.env import OBS_VERSION
from twin.scenario import Scenario

FORMAT = "uav-aoi-planner/dqn-checkpoint"
FORMAT_VERSION = 1
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "models"  # planner/models


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: the message says which file and why."""


def metadata_path(path: Path) -> Path:
    return Path(path).with_suffix(".json")


def _replace_atomically(path: Path, write) -> None:
    """Write through a temporary file, so an interruption never leaves half a checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_checkpoint(path: str | Path, state_dict: dict, metadata: dict) -> Path:
    """Write `path` (.pt, the tensors) and its .json metadata; returns the .pt path."""
    path = Path(path).with_suffix(".pt")
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {"format": FORMAT, "format_version": FORMAT_VERSION, "obs_version": OBS_VERSION, **metadata}
    _replace_atomically(path, lambda p: torch.save(state_dict, p))
    _replace_atomically(metadata_path(path), lambda p: p.write_text(json.dumps(body, indent=2) + "\n"))
    return path


def resolve(path: str | Path) -> Path:
    """The .pt file of a checkpoint given as NAME.pt, NAME.json, NAME, or a training run folder."""
    path = Path(path)
    if path.is_dir():
        path = path / "dqn.pt"
    return path.with_suffix(".pt")


def read_metadata(meta_file: Path, form: str, what: str, kind: str) -> dict:
    """The JSON object of `meta_file` whose "format" is `form`, or a one-line CheckpointError
    (`what`: the metadata's name in the messages, `kind`: the checkpoint's)."""
    try:
        metadata = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{meta_file}: no such {what} metadata file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{meta_file}: not readable {what} metadata ({exc})") from None
    if not isinstance(metadata, dict) or metadata.get("format") != form:
        raise CheckpointError(f"{meta_file}: not a {kind} of this planner")
    return metadata


def load_metadata(path: str | Path) -> dict:
    path = resolve(path)
    meta_file = metadata_path(path)
    metadata = read_metadata(meta_file, FORMAT, "checkpoint", "DQN checkpoint")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{meta_file}: checkpoint format version "
            f"{metadata.get('format_version')}, this planner reads "
            f"{FORMAT_VERSION}"
        )
    if metadata.get("obs_version") != OBS_VERSION:
        raise CheckpointError(
            f"{meta_file}: trained on observation encoding version "
            f"{metadata.get('obs_version')}, this planner uses {OBS_VERSION}; "
            "retrain it"
        )
    metadata["path"] = str(path)
    return metadata


def load_tensors(path: str | Path) -> dict:
    """torch.load with weights_only=True: tensors and plain containers, never pickled objects."""
    path = resolve(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file") from None
    except Exception as exc:  # torch raises many kinds for a truncated or foreign file
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint ({first_line})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a state dict, found {type(state).__name__}")
    return state


def load_checkpoint(path: str | Path) -> tuple[dict, dict]:
    """(state dict, metadata) of a checkpoint, metadata checked first."""
    metadata = load_metadata(path)
    return load_tensors(path), metadata


def check_scenario(metadata: dict, scenario: Scenario, path: str | Path) -> None:
    """Refuse a checkpoint whose scenario content differs from `scenario`."""
    if metadata.get("scenario_hash") == scenario.content_hash():
        return
    trained = metadata.get("scenario", "?")
    if trained == scenario.name:
        raise CheckpointError(
            f"{path}: trained for a scenario named {trained!r} with other "
            "numbers than this one (content hash differs); retrain it"
        )
    raise CheckpointError(
        f"{path}: trained for scenario {trained!r}, not {scenario.name!r}; "
        f"train one with `planner train {scenario.name}`"
    )


def copy_checkpoint(source: str | Path, destination: str | Path) -> Path:
    """Copy a checkpoint's .pt and .json to `destination` (.pt); returns the new .pt path."""
    source = resolve(source)
    load_checkpoint(source)  # refuse to copy what could not be loaded
    destination = Path(destination).with_suffix(".pt")
    destination.parent.mkdir(parents=True, exist_ok=True)
    for src, dst in ((source, destination), (metadata_path(source), metadata_path(destination))):
        _replace_atomically(dst, lambda p, data=src.read_bytes(): p.write_bytes(data))
    return destination


# planner/models/general.pt is the general planner's (`--policy general`), never a scenario's DQN.
GENERAL_MODEL_STEM = "general"


def shipped_path(scenario_name: str) -> Path:
    """planner/models/SCENARIO.pt, or a CheckpointError listing the scenarios that have one."""
    path = SHIPPED_DIR / f"{scenario_name}.pt"
    if path.exists() and scenario_name != GENERAL_MODEL_STEM:
        return path
    shipped = sorted(p.stem for p in SHIPPED_DIR.glob("*.pt") if p.stem != GENERAL_MODEL_STEM)
    raise CheckpointError(
        f"no shipped DQN model for scenario {scenario_name!r} (shipped: "
        f"{', '.join(shipped) or 'none'}); train one with `planner train "
        f"{scenario_name}` and use --policy dqn:PATH"
    )
