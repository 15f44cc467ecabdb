"""Benchmark: our PPO against Stable-Baselines3's on CartPole-v1, whole process against whole
process.

    pip install -e ".[benchmark]"         # stable-baselines3 (keeps the pinned torch)
    python benchmarks/ppo_vs_sb3.py [--seeds 0 1 2]

The question is: how many seconds after a fresh Python process starts does an agent exist that
scores >= 475 greedily over 100 test episodes? Each run is its own process (imports of torch,
Gymnasium and the library count), on one torch thread; the two implementations alternate
which goes first for each seed. Every 2,048 environment steps the network being trained is put
to that test (100 episodes of ``rlcourse.evaluation.evaluate``, seed 12345) with the clock
stopped; the first network that passes ends the run.

* ours: ``DEFAULTS["CartPole-v1"]`` of ``rlcourse.algos.ppo`` (its own 20-episode greedy
  evaluations, which keep the best network and stop it at 500, count in its time);
* SB3: RL Zoo's tuned CartPole-v1 PPO (hyperparams/ppo.yml: 8 envs, n_steps 32, batch 256,
  20 epochs, gae_lambda 0.8, gamma 0.98, ent_coef 0, learning rate and clip range linear from
  1e-3 and 0.2, 1e5 steps).
"""

from __future__ import annotations

from time_to_solve import race_actor_critic, race_main, sb3_test_callback

THRESHOLD = 475.0
TEST_EPISODES, TEST_SEED, TEST_EVERY = 100, 12345, 2_048
ZOO_STEPS = 100_000


def ours(seed: int, watch) -> dict[str, float]:
    """rlcourse's PPO with its tuned defaults, stopped at the first passing test."""
    from rlcourse.algos.ppo import DEFAULTS, PPOConfig, ppo_update, train

    config = PPOConfig(**{**DEFAULTS["CartPole-v1"], "seed": seed})
    return race_actor_critic(config, train, ppo_update, "CartPole-v1", watch)


def sb3(seed: int, watch) -> dict[str, float]:
    """Stable-Baselines3's PPO with RL Zoo's CartPole settings, stopped likewise."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    def linear(initial: float):
        return lambda remaining: remaining * initial

    model = PPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=8, seed=seed), n_steps=32,
                batch_size=256, n_epochs=20, gae_lambda=0.8, gamma=0.98, ent_coef=0.0,
                learning_rate=linear(1e-3), clip_range=linear(0.2), seed=seed, device="cpu",
                verbose=0)
    model.learn(total_timesteps=ZOO_STEPS, callback=sb3_test_callback(watch))
    return watch.result(ZOO_STEPS)


if __name__ == "__main__":
    race_main(__doc__, {"ours": ours, "sb3": sb3}, "CartPole-v1", THRESHOLD, TEST_EVERY,
              TEST_EPISODES, TEST_SEED, "PPO on CartPole-v1")
