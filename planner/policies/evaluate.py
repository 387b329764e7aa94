"""Evaluating a policy in the twin: the sum-AoI G over episodes (`planner eval`)."""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass

from planner.policies.base import Policy, run_episode
from twin.model import Model

# The paper averages its random policy over 1000 episodes; deterministic policies need one.
DEFAULT_EPISODES = {"random": 1000}


@dataclass(frozen=True)
class EvalResult:
    policy: str
    sum_aoi_mean: float
    sum_aoi_std: float
    episodes: int
    sum_aoi_min: float
    sum_aoi_max: float

    def to_json(self) -> dict:
        return asdict(self)


def evaluate(model: Model, policy: Policy, episodes: int, seed: int = 0, progress=None) -> EvalResult:
    """G of `policy` over `episodes` episodes, episode k seeded with `seed + k`."""
    values = []
    for k in range(episodes):
        value, _ = run_episode(model, policy, seed=seed + k)
        values.append(value)
        if progress is not None:
            progress(k + 1, episodes)
    return EvalResult(
        policy=policy.name,
        sum_aoi_mean=statistics.fmean(values),
        sum_aoi_std=statistics.pstdev(values) if len(values) > 1 else 0.0,
        episodes=episodes,
        sum_aoi_min=min(values),
        sum_aoi_max=max(values),
    )
