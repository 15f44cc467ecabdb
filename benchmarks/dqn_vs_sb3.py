"""Benchmark: our DQN against Stable-Baselines3's on CartPole-v1, side by side.

    pip install -e ".[benchmark]"         # stable-baselines3 (keeps the pinned torch)
    python benchmarks/dqn_vs_sb3.py [--seeds 0 1 2]

For each seed both implementations train once, in this process, one after the other (their
order alternates between seeds so that neither always meets the machine warmer): ours with
``DEFAULTS["CartPole-v1"]`` of ``rlcourse.algos.dqn`` (whose greedy evaluations every
5,000 steps, which pick the network it returns, count in its time), SB3 with RL Zoo's tuned CartPole
hyperparameters (hyperparams/dqn.yml: lr 2.3e-3, batch 64, buffer 1e5, learning_starts 1000,
gamma 0.99, target_update_interval 10, train_freq 256, gradient_steps 128, exploration 0.16 to
0.04, net_arch [256, 256], 5e4 steps). Each trained agent is then judged by the same greedy
evaluation: 100 episodes of ``rlcourse.evaluation.evaluate`` (seed 12345), solved at a mean of
475. We report the wall-clock seconds of the whole training run, its environment steps and
the evaluation, and print a table of medians. Both run on one torch thread.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from rlcourse.algos.dqn import DEFAULTS, DQNConfig, act_fn_from_checkpoint, train
from rlcourse.evaluation import evaluate

THRESHOLD = 475.0
EVAL_EPISODES, EVAL_SEED = 100, 12345
ZOO_CARTPOLE = {"learning_rate": 2.3e-3, "batch_size": 64, "buffer_size": 100_000,
                "learning_starts": 1_000, "gamma": 0.99, "target_update_interval": 10,
                "train_freq": 256, "gradient_steps": 128, "exploration_fraction": 0.16,
                "exploration_final_eps": 0.04, "policy_kwargs": {"net_arch": [256, 256]}}
ZOO_STEPS = 50_000


def ours(seed: int) -> dict[str, float]:
    """Train rlcourse's DQN with its tuned defaults; time it and evaluate the greedy agent."""
    config = DQNConfig(**{**DEFAULTS["CartPole-v1"], "seed": seed})
    start = time.perf_counter()
    result = train(config, progress=False)
    seconds = time.perf_counter() - start
    act = act_fn_from_checkpoint(result.checkpoint(), "CartPole-v1")
    evaluation = evaluate(act, "CartPole-v1", episodes=EVAL_EPISODES, seed=EVAL_SEED)
    return {"seconds": seconds, "steps": config.total_steps, "eval_mean": evaluation.mean}


def sb3(seed: int) -> dict[str, float]:
    """Train Stable-Baselines3's DQN with RL Zoo's CartPole hyperparameters, same judging."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    start = time.perf_counter()
    model = DQN("MlpPolicy", gym.make("CartPole-v1"), seed=seed, device="cpu", verbose=0,
                **ZOO_CARTPOLE)
    model.learn(total_timesteps=ZOO_STEPS)
    seconds = time.perf_counter() - start

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    evaluation = evaluate(act, "CartPole-v1", episodes=EVAL_EPISODES, seed=EVAL_SEED)
    return {"seconds": seconds, "steps": ZOO_STEPS, "eval_mean": evaluation.mean}


def main() -> None:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    torch.set_num_threads(1)  # small networks: one thread each is fastest and the fairest

    rows: dict[str, list[dict[str, float]]] = {"ours": [], "sb3": []}
    for i, seed in enumerate(args.seeds):
        order = [("ours", ours), ("sb3", sb3)]
        for name, run in order if i % 2 == 0 else order[::-1]:
            measured = run(seed)
            rows[name].append(measured)
            print(f"seed {seed} {name}: {measured['seconds']:.1f} s, {measured['steps']} steps, "
                  f"greedy mean over {EVAL_EPISODES} episodes {measured['eval_mean']:.1f}",
                  flush=True)

    def median(name: str, key: str) -> float:
        return statistics.median(r[key] for r in rows[name])

    def solved(name: str) -> str:
        return f"{sum(r['eval_mean'] >= THRESHOLD for r in rows[name])}/{len(rows[name])}"

    print()
    print(f"DQN on CartPole-v1, {len(args.seeds)} seeds ({', '.join(map(str, args.seeds))}), "
          f"medians; torch threads = 1; greedy evaluation over {EVAL_EPISODES} episodes")
    print("| implementation | training wall-clock s | env steps | greedy eval mean | "
          "seeds solved (>= 475) |")
    print("|---|---|---|---|---|")
    print(f"| rlcourse dqn (tuned DEFAULTS) | {median('ours', 'seconds'):.1f} | "
          f"{median('ours', 'steps'):.0f} | {median('ours', 'eval_mean'):.1f} | {solved('ours')} |")
    print(f"| Stable-Baselines3 DQN (RL Zoo) | {median('sb3', 'seconds'):.1f} | "
          f"{median('sb3', 'steps'):.0f} | {median('sb3', 'eval_mean'):.1f} | {solved('sb3')} |")
    ratios = [s["seconds"] / o["seconds"] for o, s in zip(rows["ours"], rows["sb3"], strict=True)]
    print(f"\nwall-clock ratio SB3 / ours (median over seeds): {statistics.median(ratios):.2f}x")


if __name__ == "__main__":
    main()
