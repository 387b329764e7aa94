"""Environment steps per second: the scalar env through `gymnasium.make`, and the batched env.

    python benchmarks/bench_env.py [--seconds 3] [--num-envs 4096] [--scenario NAME ...]

Every action is a uniformly random feasible one, drawn from the mask the env returned. For the
batched env the vectorised draw is timed apart: "step only" times `step`, "step + sampling" the
whole loop.
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np

import twin
from twin.batched import BatchedAoIEnv

SCENARIOS = ["paper-4-tau100", "paper-2"]


def sample_feasible(mask: np.ndarray, rng: np.random.Generator, counts: np.ndarray) -> np.ndarray:
    """One uniformly random feasible action per row of a bool mask [B, A]: the k-th True, k uniform."""
    np.cumsum(mask, axis=1, dtype=np.int16, out=counts)
    k = (rng.random(mask.shape[0]) * counts[:, -1]).astype(np.int16)
    return (counts <= k[:, None]).sum(axis=1)


def bench_scalar(scenario: str, seconds: float) -> float:
    """Steps per second of `gymnasium.make("twin/AoI-v0")`, random feasible actions from the mask."""
    env = gymnasium.make(twin.ENV_ID, scenario=scenario)
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(1000):
            feasible = np.flatnonzero(info["action_mask"])
            _, _, terminated, _, info = env.step(feasible[int(rng.random() * feasible.size)])
            if terminated:
                _, info = env.reset()
        steps += 1000
    return steps / (time.perf_counter() - start)


def bench_batched(scenario: str, num_envs: int, seconds: float) -> tuple[float, float]:
    """(step-only, step + sampling) env-steps per second of `BatchedAoIEnv` with autoreset."""
    env = BatchedAoIEnv(scenario, num_envs)
    rng = np.random.default_rng(0)
    counts = np.empty((num_envs, env.num_actions), dtype=np.int16)
    _, mask = env.reset()
    steps, stepping, start = 0, 0.0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        actions = sample_feasible(mask, rng, counts)
        before = time.perf_counter()
        _, _, _, mask = env.step(actions)
        stepping += time.perf_counter() - before
        steps += num_envs
    return steps / stepping, steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time spent on each measurement")
    parser.add_argument("--num-envs", type=int, default=4096, help="episodes of the batched env")
    parser.add_argument("--scenario", nargs="+", default=SCENARIOS, help="scenario presets or YAML")
    args = parser.parse_args(argv)
    print(f"{'scenario':<16} {'env':<36} {'env-steps/s':>14}")
    for scenario in args.scenario:
        scalar = bench_scalar(scenario, args.seconds)
        print(f"{scenario:<16} {'scalar, gymnasium.make':<36} {scalar:>14,.0f}", flush=True)
        step_only, with_sampling = bench_batched(scenario, args.num_envs, args.seconds)
        label = f"batched x{args.num_envs}"
        print(f"{scenario:<16} {label + ', step only':<36} {step_only:>14,.0f}")
        print(f"{scenario:<16} {label + ', step + sampling':<36} {with_sampling:>14,.0f}", flush=True)


if __name__ == "__main__":
    main()
