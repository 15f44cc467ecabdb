"""The short corridor: dynamics, Gymnasium API, exact value against Monte Carlo."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlcourse  # noqa: F401  (registers the environment)
from rlcourse.envs.short_corridor import (
    LEFT,
    P_STAR,
    RIGHT,
    V_STAR,
    corridor_next_state,
    start_value,
)
from rlcourse.reproduce.sutton_barto import corridor_reinforce


def test_passes_gymnasium_env_checker():
    env = gym.make("rlcourse/ShortCorridor-v0")
    check_env(env.unwrapped)


def test_dynamics_switch_actions_in_the_second_cell():
    states = np.array([0, 0, 1, 1, 2, 2])
    actions = np.array([LEFT, RIGHT, LEFT, RIGHT, LEFT, RIGHT])
    np.testing.assert_array_equal(corridor_next_state(states, actions), [0, 1, 2, 0, 1, 3])


def test_every_step_costs_one_and_the_goal_terminates():
    env = gym.make("rlcourse/ShortCorridor-v0")
    env.reset(seed=0)
    total, terminated = 0.0, False
    for action in [RIGHT, LEFT, RIGHT]:  # the shortest path: 0 -> 1 -> 2 -> goal
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        assert not truncated
    assert terminated and total == -3.0 and info["state"] == 3


def test_optimum_matches_the_book():
    assert P_STAR == pytest.approx(2 - math.sqrt(2)) == pytest.approx(0.5858, abs=1e-4)
    assert V_STAR == pytest.approx(-11.657, abs=1e-3)
    assert start_value(P_STAR) == pytest.approx(V_STAR)
    grid = np.linspace(0.01, 0.99, 981)
    assert grid[np.argmax([start_value(p) for p in grid])] == pytest.approx(P_STAR, abs=1e-3)


@pytest.mark.parametrize("p_right", [0.3, P_STAR, 0.8])
def test_exact_value_against_monte_carlo(p_right):
    rng = np.random.default_rng(0)
    episodes = 20_000
    state = np.zeros(episodes, dtype=np.int64)
    totals = np.zeros(episodes)
    alive = np.ones(episodes, dtype=bool)
    while alive.any():
        action = (rng.random(episodes) < p_right).astype(np.int64)
        state = np.where(alive, corridor_next_state(state, action), state)
        totals -= alive
        alive &= state != 3
    standard_error = totals.std() / math.sqrt(episodes)
    assert abs(totals.mean() - start_value(p_right)) < 4 * standard_error


def test_start_value_rejects_probabilities_outside_the_open_interval():
    with pytest.raises(ValueError, match="strictly between 0 and 1"):
        start_value(1.0)


@pytest.mark.learning
def test_reinforce_approaches_v_star_on_the_corridor():
    """Figure 13.1's best step size: the last 100 of 1000 episodes average within 1 of v*."""
    result = corridor_reinforce(runs=100, episodes=1000, alpha=2.0**-12, seed=0)
    assert abs(result.final_mean_return() - V_STAR) < 1.0
    assert abs(result.final_p_right.mean() - P_STAR) < 0.1


def test_baseline_learns_faster_on_the_corridor():
    """Figure 13.2: after 150 episodes the baseline run is far ahead of plain REINFORCE."""
    plain = corridor_reinforce(runs=30, episodes=150, alpha=2.0**-13, seed=1)
    with_baseline = corridor_reinforce(runs=30, episodes=150, alpha=2.0**-9, alpha_w=2.0**-6,
                                       seed=1)
    assert with_baseline.returns[:, -50:].mean() > plain.returns[:, -50:].mean() + 5
