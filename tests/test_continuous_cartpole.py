"""Continuous CartPole: Gymnasium's physics with a continuous force."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlcourse  # noqa: F401  (registers the environment)


def test_passes_gymnasium_env_checker():
    check_env(gym.make("rlcourse/ContinuousCartPole-v0").unwrapped, skip_render_check=True)


def test_full_force_matches_discrete_cartpole():
    continuous = gym.make("rlcourse/ContinuousCartPole-v0")
    discrete = gym.make("CartPole-v1")
    obs_c, _ = continuous.reset(seed=5)
    obs_d, _ = discrete.reset(seed=5)
    np.testing.assert_array_equal(obs_c, obs_d)
    for action in [1, 0, 0, 1, 1, 1, 0]:
        obs_c, r_c, term_c, trunc_c, _ = continuous.step(np.array([2.0 * action - 1.0]))
        obs_d, r_d, term_d, trunc_d, _ = discrete.step(action)
        np.testing.assert_allclose(obs_c, obs_d, rtol=1e-6)
        assert (r_c, term_c, trunc_c) == (r_d, term_d, trunc_d)


def test_truncated_at_500_steps():
    env = gym.make("rlcourse/ContinuousCartPole-v0")
    assert env.spec.max_episode_steps == 500


def test_bad_action_is_a_clear_error():
    env = gym.make("rlcourse/ContinuousCartPole-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="one finite number"):
        env.step(np.array([np.nan]))
