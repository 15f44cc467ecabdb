"""The pixel pipeline of the DQN/A3C/DDPG comparison report for Flappy Bird, as Gymnasium
wrappers (with OpenCV).

From an RGB frame ``x`` of shape ``(512, 288, 3)`` (``render_mode="rgb_array"``) to the DQN input:

  1. crop the lower part: keep rows ``[0, crop_bottom)``, above the scrolling ground;
  2. grey scale: ``y = 0.299 R + 0.587 G + 0.114 B`` (OpenCV's ``RGB2GRAY``);
  3. resize to ``84 x 84`` (area interpolation, which averages instead of dropping pixels);
  4. subtract the background: ``|y - b|`` with ``b`` the background image sent through steps
     1-3, so sky, clouds and city become 0 and only the bird and the pipes remain;
  5. stack the last 4 frames, oldest first: ``s_t = (y_{t-3}, y_{t-2}, y_{t-1}, y_t)``, shape
     ``(4, 84, 84)`` uint8, so that the network can see velocities.

At reset the stack is filled with four copies of the first frame.
"""

from __future__ import annotations

import os
from collections import deque
from typing import Any, SupportsFloat, cast

import cv2
import gymnasium as gym
import numpy as np

FRAME_SIZE = 84
STACK = 4
FLAPPY_BIRD_GROUND_ROW = 404
"""Flappy Bird draws its ground at ``0.79 * 512 = 404.5``: rows from here down only scroll."""


def preprocess_frame(frame: np.ndarray, crop_bottom: int | None = None,
                     size: int = FRAME_SIZE) -> np.ndarray:
    """Steps 1-3: an RGB frame ``(H, W, 3)`` uint8 to a grey ``(size, size)`` uint8 image."""
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"expected an RGB frame of shape (H, W, 3) uint8, got {frame.dtype} "
                         f"{frame.shape}")
    if crop_bottom is not None and not 0 < crop_bottom <= frame.shape[0]:
        raise ValueError(f"crop_bottom must lie in (0, {frame.shape[0]}], got {crop_bottom}")
    cropped = frame[:crop_bottom]
    grey = cv2.cvtColor(cropped, cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, (size, size), interpolation=cv2.INTER_AREA)


def subtract_background(grey: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Step 4: ``|grey - background|`` pixel by pixel, both ``(84, 84)`` uint8."""
    if grey.shape != background.shape:
        raise ValueError(f"frame {grey.shape} and background {background.shape} differ in shape")
    return cv2.absdiff(grey, background)


def flappy_bird_background(kind: str = "day") -> np.ndarray:
    """The RGB background image ``(512, 288, 3)`` that flappy-bird-gymnasium draws first."""
    import flappy_bird_gymnasium

    if kind not in ("day", "night"):
        raise ValueError(f"kind must be 'day' or 'night', got {kind!r}")
    path = os.path.join(os.path.dirname(flappy_bird_gymnasium.__file__), "assets", "sprites",
                        f"background-{kind}.png")
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"could not read the Flappy Bird background at {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class PixelObservation(gym.ObservationWrapper):
    """Replace the observation by the preprocessed rendered frame: ``(84, 84)`` uint8.

    Args:
        env: an environment made with ``render_mode="rgb_array"``.
        crop_bottom: keep rows above this one (None: keep all).
        background: the RGB frame of the empty scene (None: no background subtraction).
        size: side of the square output.
    """

    def __init__(self, env: gym.Env, crop_bottom: int | None = None,
                 background: np.ndarray | None = None, size: int = FRAME_SIZE) -> None:
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ValueError("PixelObservation needs an environment made with "
                             f"render_mode='rgb_array', got {env.render_mode!r}")
        self.crop_bottom, self.size = crop_bottom, size
        self.background = (None if background is None
                           else preprocess_frame(background, crop_bottom, size))
        self.observation_space = gym.spaces.Box(0, 255, (size, size), dtype=np.uint8)

    def observation(self, observation: Any) -> np.ndarray:
        """The current frame through steps 1-4 (the wrapped observation is ignored)."""
        # render_mode="rgb_array" (checked in __init__): render() returns one RGB frame.
        grey = preprocess_frame(cast(np.ndarray, self.env.render()), self.crop_bottom, self.size)
        if self.background is not None:
            grey = subtract_background(grey, self.background)
        return grey


class FrameStack(gym.Wrapper):
    """Step 5: observations ``(stack, H, W)`` uint8 of the last ``stack`` frames, oldest first;
    the reset frame fills the whole stack."""

    def __init__(self, env: gym.Env, stack: int = STACK) -> None:
        super().__init__(env)
        if not isinstance(stack, int) or stack < 1:
            raise ValueError(f"stack must be a positive integer, got {stack!r}")
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 2:
            raise ValueError(f"FrameStack stacks 2-D frames, got observation space {space}")
        self.stack = stack
        self.frames: deque[np.ndarray] = deque(maxlen=stack)
        self.observation_space = gym.spaces.Box(0, 255, (stack, *space.shape), dtype=np.uint8)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict]:
        frame, info = self.env.reset(**kwargs)
        for _ in range(self.stack):
            self.frames.append(frame)
        return np.stack(self.frames), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict]:
        frame, reward, terminated, truncated, info = self.env.step(action)
        self.frames.append(frame)
        return np.stack(self.frames), reward, terminated, truncated, info


def make_flappy_bird_pixels(stack: int = STACK, render_mode: str | None = "rgb_array",
                            **kwargs: Any) -> gym.Env:
    """Flappy Bird through the whole pipeline: observations ``(4, 84, 84)`` uint8.

    ``kwargs`` go to ``FlappyBird-v0`` (for example ``pipe_gap``); the lidar is turned off.
    The pipeline reads rendered frames, so the game always renders ``rgb_array``; asking for
    that mode (as ``rlcourse video`` does) or for none is accepted, and ``render()`` returns
    the full-size RGB frame.
    """
    import flappy_bird_gymnasium  # noqa: F401  (registers FlappyBird-v0)

    if render_mode not in (None, "rgb_array"):
        raise ValueError("the Flappy Bird pixel pipeline renders its own rgb_array frames: "
                         f"render_mode must be 'rgb_array' or None, got {render_mode!r}")

    env = gym.make("FlappyBird-v0", render_mode="rgb_array", use_lidar=False, **kwargs)
    background = flappy_bird_background(kwargs.get("background", "day") or "day")
    env = PixelObservation(env, crop_bottom=FLAPPY_BIRD_GROUND_ROW, background=background)
    return FrameStack(env, stack)
