"""Benchmark: how fast DDPG and TD3 run here, per environment, on one torch thread.

    python benchmarks/ddpg_speed.py [--steps 3000] [--repeats 3]

Two rates for each algorithm and environment, with the tuned networks of ``DEFAULTS``:

* gradient updates per second: ``ddpg_update`` in a tight loop on minibatches sampled from a
  filled replay memory (a TD3 update is one critic step on both critics, and every second
  time an actor step and the Polyak averaging of the targets);
* training steps per second: ``train`` after its random warm-up, where each environment step
  also acts with the actor plus noise, stores the transition and makes one update. Measured
  as ``steps / (t(learning_starts + steps) - t(learning_starts))`` from two runs with the same
  seed, evaluations off.

Medians over ``--repeats``. Both rates share the machine with whatever else runs on it: quote
them with the machine's state.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np
import torch

from rlcourse.algos import ddpg, td3
from rlcourse.networks import observation_dim
from rlcourse.replay import ReplayBuffer, Transitions

ENVS = ("Pendulum-v1", "LunarLanderContinuous-v3", "BipedalWalker-v3")


def config_for(algo: str, env_id: str, **overrides) -> ddpg.DDPGConfig:
    """The algorithm's tuned defaults for ``env_id`` (TD3's networks for DDPG where DDPG has
    none), evaluations off."""
    module = td3 if algo == "td3" else ddpg
    config_class = td3.TD3Config if algo == "td3" else ddpg.DDPGConfig
    defaults = module.DEFAULTS.get(env_id) or td3.DEFAULTS[env_id]
    return config_class(**{**defaults, "env_id": env_id, "eval_interval": 0, **overrides})


def updates_per_second(config: ddpg.DDPGConfig, count: int) -> float:
    """``ddpg_update`` calls per second on a memory of random transitions."""
    env = gym.make(config.env_id)
    space = env.action_space
    obs_dim = observation_dim(env.observation_space)
    low, high = space.low.astype(np.float32), space.high.astype(np.float32)
    learner = ddpg.Learner(obs_dim, low, high, config)
    actor_optimizer = torch.optim.Adam(learner.actor.parameters(), lr=config.actor_learning_rate)
    critic_optimizer = torch.optim.Adam(learner.critics.parameters(),
                                        lr=config.critic_learning_rate)
    rng = np.random.default_rng(0)
    size = 10_000
    memory = ReplayBuffer(size, (obs_dim,), np.float32, 0, action_shape=(len(low),),
                          action_dtype=np.float32)
    memory.add(Transitions(rng.standard_normal((size, obs_dim)).astype(np.float32),
                           rng.uniform(low, high, (size, len(low))).astype(np.float32),
                           rng.standard_normal(size).astype(np.float32),
                           rng.standard_normal((size, obs_dim)).astype(np.float32),
                           np.zeros(size, bool), np.zeros(size, bool)))

    def run(n: int) -> None:
        for i in range(n):
            ddpg.ddpg_update(memory.sample(config.batch_size), learner, actor_optimizer,
                             critic_optimizer, config, (i + 1) % config.policy_delay == 0)

    run(50)  # warm-up: first calls allocate
    start = time.perf_counter()
    run(count)
    return count / (time.perf_counter() - start)


def training_steps_per_second(algo: str, config: ddpg.DDPGConfig, steps: int) -> float:
    """Environment steps per second of ``train`` once learning has started."""
    train = td3.train if algo == "td3" else ddpg.train

    def seconds(total: int) -> float:
        start = time.perf_counter()
        train(replace(config, total_steps=total), progress=False)
        return time.perf_counter() - start

    warm = seconds(config.learning_starts)
    return steps / (seconds(config.learning_starts + steps) - warm)


def main() -> None:
    """Measure and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"one torch thread; medians of {args.repeats} runs of {args.steps:,} steps each")
    print("| algorithm | environment | networks (actor / critic) | updates/s | "
          "training env steps/s |")
    print("|---|---|---|---:|---:|")
    for env_id in args.envs:
        for algo in ("ddpg", "td3"):
            config = config_for(algo, env_id)
            update_rates = [updates_per_second(config, args.steps)
                            for _ in range(args.repeats)]
            step_rates = [training_steps_per_second(algo, config, args.steps)
                          for _ in range(args.repeats)]
            print(f"| {algo.upper()} | {env_id} | {config.actor_hidden_sizes} / "
                  f"{config.critic_hidden_sizes} | {statistics.median(update_rates):,.0f} | "
                  f"{statistics.median(step_rates):,.0f} |", flush=True)


if __name__ == "__main__":
    main()
