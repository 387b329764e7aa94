"""The learner's gradient step as it was before it was made cheaper (main at 3e77f14), kept small.

`Learner.update` must equal it on the same batches (tests/test_dqn.py), and
`benchmarks/bench_learners.py --mode grad-step` times it as the old path: a replay memory of one
tensor per field (seven gathers per batch), the Double-DQN target in separate calls, zero_grad
and backward, `clip_grad_norm_`, Adam, and one `lerp_` per parameter for the target network.
"""

from __future__ import annotations

import torch
from torch import nn

from planner.learning.dqn import Learner, ReplayMemory


class FieldReplay:
    """The old replay memory's sampling: one tensor per field, indexed one by one."""

    def __init__(self, memory: ReplayMemory):
        state = memory.state_dict()
        device = memory.rows.device
        self.fields = [state[name].to(device) for name in ReplayMemory._FIELDS]
        self.size = memory.size

    def sample(self, batch_size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        index = torch.randint(0, self.size, (batch_size,), generator=generator, device=self.fields[0].device)
        return tuple(field[index] for field in self.fields)


def reference_update(learner: Learner, replay: FieldReplay) -> torch.Tensor:
    """One gradient step of `learner` on a batch of `replay`, the old way; returns the loss."""
    c = learner.config
    obs, actions, costs, next_obs, next_mask, dones, discounts = replay.sample(
        c.batch_size, learner.generator
    )
    with torch.no_grad():
        next_q = learner.target(next_obs)
        chooser = learner.online(next_obs) if c.double_dqn else next_q
        feasible = next_mask | dones.bool()[:, None]
        next_action = chooser.masked_fill(~feasible, torch.inf).argmin(dim=1)
        target_min = next_q.gather(1, next_action[:, None]).squeeze(1)
        td = costs + discounts * target_min * (1 - dones)
    q = learner.online(obs).gather(1, actions[:, None]).squeeze(1)
    loss = nn.functional.smooth_l1_loss(q, td) if c.huber else nn.functional.mse_loss(q, td)
    learner.optimizer.zero_grad()
    loss.backward()
    if c.max_grad_norm > 0:
        nn.utils.clip_grad_norm_(learner.online.parameters(), c.max_grad_norm)
    learner.optimizer.step()
    learner.gradient_steps += 1
    if learner.gradient_steps % c.target_update_interval == 0:
        with torch.no_grad():
            for target, online in zip(learner.target.parameters(), learner.online.parameters()):
                target.lerp_(online, c.target_tau)
    return loss.detach()


def fill_at_random(memory: ReplayMemory, count: int, seed: int = 0) -> None:
    """`count` random transitions: observations in [0, 5), about half the actions feasible, one
    in ten terminal, discounts of 1, 0.5 or 0.25 (as n-step sums of up to three slots)."""
    g = torch.Generator().manual_seed(seed)
    obs_size, num_actions = memory.obs_size, memory.num_actions
    mask = torch.rand(count, num_actions, generator=g) < 0.5
    mask[:, 0] = True
    memory.add(
        torch.rand(count, obs_size, generator=g) * 5,
        torch.randint(0, num_actions, (count,), generator=g),
        torch.rand(count, generator=g),
        torch.rand(count, obs_size, generator=g) * 5,
        mask,
        (torch.rand(count, generator=g) < 0.1).float(),
        0.5 ** torch.randint(0, 3, (count,), generator=g).float(),
    )
