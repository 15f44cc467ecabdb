"""The 19-state random walk: Gymnasium API, dynamics, true values against Monte Carlo."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlcourse  # noqa: F401  (registers the environment)
from rlcourse.envs.random_walk import (
    LEFT_END,
    NUM_STATES,
    RIGHT_END,
    START,
    STEP,
    random_walk_step,
    sample_walks,
    true_values,
)


def test_passes_gymnasium_env_checker():
    env = gym.make("rlcourse/RandomWalk19-v0")
    check_env(env.unwrapped)
    assert env.action_space == gym.spaces.Discrete(1)
    assert env.observation_space == gym.spaces.Discrete(21)


def test_dynamics_move_one_cell_and_reward_only_the_ends():
    states = np.array([1, 1, 10, 10, 19, 19, 0, 20])
    go_right = np.array([False, True, False, True, False, True, True, False])
    next_states, rewards, terminated = random_walk_step(states, go_right)
    np.testing.assert_array_equal(next_states, [0, 2, 9, 11, 18, 20, 0, 20])
    np.testing.assert_array_equal(rewards, [-1, 0, 0, 0, 0, 1, 0, 0])  # the ends absorb, reward 0
    np.testing.assert_array_equal(terminated, [True, False, False, False, False, True, True, True])


def test_dynamics_reject_bad_inputs():
    with pytest.raises(ValueError, match="must lie in 0 .. 20"):
        random_walk_step(np.array([21]), np.array([True]))
    with pytest.raises(ValueError, match="bool array of the shape of states"):
        random_walk_step(np.array([3, 4]), np.array([1, 0]))
    with pytest.raises(ValueError, match="integer cells"):
        random_walk_step(np.array([3.0]), np.array([True]))


def test_env_episode_starts_in_the_centre_and_ends_with_plus_or_minus_one():
    env = gym.make("rlcourse/RandomWalk19-v0")
    obs, _ = env.reset(seed=3)
    assert obs == START
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        previous = obs
        obs, reward, terminated, truncated, _ = env.step(STEP)
        assert abs(obs - previous) == 1
        total += reward
        steps += 1
    assert terminated and obs in (LEFT_END, RIGHT_END)
    assert total == (1.0 if obs == RIGHT_END else -1.0)
    assert steps >= 10 and steps % 2 == 0  # 10 cells to either end, and parity is preserved
    with pytest.raises(ValueError, match="one action"):
        env.unwrapped.step(1)


def test_seeding_fixes_the_walk():
    def walk(seed):
        env = gym.make("rlcourse/RandomWalk19-v0")
        env.reset(seed=seed)
        return [env.step(STEP)[0] for _ in range(8)]

    assert walk(5) == walk(5) and walk(5) != walk(6)


def test_true_values_are_minus_point_nine_to_point_nine():
    values = true_values()
    assert values.shape == (NUM_STATES,)
    np.testing.assert_allclose(values, np.arange(-9, 10) / 10)


@pytest.mark.parametrize("start", [1, 5, 10, 17])
def test_true_values_against_monte_carlo(start):
    walks = sample_walks(10_000, np.random.default_rng(start), start=start)
    returns = walks.rewards.sum(0)  # gamma = 1: the return is the final +-1
    standard_error = returns.std() / math.sqrt(len(returns))
    assert abs(returns.mean() - true_values()[start - 1]) < 4 * standard_error


def test_sampled_walks_are_padded_consistently():
    walks = sample_walks(50, np.random.default_rng(0))
    horizon = walks.rewards.shape[0]
    assert walks.states.shape == (horizon + 1, 50) and walks.lengths.max() == horizon
    for r in range(50):
        end = walks.lengths[r]
        assert walks.states[end, r] in (LEFT_END, RIGHT_END)
        assert np.all(walks.states[end:, r] == walks.states[end, r])
        assert np.all(walks.rewards[end:, r] == 0) and walks.rewards[end - 1, r] != 0
        assert np.all(np.abs(np.diff(walks.states[:end + 1, r])) == 1)
