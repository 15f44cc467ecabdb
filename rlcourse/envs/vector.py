"""Vector environments: the fastest correct way to step N copies of an environment."""

from __future__ import annotations

import difflib

import gymnasium as gym

COURSE_ENVIRONMENTS = ("CartPole-v1", "LunarLander-v3", "LunarLanderContinuous-v3",
                       "Pendulum-v1", "BipedalWalker-v3", "rlcourse/ShortCorridor-v0",
                       "rlcourse/LapRacetrack-v0")

SLOW_ENVIRONMENTS = {"rlcourse/LapRacetrack-v0"}
"""Environments slow enough per step (milliseconds) that ``make_vector_env`` steps several
copies in subprocesses (Gymnasium's ``AsyncVectorEnv``) rather than one after the other."""

VECTORIZATION_MODES = ("sync", "async")


def check_env_id(env_id: str) -> None:
    """Raise a ``ValueError`` naming close matches and the course's environments if
    ``env_id`` is not registered with Gymnasium."""
    if env_id in gym.registry:
        return
    close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
    hint = f" Did you mean {' or '.join(close)}?" if close else ""
    raise ValueError(f"unknown environment {env_id!r}.{hint} The course uses: "
                     f"{', '.join(COURSE_ENVIRONMENTS)}")


def make_vector_env(env_id: str, num_envs: int, env_kwargs: dict | None = None,
                    vectorization: str | None = None) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``env_id`` as one vector environment.

    With ``vectorization=None`` (automatic): the environment's own batched implementation where
    Gymnasium has one (CartPole-v1 is stepped as one NumPy array); for an environment in
    ``SLOW_ENVIRONMENTS`` and ``num_envs > 1``, a subprocess vector (``"async"``, one process per
    copy, so the copies step in parallel on several cores); otherwise a synchronous vector of
    single environments. ``"sync"`` or ``"async"`` asks for that mode. ``env_kwargs`` go to every
    copy in either mode. Both modes reset a finished copy on the next step (Gymnasium's default
    next-step autoreset, which ``rlcourse.training.VectorStepper`` expects). Raises a clear error
    for an unknown id or mode.
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    if vectorization is not None and vectorization not in VECTORIZATION_MODES:
        raise ValueError(f"vectorization must be None (automatic), 'sync' or 'async', "
                         f"got {vectorization!r}")
    check_env_id(env_id)
    spec = gym.registry[env_id]
    if vectorization is not None:
        mode = vectorization
    elif spec.vector_entry_point is not None:
        mode = "vector_entry_point"
    elif env_id in SLOW_ENVIRONMENTS and num_envs > 1:
        mode = "async"
    else:
        mode = "sync"
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **(env_kwargs or {}))
