"""The comparison report's BipedalWalker setup: 81 discrete actions (each torque in {-1, 0, 1})
and the last 4 observations stacked; the walker's own termination and time limit."""

import gymnasium as gym
import numpy as np
import pytest

import rlcourse.envs  # noqa: F401
from rlcourse.envs.bipedal_discrete import ACTIONS


@pytest.mark.parametrize("env_id,base,limit", [
    ("rlcourse/BipedalWalkerDiscrete-v0", "BipedalWalker-v3", 1600),
    ("rlcourse/BipedalWalkerHardcoreDiscrete-v0", "BipedalWalkerHardcore-v3", 2000)])
def test_discrete_walker_matches_the_continuous_one_step_for_step(env_id, base, limit):
    env, reference = gym.make(env_id), gym.make(base)
    assert env.action_space == gym.spaces.Discrete(81) and env.spec.max_episode_steps == limit
    assert env.observation_space.shape == (4, 24)
    obs, _ = env.reset(seed=3)
    ref_obs, _ = reference.reset(seed=3)
    np.testing.assert_array_equal(obs, np.stack([ref_obs] * 4))  # padded with the reset obs
    history = [ref_obs] * 4
    rng = np.random.default_rng(0)
    for _ in range(300):
        action = int(rng.integers(81))
        obs, reward, terminated, truncated, _ = env.step(action)
        ref_obs, ref_reward, ref_terminated, ref_truncated, _ = reference.step(ACTIONS[action])
        history = [*history[1:], ref_obs]
        np.testing.assert_array_equal(obs, np.stack(history))
        assert (reward, terminated, truncated) == (ref_reward, ref_terminated, ref_truncated)
        if terminated or truncated:
            assert terminated and reward == -100  # random torques make it fall
            break
    else:
        pytest.fail("a random walker should fall within 300 steps")


def test_action_table_is_base_three_and_40_is_no_torque():
    assert ACTIONS.shape == (81, 4) and set(np.unique(ACTIONS)) == {-1.0, 0.0, 1.0}
    np.testing.assert_array_equal(ACTIONS[40], [0, 0, 0, 0])
    np.testing.assert_array_equal(ACTIONS[1], [-1, -1, -1, 0])
    env = gym.make("rlcourse/BipedalWalkerDiscrete-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"integer in \[0, 80\]"):
        env.step(81)
