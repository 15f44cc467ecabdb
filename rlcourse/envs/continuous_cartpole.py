"""CartPole with a continuous force: the same task, for a Gaussian policy.

The action is one number ``a`` in ``[-1, 1]``; the cart is pushed with force ``10 a`` newtons
(CartPole-v1 pushes with +-10). Everything else (physics, reward +1 per step, termination
when the pole falls or the cart leaves the track, truncation at 500 steps) is Gymnasium's
CartPole, reused rather than copied.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

MAX_FORCE = 10.0


class ContinuousCartPoleEnv(CartPoleEnv):
    """``CartPoleEnv`` whose action is a force fraction in ``Box(-1, 1, (1,))``."""

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode=render_mode)
        self._push_right = self.action_space  # Discrete(2): the parent's own action space
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Push with force ``10 * clip(action, -1, 1)``."""
        action = np.asarray(action, dtype=np.float64)
        if action.size != 1 or not np.isfinite(action).all():
            raise ValueError(f"action must be one finite number in [-1, 1], got {action!r}")
        # The parent pushes with +force_mag for action 1; a signed force_mag gives any force.
        self.force_mag = MAX_FORCE * float(np.clip(action.reshape(-1)[0], -1.0, 1.0))
        continuous, self.action_space = self.action_space, self._push_right
        try:
            return super().step(1)
        finally:
            self.action_space = continuous
