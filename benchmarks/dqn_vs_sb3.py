"""Benchmark: our DQN against Stable-Baselines3's on CartPole-v1, side by side.

    pip install -e ".[benchmark]"         # stable-baselines3 (keeps the pinned torch)
    python benchmarks/dqn_vs_sb3.py [--seeds 0 1 2]

For each seed both implementations train once, in this process, one after the other (their
order alternates between seeds so that neither always meets the machine warmer), on one torch
thread: ours with ``DEFAULTS["CartPole-v1"]`` of ``rlcourse.algos.dqn`` (its greedy
evaluations every 5,000 steps, which pick the network it returns, count in its time), SB3 with
RL Zoo's tuned CartPole hyperparameters (hyperparams/dqn.yml: lr 2.3e-3, batch 64, buffer 1e5,
learning_starts 1000, gamma 0.99, target_update_interval 10, train_freq 256, gradient_steps
128, exploration 0.16 to 0.04, net_arch [256, 256], 5e4 steps).

Two measures: the seconds of the whole training run, after which the agent each returns is
judged by the same greedy test (100 episodes of ``rlcourse.evaluation.evaluate``, seed 12345,
solved at a mean of 475); and the training seconds until a network first passes that test,
tested every 5,000 steps with the clock stopped (``benchmarks/time_to_solve.py``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from time_to_solve import Stopwatch, sb3_test_callback

from rlcourse.algos.dqn import (
    DEFAULTS,
    DQNConfig,
    act_fn_from_checkpoint,
    dqn_update,
    q_network_act_fn,
    train,
)
from rlcourse.evaluation import evaluate
from rlcourse.training import Callbacks

THRESHOLD = 475.0
EVAL_EPISODES, EVAL_SEED = 100, 12345
ZOO_CARTPOLE = {"learning_rate": 2.3e-3, "batch_size": 64, "buffer_size": 100_000,
                "learning_starts": 1_000, "gamma": 0.99, "target_update_interval": 10,
                "train_freq": 256, "gradient_steps": 128, "exploration_fraction": 0.16,
                "exploration_final_eps": 0.04, "policy_kwargs": {"net_arch": [256, 256]}}
ZOO_STEPS = 50_000


TEST_EVERY = 5_000


def ours(seed: int) -> dict[str, float]:
    """Train rlcourse's DQN with its tuned defaults; time it and test the greedy agents."""
    config = DQNConfig(**{**DEFAULTS["CartPole-v1"], "seed": seed})
    watch = Stopwatch("CartPole-v1", THRESHOLD, TEST_EVERY, EVAL_EPISODES, EVAL_SEED)
    networks = []

    def update(replay, q_net, target_net, optimizer, config):  # to reach the online network
        if not networks:
            networks.append(q_net)
        return dqn_update(replay, q_net, target_net, optimizer, config)

    def test(steps: int, log: object) -> bool:
        if networks:
            watch.maybe_test(steps, q_network_act_fn(networks[0]))
        return False  # the whole run is timed too

    start = time.perf_counter()
    result = train(config, progress=False, callbacks=Callbacks(on_episodes=test), update_fn=update)
    end = result.evaluations[-1]["steps"] if result.evaluations else config.total_steps
    watch.finish(end, q_network_act_fn(result.q_net))
    seconds = time.perf_counter() - start - watch.paused
    act = act_fn_from_checkpoint(result.checkpoint(), "CartPole-v1")
    evaluation = evaluate(act, "CartPole-v1", episodes=EVAL_EPISODES, seed=EVAL_SEED)
    return {"seconds": seconds, "steps": config.total_steps, "eval_mean": evaluation.mean,
            **_to_solve(watch, config.total_steps)}


def sb3(seed: int) -> dict[str, float]:
    """Train Stable-Baselines3's DQN with RL Zoo's CartPole hyperparameters, same judging."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    watch = Stopwatch("CartPole-v1", THRESHOLD, TEST_EVERY, EVAL_EPISODES, EVAL_SEED)

    start = time.perf_counter()
    model = DQN("MlpPolicy", gym.make("CartPole-v1"), seed=seed, device="cpu", verbose=0,
                **ZOO_CARTPOLE)
    model.learn(total_timesteps=ZOO_STEPS, callback=sb3_test_callback(watch, stop=False))
    seconds = time.perf_counter() - start - watch.paused

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    evaluation = evaluate(act, "CartPole-v1", episodes=EVAL_EPISODES, seed=EVAL_SEED)
    return {"seconds": seconds, "steps": ZOO_STEPS, "eval_mean": evaluation.mean,
            **_to_solve(watch, ZOO_STEPS)}


def _to_solve(watch: Stopwatch, budget: int) -> dict[str, float]:
    race = watch.result(budget)
    return {"solve_seconds": race["seconds"], "solve_steps": race["steps"],
            "solved_early": race["solved"]}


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
                  f"greedy mean over {EVAL_EPISODES} episodes {measured['eval_mean']:.1f}; "
                  f"first passed the test after {measured['solve_seconds']:.1f} s, "
                  f"{measured['solve_steps']} steps", flush=True)

    def median(name: str, key: str) -> float:
        values = [r[key] for r in rows[name] if not np.isnan(r[key])]
        return statistics.median(values) if values else float("nan")

    def solved(name: str) -> str:
        return f"{sum(r['eval_mean'] >= THRESHOLD for r in rows[name])}/{len(rows[name])}"

    print()
    print(f"DQN on CartPole-v1, {len(args.seeds)} seeds ({', '.join(map(str, args.seeds))}), "
          f"medians; torch threads = 1; greedy evaluation over {EVAL_EPISODES} episodes")
    print("| implementation | training wall-clock s | env steps | greedy eval mean | "
          "seeds solved (>= 475) | s until a network passes | steps until then |")
    print("|---|---|---|---|---|---|---|")
    for name, label in (("ours", "rlcourse dqn (tuned DEFAULTS)"),
                        ("sb3", "Stable-Baselines3 DQN (RL Zoo)")):
        print(f"| {label} | {median(name, 'seconds'):.1f} | {median(name, 'steps'):.0f} | "
              f"{median(name, 'eval_mean'):.1f} | {solved(name)} | "
              f"{median(name, 'solve_seconds'):.1f} | {median(name, 'solve_steps'):,.0f} |")
    pairs = list(zip(rows["ours"], rows["sb3"], strict=True))
    whole = [o["seconds"] / s["seconds"] for o, s in pairs]
    print(f"\nwhole-run time ratio ours / SB3 (median over seeds): {statistics.median(whole):.2f}")
    early = [o["solve_seconds"] / s["solve_seconds"] for o, s in pairs
             if o["solved_early"] and s["solved_early"]]
    if early:
        print(f"time-to-solve ratio ours / SB3 (median over seeds both solved): "
              f"{statistics.median(early):.2f}")


if __name__ == "__main__":
    main()
