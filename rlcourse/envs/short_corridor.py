"""The short corridor with switched actions (Sutton & Barto, Example 13.1).

Four cells in a row; the agent starts in the leftmost one and the rightmost one is the goal.
Every step, the one into the goal included, gives reward -1. ``right`` moves right and ``left``
moves left, except in the second cell, where the two are swapped. Moving left from the first
cell leaves the agent where it is. All non-terminal cells look the same to the agent: the
observation is always 0, so the best it can do is a stochastic policy.

With ``p`` the probability of ``right`` (the same in every cell) and gamma = 1 the value of
the start cell is ``v(p) = (2p - 4) / (p (1 - p))``, maximal at ``p* = 2 - sqrt 2`` where
``v* = -(6 + 4 sqrt 2) = -11.657``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

LEFT, RIGHT = 0, 1
GOAL = 3
P_STAR = 2.0 - math.sqrt(2.0)
V_STAR = -(6.0 + 4.0 * math.sqrt(2.0))


def corridor_next_state(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Next cell for arrays of cells in ``{0, 1, 2}`` and actions in ``{LEFT, RIGHT}``.

    The only copy of the dynamics: the Gymnasium environment and the vectorised reproduction
    of Figures 13.1 and 13.2 both call it.
    """
    move = np.where(action == RIGHT, 1, -1)
    move = np.where(state == 1, -move, move)
    return np.clip(state + move, 0, GOAL)


def start_value(p_right: float) -> float:
    """Exact value of the start cell, ``(2p - 4) / (p (1 - p))``, for ``0 < p < 1``."""
    if not 0.0 < p_right < 1.0:
        raise ValueError(f"p_right must lie strictly between 0 and 1, got {p_right}")
    return (2.0 * p_right - 4.0) / (p_right * (1.0 - p_right))


class ShortCorridorEnv(gym.Env):
    """Gymnasium environment for Example 13.1; ``info["state"]`` reveals the hidden cell."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Discrete(1)
        self.action_space = gym.spaces.Discrete(2)
        self._state = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[int, dict[str, Any]]:
        """Start in the leftmost cell."""
        super().reset(seed=seed)
        self._state = 0
        return 0, {"state": self._state}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        """Move (with the second cell's switch); reward -1; terminated on reaching the goal."""
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (left) or 1 (right), got {action!r}")
        self._state = int(corridor_next_state(np.asarray(self._state), np.asarray(action)))
        return 0, -1.0, self._state == GOAL, False, {"state": self._state}

    def render(self) -> np.ndarray | None:
        """A 64 x 256 picture: grey cells, the goal in green, the agent as a blue square."""
        if self.render_mode != "rgb_array":
            return None
        image = np.full((64, 256, 3), 230, dtype=np.uint8)
        for cell in range(4):
            x0 = cell * 64
            image[:, x0:x0 + 2] = 80
            if cell == GOAL:
                image[2:-2, x0 + 2:x0 + 62] = (120, 200, 120)
        x0 = self._state * 64
        image[16:48, x0 + 16:x0 + 48] = (50, 90, 200)
        return image
