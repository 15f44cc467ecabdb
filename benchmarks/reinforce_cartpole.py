"""Benchmark: REINFORCE on CartPole-v1, ours against a per-step implementation.

    python benchmarks/reinforce_cartpole.py [--seeds 0 1 2] [--floor-steps 30000]

For each seed, ours (``rlcourse.algos.reinforce`` with the tuned CartPole defaults) trains
until the rolling mean of 100 training episodes first reaches 475, and we report the
environment steps and wall-clock seconds that took, and the training steps per second of the
whole run. The floor is the lecture's straightforward version: one environment, a forward
pass with autograd at every step, one update per episode with the full discounted return
(Udacity's REINFORCE notebook, rewritten here for Gymnasium); it runs for a fixed number of
steps in the same process, so the ratio of the two speeds is measured on the same machine
state. Prints a table of medians.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch
from torch import nn

from rlcourse.algos.reinforce import DEFAULTS, ReinforceConfig, train
from rlcourse.training import Callbacks

THRESHOLD = 475.0


def ours(seed: int) -> dict[str, float]:
    """Train with the package until the rolling mean of 100 episodes reaches 475."""
    reached: dict[str, float] = {}

    def stop_when_solved(steps: int, log) -> bool:
        if len(log) >= 100 and log.recent_mean(100) >= THRESHOLD:
            reached.update(steps=steps, wall_s=log.wall_s[-1])
            return True
        return False

    config = ReinforceConfig(**{**DEFAULTS["CartPole-v1"], "seed": seed})
    result = train(config, progress=False, callbacks=Callbacks(on_episodes=stop_when_solved))
    steps = result.log.steps[-1]
    return {"steps_to_475": reached.get("steps", float("nan")),
            "seconds_to_475": reached.get("wall_s", float("nan")),
            "steps_per_s": steps / result.wall_s}


class LecturePolicy(nn.Module):
    """The lecture's CartPole policy: 4 -> 16 -> 2 with a softmax."""

    def __init__(self) -> None:
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(4, 16), nn.Linear(16, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.fc2(torch.relu(self.fc1(x))), dim=1)


def per_step_floor(seed: int, total_steps: int, gamma: float = 1.0) -> dict[str, float]:
    """The per-step implementation: steps per second over ``total_steps`` steps."""
    torch.manual_seed(seed)
    env = gym.make("CartPole-v1")
    policy = LecturePolicy()
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-2)
    steps = 0
    start = time.perf_counter()
    state, _ = env.reset(seed=seed)
    while steps < total_steps:
        log_probs, rewards = [], []
        state, _ = env.reset()
        done = False
        while not done:
            probs = policy(torch.from_numpy(state).float().unsqueeze(0))
            dist = torch.distributions.Categorical(probs)
            action = dist.sample()
            log_probs.append(dist.log_prob(action))
            state, reward, terminated, truncated, _ = env.step(action.item())
            rewards.append(reward)
            done = terminated or truncated
        steps += len(rewards)
        episode_return = sum(gamma**i * r for i, r in enumerate(rewards))
        loss = torch.cat([-lp * episode_return for lp in log_probs]).sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    wall = time.perf_counter() - start
    return {"steps_per_s": steps / wall}


def main() -> None:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--floor-steps", type=int, default=30_000)
    args = parser.parse_args()
    torch.set_num_threads(1)  # both implementations on one core: a fair, quieter comparison

    rows = []
    for seed in args.seeds:
        mine = ours(seed)
        floor = per_step_floor(seed, args.floor_steps)
        rows.append((seed, mine, floor))
        print(f"seed {seed}: ours {mine['steps_to_475']:.0f} steps / "
              f"{mine['seconds_to_475']:.1f} s to 475, {mine['steps_per_s']:.0f} steps/s; "
              f"per-step floor {floor['steps_per_s']:.0f} steps/s "
              f"(ratio {mine['steps_per_s'] / floor['steps_per_s']:.1f}x)", flush=True)

    def median(values):
        return statistics.median(values)

    print()
    print(f"REINFORCE on CartPole-v1, {len(rows)} seeds ({', '.join(str(r[0]) for r in rows)}),"
          " medians; torch threads = 1")
    print("| implementation | env steps to rolling-100 mean 475 | seconds to 475 | "
          "training steps/s |")
    print("|---|---|---|---|")
    print(f"| rlcourse (vector env, batched) | {median([r[1]['steps_to_475'] for r in rows]):.0f} "
          f"| {median([r[1]['seconds_to_475'] for r in rows]):.1f} "
          f"| {median([r[1]['steps_per_s'] for r in rows]):.0f} |")
    print(f"| per-step (the lecture's version) | - (timed over {args.floor_steps} steps only) | - "
          f"| {median([r[2]['steps_per_s'] for r in rows]):.0f} |")
    ratios = [r[1]["steps_per_s"] / r[2]["steps_per_s"] for r in rows]
    print(f"\nspeed ratio, same run (median over seeds): {median(ratios):.1f}x")


if __name__ == "__main__":
    main()
