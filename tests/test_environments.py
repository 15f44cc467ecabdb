"""The third-party environments the course uses install together, step and render headless."""

import gymnasium as gym
import numpy as np
import pytest

import rlcourse  # noqa: F401  (sets up headless rendering, as every notebook does)


def test_pygame_is_the_community_edition():
    import pygame

    assert getattr(pygame, "IS_CE", False), "the install must end with pygame-ce, not pygame"


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("FlappyBird-v0", {"use_lidar": False}),
        ("racetrack-v0", {}),
        ("LunarLander-v3", {}),
        ("CartPole-v1", {}),
    ],
)
def test_environment_steps_and_renders(env_id, kwargs):
    if env_id == "FlappyBird-v0":
        import flappy_bird_gymnasium  # noqa: F401  (registers FlappyBird-v0)
    if env_id == "racetrack-v0":
        import highway_env  # noqa: F401  (registers racetrack-v0)
    env = gym.make(env_id, render_mode="rgb_array", **kwargs)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    frame = env.render()
    env.close()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0  # a real picture, not a blank
