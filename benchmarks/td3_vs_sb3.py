"""Benchmark: our TD3 against Stable-Baselines3's on Pendulum-v1, whole process against whole
process.

    pip install -e ".[benchmark]"         # stable-baselines3 (keeps the pinned torch)
    python benchmarks/td3_vs_sb3.py [--seeds 0 1 2]

How many seconds after a fresh Python process starts does an actor exist that scores >= -200
greedily over 20 test episodes? Each run is its own process (imports count), one torch thread;
the implementations alternate which goes first. Every 1,000 environment steps the actor being
trained is put to that test (``rlcourse.evaluation.evaluate``, seed 12345) with the clock
stopped; the first actor that passes ends the run.

* ours: ``DEFAULTS["Pendulum-v1"]`` of ``rlcourse.algos.td3`` (its own greedy evaluations count
  in its time);
* SB3: RL Zoo's tuned Pendulum-v1 TD3 (hyperparams/td3.yml: 20k steps, learning_starts 10000,
  Gaussian action noise 0.1, gamma 0.98, buffer 200k, learning rate 1e-3, net_arch [400, 300]).
"""

from __future__ import annotations

from time_to_solve import race_main, sb3_test_callback

THRESHOLD = -200.0
TEST_EPISODES, TEST_SEED, TEST_EVERY = 20, 12345, 1_000
ZOO_STEPS = 20_000


def ours(seed: int, watch) -> dict[str, float]:
    """rlcourse's TD3 with its tuned defaults, stopped at the first passing test."""
    from rlcourse.algos.ddpg import deterministic_act_fn
    from rlcourse.algos.td3 import DEFAULTS, TD3Config, train
    from rlcourse.training import Callbacks

    config = TD3Config(**{**DEFAULTS["Pendulum-v1"], "seed": seed})
    learners = []

    def update(sample, learner, actor_optimizer, critic_optimizer, config, update_actor):
        from rlcourse.algos.ddpg import ddpg_update

        if not learners:
            learners.append(learner)
        return ddpg_update(sample, learner, actor_optimizer, critic_optimizer, config,
                           update_actor)

    def test(steps: int, log: object) -> bool:
        return bool(learners) and watch.maybe_test(steps, deterministic_act_fn(
            learners[0].actor))

    result = train(config, progress=False, callbacks=Callbacks(on_episodes=test), update_fn=update)
    end = result.evaluations[-1]["steps"] if result.evaluations else config.total_steps
    watch.finish(end, deterministic_act_fn(result.actor))
    return watch.result(config.total_steps)


def sb3(seed: int, watch) -> dict[str, float]:
    """Stable-Baselines3's TD3 with RL Zoo's Pendulum settings, stopped likewise."""
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    noise = NormalActionNoise(mean=np.zeros(1), sigma=0.1 * np.ones(1))
    model = TD3("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=10_000,
                action_noise=noise, gamma=0.98, buffer_size=200_000, learning_rate=1e-3,
                policy_kwargs={"net_arch": [400, 300]}, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=ZOO_STEPS, callback=sb3_test_callback(watch))
    return watch.result(ZOO_STEPS)


if __name__ == "__main__":
    race_main(__doc__, {"ours": ours, "sb3": sb3}, "Pendulum-v1", THRESHOLD, TEST_EVERY,
              TEST_EPISODES, TEST_SEED, "TD3 on Pendulum-v1")
