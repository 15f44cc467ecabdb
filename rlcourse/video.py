"""Videos of an agent: rgb_array frames, written as a small H.264 MP4 (plays in browsers)."""

from __future__ import annotations

import base64
import os
from pathlib import Path
from typing import cast

import cv2
import gymnasium as gym
import numpy as np

from rlcourse.evaluation import ActFn


def record_frames(act_fn: ActFn, env_id: str, seed: int = 0, max_steps: int = 500,
                  width: int = 240, env_kwargs: dict | None = None,
                  ) -> tuple[list[np.ndarray], float]:
    """Play one episode with ``act_fn`` and return its frames (resized to ``width``) and return."""
    env = gym.make(env_id, render_mode="rgb_array", **(env_kwargs or {}))
    try:
        obs, _ = env.reset(seed=seed)
        frames, total = [], 0.0
        for _ in range(max_steps):
            frames.append(_resize(cast(np.ndarray, env.render()), width))
            action = act_fn(np.asarray(obs)[None])[0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        frames.append(_resize(cast(np.ndarray, env.render()), width))
    finally:
        env.close()
    return frames, total


def _resize(frame: np.ndarray, width: int) -> np.ndarray:
    height = int(round(frame.shape[0] * width / frame.shape[1]))
    height += height % 2  # H.264 with yuv420p needs even sides
    return cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)


def write_mp4(frames: list[np.ndarray], path: str | os.PathLike, fps: int = 30) -> Path:
    """Encode RGB frames ``(H, W, 3)`` uint8 as H.264 MP4, atomically (temp file, then move)."""
    import imageio_ffmpeg

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise ValueError(f"video files are MP4: the path must end in .mp4, got {path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    height, width = frames[0].shape[:2]
    tmp = path.with_name(f".{path.stem}.tmp.mp4")
    writer = imageio_ffmpeg.write_frames(str(tmp), (width, height), fps=fps, codec="libx264",
                                         pix_fmt_out="yuv420p", macro_block_size=2,
                                         output_params=["-crf", "30"], ffmpeg_log_level="error")
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame, dtype=np.uint8))
    writer.close()
    os.replace(tmp, path)
    return path


def video_html(path: str | os.PathLike, width: int = 320) -> str:
    """An HTML ``<video>`` element with the MP4 embedded, for ``IPython.display.HTML``."""
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return (f'<video width="{width}" controls loop autoplay muted>'
            f'<source src="data:video/mp4;base64,{data}" type="video/mp4"></video>')
