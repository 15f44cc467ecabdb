"""Benchmark: our A2C against Stable-Baselines3's on CartPole-v1, whole process against whole
process.

    pip install -e ".[benchmark]"         # stable-baselines3 (keeps the pinned torch)
    python benchmarks/a2c_vs_sb3.py [--seeds 0 1 2]

The question is: how many seconds after a fresh Python process starts does an agent exist that
scores >= 475 greedily over 100 test episodes? Each run is its own process (imports of torch,
Gymnasium and the library count), on one torch thread; the two implementations alternate
which goes first for each seed. Every 10,000 environment steps the network being trained is
put to that test (100 episodes of ``rlcourse.evaluation.evaluate``, seed 12345) with the clock
stopped; the first network that passes ends the run.

* ours: ``DEFAULTS["CartPole-v1"]`` of ``rlcourse.algos.a2c`` (its own 20-episode greedy
  evaluations, which keep the best network, count in its time);
* SB3: RL Zoo's tuned CartPole-v1 A2C (hyperparams/a2c.yml: 8 envs, ent_coef 0.0, 500k
  steps, the library's defaults otherwise: n_steps 5, RMSprop lr 7e-4, gamma 0.99).
"""

from __future__ import annotations

from time_to_solve import race_actor_critic, race_main, sb3_test_callback

THRESHOLD = 475.0
TEST_EPISODES, TEST_SEED, TEST_EVERY = 100, 12345, 10_000
ZOO_STEPS, ZOO_ENVS = 500_000, 8


def ours(seed: int, watch) -> dict[str, float]:
    """rlcourse's A2C with its tuned defaults, stopped at the first passing test."""
    from rlcourse.algos.a2c import DEFAULTS, A2CConfig, a2c_update, train

    config = A2CConfig(**{**DEFAULTS["CartPole-v1"], "seed": seed})
    return race_actor_critic(config, train, a2c_update, "CartPole-v1", watch)


def sb3(seed: int, watch) -> dict[str, float]:
    """Stable-Baselines3's A2C with RL Zoo's CartPole settings, stopped likewise."""
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_vec_env

    model = A2C("MlpPolicy", make_vec_env("CartPole-v1", n_envs=ZOO_ENVS, seed=seed),
                ent_coef=0.0, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=ZOO_STEPS, callback=sb3_test_callback(watch))
    return watch.result(ZOO_STEPS)


if __name__ == "__main__":
    race_main(__doc__, {"ours": ours, "sb3": sb3}, "CartPole-v1", THRESHOLD, TEST_EVERY,
              TEST_EPISODES, TEST_SEED, "A2C on CartPole-v1")
