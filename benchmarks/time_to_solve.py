"""Time to solve: training seconds until a network passes a 100-episode greedy test.

Shared by the benchmarks that race an rlcourse trainer against Stable-Baselines3: every
``every`` environment steps the current network plays ``episodes`` test episodes (seeded
``seed + i``) with the clock stopped; the first that averages at least ``threshold`` ends the
race.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rlcourse.evaluation import evaluate
from rlcourse.training import Callbacks


class Stopwatch:
    """Training time with the tests taken out, and the first passing test's step."""

    def __init__(self, env_id: str, threshold: float, every: int, episodes: int = 100,
                 seed: int = 12345) -> None:
        self.env_id, self.threshold, self.every = env_id, threshold, every
        self.episodes, self.seed = episodes, seed
        self.start = time.perf_counter()
        self.paused = 0.0
        self.next_test = every
        self.solved_at: tuple[float, int] | None = None

    def maybe_test(self, steps: int, act: Callable[[np.ndarray], np.ndarray]) -> bool:
        """Every ``every`` steps, test (clock stopped); True once a test has passed."""
        if self.solved_at is not None:
            return True
        if steps < self.next_test:
            return False
        self.next_test += self.every
        elapsed = time.perf_counter() - self.start - self.paused
        test_start = time.perf_counter()
        score = evaluate(act, self.env_id, episodes=self.episodes, seed=self.seed)
        self.paused += time.perf_counter() - test_start
        if score.mean >= self.threshold:
            self.solved_at = (elapsed, steps)
        return self.solved_at is not None

    def finish(self, steps: int, act: Callable[[np.ndarray], np.ndarray]) -> None:
        """Test the network a run returned, if no test during the run passed: a trainer may
        stop on its own (at its best score, say) before the next test was due."""
        if self.solved_at is None:
            self.next_test = steps
            self.maybe_test(steps, act)

    def result(self, budget: int) -> dict[str, float]:
        """``{seconds, steps, solved, budget}`` of the race."""
        if self.solved_at is None:
            return {"seconds": float("nan"), "steps": float("nan"), "solved": False,
                    "budget": budget}
        seconds, steps = self.solved_at
        return {"seconds": seconds, "steps": steps, "solved": True, "budget": budget}


def sb3_test_callback(watch: Stopwatch, stop: bool = True):
    """A Stable-Baselines3 callback that puts the model being trained to ``watch``'s test after
    every step (the test itself runs only every ``watch.every`` steps); with ``stop``, training
    ends at the first passing test."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Test(BaseCallback):
        def _on_step(self) -> bool:
            passed = watch.maybe_test(
                self.num_timesteps, lambda obs: self.model.predict(obs, deterministic=True)[0])
            return not (stop and passed)

    return Test()


def race_actor_critic(config, train: Callable, update: Callable, env_id: str,
                      watch: Stopwatch) -> dict[str, float]:
    """Train one of rlcourse's actor-critics (A2C's or PPO's ``train``, with its ``update``)
    and test the network being trained with ``watch`` whenever episodes finish."""
    import gymnasium as gym

    from rlcourse.evaluation import policy_act_fn

    env = gym.make(env_id)
    models = []

    def first_model_update(model, optimizer, rollout, config):  # to reach the model trained
        if not models:
            models.append(model)
        return update(model, optimizer, rollout, config)

    def test(steps: int, log: object) -> bool:
        act = policy_act_fn(models[0], env.observation_space, env.action_space, True)
        return watch.maybe_test(steps, act)

    result = train(config, progress=False, callbacks=Callbacks(on_episodes=test),
                   update_fn=first_model_update)
    end = result.evaluations[-1]["steps"] if result.evaluations else config.total_steps
    watch.finish(end, policy_act_fn(result.model, env.observation_space, env.action_space,
                                    True))
    return watch.result(config.total_steps)


# --- whole-process races: each run in a fresh Python process -----------------------------------

LAUNCH_ENV = "RLCOURSE_BENCHMARK_LAUNCH"


def race_main(doc: str, runners: dict, env_id: str, threshold: float, every: int,
              episodes: int, seed: int, title: str) -> None:
    """The command line of a whole-process race between ``runners["ours"]`` and
    ``runners["sb3"]`` (each ``run(seed, watch) -> watch.result(...)``).

    Without ``--child`` it launches one fresh process per implementation and seed (alternating
    which goes first), whose clock starts at launch, so imports count; prints the table and the
    median ratio of the per-seed times.
    """
    import argparse
    import json
    import os
    import statistics
    import subprocess
    import sys

    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--child", choices=sorted(runners), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        import torch

        torch.set_num_threads(1)
        watch = Stopwatch(env_id, threshold, every, episodes, seed)
        watch.start = time.perf_counter() - (time.time() - float(os.environ[LAUNCH_ENV]))
        print(json.dumps(runners[args.child](args.seeds[0], watch)))
        return

    script = os.path.abspath(sys.argv[0])
    rows: dict[str, list[dict[str, float]]] = {"ours": [], "sb3": []}
    for i, run_seed in enumerate(args.seeds):
        order = ["ours", "sb3"] if i % 2 == 0 else ["sb3", "ours"]
        for name in order:
            env = {**os.environ, LAUNCH_ENV: repr(time.time()), "OMP_NUM_THREADS": "1"}
            done = subprocess.run([sys.executable, script, "--child", name, "--seeds",
                                   str(run_seed)], env=env, capture_output=True, text=True,
                                  check=True)
            measured = json.loads(done.stdout.strip().splitlines()[-1])
            rows[name].append(measured)
            print(f"seed {run_seed} {name}: solved={measured['solved']} after "
                  f"{measured['seconds']:.1f} s, {measured['steps']} steps", flush=True)

    def median(name: str, key: str) -> float:
        values = [r[key] for r in rows[name] if r["solved"]]
        return statistics.median(values) if values else float("nan")

    print()
    print(f"{title}, seeds {', '.join(map(str, args.seeds))}: whole-process seconds and env "
          f"steps until a network scores >= {threshold:g} greedily over {episodes} episodes "
          f"(medians over the seeds that got there; tests every {every:,} steps, clock "
          "stopped)")
    print("| implementation | seconds | env steps | seeds solved |")
    print("|---|---:|---:|---:|")
    for name, label in (("ours", "rlcourse (tuned DEFAULTS)"), ("sb3", "Stable-Baselines3 "
                                                                   "(RL Zoo)")):
        solved = sum(r["solved"] for r in rows[name])
        print(f"| {label} | {median(name, 'seconds'):.1f} | {median(name, 'steps'):,.0f} | "
              f"{solved}/{len(rows[name])} |")
    ratios = [o["seconds"] / s["seconds"] for o, s in zip(rows["ours"], rows["sb3"], strict=True)
              if o["solved"] and s["solved"]]
    if ratios:
        print(f"\ntime ratio ours / SB3 (median over seeds both solved): "
              f"{statistics.median(ratios):.2f}")
