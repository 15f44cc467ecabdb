"""Environments the course defines, registered with Gymnasium under ``rlcourse/``."""

from gymnasium.envs.registration import register, registry

from rlcourse.envs import bipedal_discrete as _bipedal  # noqa: F401  (registers its ids)
from rlcourse.envs import flappy as _flappy  # noqa: F401  (registers the Flappy Bird ids)
from rlcourse.envs.continuous_cartpole import ContinuousCartPoleEnv
from rlcourse.envs.random_walk import RandomWalkEnv
from rlcourse.envs.short_corridor import ShortCorridorEnv

__all__ = ["ContinuousCartPoleEnv", "RandomWalkEnv", "ShortCorridorEnv"]

if "rlcourse/ShortCorridor-v0" not in registry:
    register(
        id="rlcourse/ShortCorridor-v0",
        entry_point="rlcourse.envs.short_corridor:ShortCorridorEnv",
        max_episode_steps=1000,
    )

if "rlcourse/ContinuousCartPole-v0" not in registry:
    register(
        id="rlcourse/ContinuousCartPole-v0",
        entry_point="rlcourse.envs.continuous_cartpole:ContinuousCartPoleEnv",
        max_episode_steps=500,
        reward_threshold=475.0,
    )

if "rlcourse/RandomWalk19-v0" not in registry:  # Sutton & Barto Example 7.1
    register(
        id="rlcourse/RandomWalk19-v0",
        entry_point="rlcourse.envs.random_walk:RandomWalkEnv",
        max_episode_steps=1000,  # a walk from the centre lasts 100 steps on average
    )

# The racetrack of the paper "Implementation of Deep Reinforcement Learning Algorithms on
# Racetrack Environment"
if "rlcourse/LapRacetrack-v0" not in registry:
    register(
        id="rlcourse/LapRacetrack-v0",
        entry_point="rlcourse.envs.lap_racetrack:LapRacetrackEnv",
        max_episode_steps=200,  # a truncation (TimeLimit); the environment never ends for time
        kwargs={"other_vehicles": 3},  # the paper trains with 3; tests pass 0, 3 and 8
    )
