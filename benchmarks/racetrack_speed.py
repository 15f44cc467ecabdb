"""Steps per second of the racetrack environments, before and after the fast occupancy grid.

Rows: highway-env's stock ``racetrack-v0`` (12 x 12 grid); the racetrack of "Implementation of
Deep Reinforcement Learning Algorithms on Racetrack Environment" (``rlcourse/LapRacetrack-v0``)
with highway-env's own occupancy grid (18 x 18) and road network (``fast=False``: the paper's
environment as it runs on highway-env) and with the course's fast grid and closest-lane search
(identical results), for 0, 3 and 8 other cars; and the fast version as a vector of 2 copies,
synchronous and in 2 subprocesses (total steps per second over both). Each figure is the median
of ``--repeats`` runs of ``--steps`` steps with random steering (resetting at episode ends); the
slow and fast versions' runs alternate, and the speed-up is the median of their paired ratios, so
that other work on the machine affects both alike.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/racetrack_speed.py [--steps 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import rlcourse  # noqa: F401  (registers rlcourse/LapRacetrack-v0, headless rendering)
from rlcourse.envs.vector import make_vector_env


class Timer:
    """Times runs of ``steps`` random-steering steps of one environment (resetting at ends)."""

    def __init__(self, env: gym.Env, steps: int, seed: int = 0) -> None:
        self.env, self.steps = env, steps
        self.rng = np.random.default_rng(seed)
        env.reset(seed=seed)

    def run(self) -> float:
        env, start = self.env, time.perf_counter()
        for _ in range(self.steps):
            action = self.rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return self.steps / (time.perf_counter() - start)


def interleaved(timers: list[Timer], repeats: int) -> list[list[float]]:
    """Steps per second of each timer, ``repeats`` times, alternating between them so that they
    share whatever else the machine is doing."""
    rates = [[] for _ in timers]
    for _ in range(repeats):
        for timer, rate in zip(timers, rates, strict=True):
            rate.append(timer.run())
    for timer in timers:
        timer.env.close()
    return rates


def vector_steps_per_second(num_envs: int, steps: int, repeats: int, other_vehicles: int,
                            vectorization: str, seed: int = 0) -> float:
    envs = make_vector_env("rlcourse/LapRacetrack-v0", num_envs,
                           env_kwargs={"other_vehicles": other_vehicles},
                           vectorization=vectorization)
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps // num_envs):
            envs.step(rng.uniform(-1, 1, size=(num_envs, 1)).astype(np.float32))
        rates.append((steps // num_envs) * num_envs / (time.perf_counter() - start))
    envs.close()
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="steps per timed run")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per row (median)")
    parser.add_argument("--other-vehicles", type=int, nargs="+", default=[0, 3, 8])
    args = parser.parse_args()
    median = statistics.median

    import highway_env  # noqa: F401  (registers racetrack-v0)

    print(f"{'environment':56s} {'steps/s':>9s} {'speed-up':>9s}")
    stock = interleaved([Timer(gym.make("racetrack-v0"), args.steps)], args.repeats)[0]
    print(f"{'racetrack-v0 (stock, 12x12 grid)':56s} {median(stock):9.1f}")
    for n in args.other_vehicles:
        slow, fast = interleaved(
            [Timer(gym.make("rlcourse/LapRacetrack-v0", other_vehicles=n, fast=False),
                   args.steps),
             Timer(gym.make("rlcourse/LapRacetrack-v0", other_vehicles=n), args.steps)],
            args.repeats)
        ratio = median(f / s for f, s in zip(fast, slow, strict=True))
        print(f"{f'LapRacetrack-v0, {n} others, highway-env code (18x18)':56s} "
              f"{median(slow):9.1f}")
        print(f"{f'LapRacetrack-v0, {n} others, fast (18x18)':56s} {median(fast):9.1f} "
              f"{ratio:8.1f}x")
    n = args.other_vehicles[-1]
    sync = vector_steps_per_second(2, args.steps, args.repeats, n, "sync")
    parallel = vector_steps_per_second(2, args.steps, args.repeats, n, "async")
    print(f"{f'LapRacetrack-v0, {n} others, fast, 2 copies, sync':56s} {sync:9.1f}")
    print(f"{f'LapRacetrack-v0, {n} others, fast, 2 workers, async':56s} {parallel:9.1f} "
          f"{parallel / sync:8.1f}x (vs sync)")
    print("(speed-up: median over the interleaved runs of fast / highway-env code)")


if __name__ == "__main__":
    main()
