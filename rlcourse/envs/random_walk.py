"""The 19-state random walk (Sutton & Barto, Example 7.1).

Twenty-one cells in a row: ``1 .. 19`` are non-terminal, ``0`` and ``20`` are the two ends.
Every episode starts in the centre, cell 10. Each step moves one cell left or right with
probability 1/2, whatever the agent does. Stepping off at the left end (into cell 0) gives
reward -1, at the right end (into cell 20) reward +1, every other step 0; gamma = 1.

Under these dynamics the value of cell ``s`` is the probability of leaving on the right minus
that of leaving on the left, ``v(s) = (s - 10) / 10``: -0.9 .. 0.9 for ``s = 1 .. 19``.

The agent has no say in where it goes, so the action space is ``Discrete(1)``: the only
action, 0, means "take the next step". A prediction problem pretending to offer two actions
would be lying about what the agent controls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

NUM_STATES = 19  # the non-terminal cells 1 .. 19
LEFT_END, RIGHT_END = 0, NUM_STATES + 1
START = 10
STEP = 0  # the one action


def true_values() -> np.ndarray:
    """``v(s) = (s - 10) / 10`` for ``s = 1 .. 19``, shape ``(19,)``: -0.9, -0.8, .., 0.9.

    Entry ``i`` is the value of cell ``i + 1``; the terminal cells (value 0) are not included.
    """
    return (np.arange(1, NUM_STATES + 1) - START) / 10.0


def random_walk_step(states: np.ndarray, go_right: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of the walk for arrays of cells; the only copy of the dynamics.

    The Gymnasium environment and the vectorised reproduction of Figure 7.2 both call it.

    Args:
        states: integer array of cells in ``0 .. 20``, any shape.
        go_right: bool array of the same shape, the coin flips (True moves right).

    Returns:
        ``(next_states, rewards, terminated)`` of the shape of ``states``: the next cells
        (int64), the rewards (float64: -1 into cell 0, +1 into cell 20, else 0) and whether the
        next cell is an end. The ends are absorbing: a walk already there stays with reward 0,
        so arrays of walks of different lengths can be stepped together.
    """
    states = np.asarray(states)
    go_right = np.asarray(go_right)
    if not np.issubdtype(states.dtype, np.integer):
        raise ValueError(f"states must be integer cells, got dtype {states.dtype}")
    if go_right.shape != states.shape or go_right.dtype != np.bool_:
        raise ValueError(f"go_right must be a bool array of the shape of states {states.shape}, "
                         f"got dtype {go_right.dtype} and shape {go_right.shape}")
    if states.size and (states.min() < LEFT_END or states.max() > RIGHT_END):
        raise ValueError(f"states must lie in {LEFT_END} .. {RIGHT_END}, got values from "
                         f"{states.min()} to {states.max()}")
    at_end = (states == LEFT_END) | (states == RIGHT_END)
    next_states = np.where(at_end, states, states + np.where(go_right, 1, -1)).astype(np.int64)
    entered_end = ~at_end & ((next_states == LEFT_END) | (next_states == RIGHT_END))
    rewards = np.where(entered_end, np.where(next_states == RIGHT_END, 1.0, -1.0), 0.0)
    terminated = (next_states == LEFT_END) | (next_states == RIGHT_END)
    return next_states, rewards, terminated


@dataclass
class WalkEpisodes:
    """One episode of each of ``R`` walks, padded to the longest one.

    Attributes:
        states: ``(T + 1, R)`` int64, ``states[t, r]`` = ``S_t`` of walk ``r``; after its end
            the walk stays in its terminal cell.
        rewards: ``(T, R)`` float64, ``rewards[t, r]`` = ``R_{t+1}``; 0 after the end.
        lengths: ``(R,)`` int64, the number of steps ``T_r`` of each walk (all terminated).
    """

    states: np.ndarray
    rewards: np.ndarray
    lengths: np.ndarray


def sample_walks(walks: int, rng: np.random.Generator, start: int = START,
                 max_steps: int = 100_000) -> WalkEpisodes:
    """``walks`` episodes from cell ``start``, stepped in lockstep until every one has ended.

    A walk lasts 100 steps on average from the centre; ``max_steps`` only guards against an
    endless loop (a RuntimeError if reached, which for the default is practically impossible).
    """
    if walks < 1:
        raise ValueError(f"walks must be a positive number of episodes, got {walks}")
    if not LEFT_END < start < RIGHT_END:
        raise ValueError(f"start must be a non-terminal cell 1 .. {NUM_STATES}, got {start}")
    state = np.full(walks, start, dtype=np.int64)
    states = [state]
    rewards: list[np.ndarray] = []
    lengths = np.zeros(walks, dtype=np.int64)
    alive = np.ones(walks, dtype=bool)
    while alive.any():
        if len(rewards) == max_steps:
            raise RuntimeError(f"{int(alive.sum())} walks were still going after {max_steps} "
                               "steps; raise max_steps")
        state, reward, terminated = random_walk_step(state, rng.random(walks) < 0.5)
        lengths += alive
        alive &= ~terminated
        states.append(state)
        rewards.append(reward)
    return WalkEpisodes(np.stack(states), np.stack(rewards), lengths)


class RandomWalkEnv(gym.Env):
    """Gymnasium environment for Example 7.1: observation = the current cell, ``Discrete(21)``.

    ``reset`` puts the walker in cell 10; ``step(0)`` moves it one cell left or right with
    probability 1/2 (drawn from ``self.np_random``, so seeding ``reset`` fixes the walk).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Discrete(NUM_STATES + 2)
        self.action_space = gym.spaces.Discrete(1)
        self._state = START

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[int, dict[str, Any]]:
        """Start in the centre cell, 10."""
        super().reset(seed=seed)
        self._state = START
        return self._state, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        """Move left or right at random; reward +-1 on leaving at an end, which terminates."""
        if not self.action_space.contains(action):
            raise ValueError(f"the random walk has one action, 0 (take a step); got {action!r}")
        go_right = np.asarray(self.np_random.random() < 0.5)
        next_state, reward, terminated = random_walk_step(np.asarray(self._state), go_right)
        self._state = int(next_state)
        return self._state, float(reward), bool(terminated), False, {}

    def render(self) -> np.ndarray | None:
        """A 32 x 252 picture: grey cells, the left end red, the right one green, a blue walker."""
        if self.render_mode != "rgb_array":
            return None
        cell = 12
        image = np.full((32, cell * (NUM_STATES + 2), 3), 230, dtype=np.uint8)
        image[:, LEFT_END * cell:(LEFT_END + 1) * cell] = (210, 120, 120)
        image[:, RIGHT_END * cell:(RIGHT_END + 1) * cell] = (120, 200, 120)
        for boundary in range(0, image.shape[1], cell):
            image[:, boundary] = 80
        x0 = self._state * cell
        image[10:22, x0 + 2:x0 + 10] = (50, 90, 200)
        return image
