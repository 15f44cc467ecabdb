"""BipedalWalker with the DQN/A3C/DDPG comparison report's discrete actions and stacked inputs.

"Comparing Deep Q-Learning, Asynchronous Advantage Actor Critic, and Deep Deterministic Policy
Gradient" ran DQN and A3C on both BipedalWalkers by discretising each of the 4 joint torques,
continuous in [-1, 1], into the 3 values {-1, 0, 1}, and fed the agents the last 4
observations. The course registers that setup:

* ``rlcourse/BipedalWalkerDiscrete-v0``: ``Discrete(81)``; action ``k`` is the base-3 number
  ``(d_0 d_1 d_2 d_3)`` read as torques ``d_i - 1``, so action 40 (all digits 1) applies no
  torque at all;
* ``rlcourse/BipedalWalkerHardcoreDiscrete-v0``: the same on the hardcore course.

Observations are ``(4, 24)`` float32: the last 4 observations of the walker, oldest first (at a
reset, the first observation repeated). Rewards, termination (a fall: -100) and truncation
(Gymnasium's time limit: 1600 steps, 2000 on hardcore) are the walker's own.
"""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import register, registry

STACK = 4
TORQUE_VALUES = (-1.0, 0.0, 1.0)
ACTIONS = np.array(list(itertools.product(TORQUE_VALUES, repeat=4)), dtype=np.float32)
"""``ACTIONS[k]``: the 4 torques of discrete action ``k`` (81 x 4)."""
IDS = {"rlcourse/BipedalWalkerDiscrete-v0": ("BipedalWalker-v3", 1600),
       "rlcourse/BipedalWalkerHardcoreDiscrete-v0": ("BipedalWalkerHardcore-v3", 2000)}


class DiscreteTorques(gym.ActionWrapper):
    """Discrete action ``k`` in ``0..80`` becomes the torques ``ACTIONS[k]``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if env.action_space.shape != (4,):
            raise ValueError(f"expected 4 continuous torques, got {env.action_space}")
        self.action_space = gym.spaces.Discrete(len(ACTIONS))

    def action(self, action: int) -> np.ndarray:
        """The torques of discrete action ``action``."""
        index = int(action)
        if not 0 <= index < len(ACTIONS):
            raise ValueError(f"action must be an integer in [0, {len(ACTIONS) - 1}], got "
                             f"{action!r}")
        return ACTIONS[index]


def make_discrete_walker(base_id: str = "BipedalWalker-v3", **kwargs) -> gym.Env:
    """The walker ``base_id`` with discretised torques and the last 4 observations stacked
    (``gymnasium.wrappers.FrameStackObservation``, padded with the reset observation)."""
    env = gym.make(base_id, **kwargs).unwrapped  # the course's id adds the time limit
    env = DiscreteTorques(env)
    return gym.wrappers.FrameStackObservation(env, STACK, padding_type="reset")


for _id, (_base, _limit) in IDS.items():
    if _id not in registry:
        register(id=_id, entry_point="rlcourse.envs.bipedal_discrete:make_discrete_walker",
                 kwargs={"base_id": _base}, max_episode_steps=_limit)
