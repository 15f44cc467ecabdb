"""Vector environments: the fastest correct way to step N copies of an environment."""

from __future__ import annotations

import difflib

import gymnasium as gym

COURSE_ENVIRONMENTS = ("CartPole-v1", "LunarLander-v3", "LunarLanderContinuous-v3",
                       "Pendulum-v1", "BipedalWalker-v3", "rlcourse/ShortCorridor-v0")


def check_env_id(env_id: str) -> None:
    """Raise a ``ValueError`` naming close matches and the course's environments if
    ``env_id`` is not registered with Gymnasium."""
    if env_id in gym.registry:
        return
    close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
    hint = f" Did you mean {' or '.join(close)}?" if close else ""
    raise ValueError(f"unknown environment {env_id!r}.{hint} The course uses: "
                     f"{', '.join(COURSE_ENVIRONMENTS)}")


def make_vector_env(env_id: str, num_envs: int,
                    env_kwargs: dict | None = None) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``env_id`` as one vector environment.

    Uses the environment's own batched implementation where Gymnasium has one (CartPole-v1 is
    stepped as one NumPy array), otherwise a synchronous vector of single environments. Raises
    a clear error for an unknown id.
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    check_env_id(env_id)
    spec = gym.registry[env_id]
    mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **(env_kwargs or {}))
