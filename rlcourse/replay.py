"""Replay memories for DQN: a ring buffer of transitions, and a frame-efficient one for pixels.

DQN (Mnih et al. 2015) learns from minibatches drawn uniformly from the last ``N`` transitions

    D = {(s_j, a_j, r_j, s_{j+1}, terminated_j, truncated_j)},   (s, a, r, s') ~ U(D),

which breaks the correlation between consecutive steps. Both memories here preallocate NumPy
arrays of capacity ``N`` and write in a ring: insertion is O(1) and, once full, the oldest
transition is overwritten. ``terminated`` (the MDP ended: no future reward) and ``truncated``
(a time limit stopped the episode: the future still counts) are stored separately, and so is
the next observation, so that a truncated transition can still bootstrap from ``s_{j+1}``.

* ``ReplayBuffer`` stores whole observations: right for the small vector states of CartPole,
  LunarLander or Flappy Bird's 12 features.
* ``FrameStackReplay`` stores each 84x84 frame of a pixel episode once and rebuilds the stacks
  ``s_j = (x_{j-3}, x_{j-2}, x_{j-1}, x_j)`` by index when it samples, so a transition costs
  about one frame instead of the eight that two stored stacks would.
* ``NStepAccumulator`` turns 1-step transitions from N lockstep environments into n-step ones
  (the one place in the package where DQN's n-step returns are formed).
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch


@dataclass(frozen=True)
class Transitions:
    """``B`` transitions as NumPy arrays: what every memory's ``add`` takes.

    ``n_steps`` (steps from ``obs`` to ``next_obs``) is None for 1-step transitions.
    """

    obs: np.ndarray  # (B, *obs_shape)
    actions: np.ndarray  # (B, *action_shape)
    rewards: np.ndarray  # (B,)
    next_obs: np.ndarray  # (B, *obs_shape)
    terminated: np.ndarray  # (B,) bool or 0/1
    truncated: np.ndarray  # (B,) bool or 0/1
    n_steps: np.ndarray | None = None  # (B,)

    def __len__(self) -> int:
        return len(self.obs)


def valid_transitions(step: Any) -> Transitions:
    """The real transitions of a vector step (``rlcourse.training.VectorStep``): its rows
    where ``valid`` is True (the others only reset an environment)."""
    valid = step.valid
    return Transitions(step.obs[valid], np.asarray(step.actions)[valid], step.rewards[valid],
                       step.next_obs[valid], step.terminated[valid], step.truncated[valid])


@dataclass(frozen=True)
class ReplaySample:
    """A minibatch of ``B`` transitions as tensors (``torch.from_numpy``: no copies)."""

    obs: torch.Tensor  # (B, *obs_shape), the stored dtype (float32, or uint8 for pixels)
    actions: torch.Tensor  # (B, *action_shape): int64 indices, or float32 for Box actions
    rewards: torch.Tensor  # (B,) float32: r_j, or the n-step sum of discounted rewards
    next_obs: torch.Tensor  # (B, *obs_shape): s_{j+1}, or s_{j+n}
    terminated: torch.Tensor  # (B,) float32, 1.0 where s_{j+1} is terminal
    truncated: torch.Tensor  # (B,) float32, 1.0 where a time limit cut the episode
    n_steps: torch.Tensor  # (B,) float32: steps between obs and next_obs (1 for 1-step)


def _check_capacity(capacity: int) -> None:
    if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity < 1:
        raise ValueError(f"capacity must be a positive integer, got {capacity!r}")


def _rng_state(rng: np.random.Generator) -> dict:
    """The generator's bit-generator state as plain data (ints and strings)."""
    return json.loads(json.dumps(rng.bit_generator.state))


def _check_state_matches(owner: str, expected: dict[str, Any], state: dict[str, Any]) -> None:
    """Raise a ``ValueError`` naming the first setting of ``state`` that differs from the
    memory's own (``expected``): capacity, shapes, dtypes..."""
    if state.get("kind") != owner:
        raise ValueError(f"the saved state is of a {state.get('kind')!r}, not a {owner}")
    for name, mine in expected.items():
        theirs = state.get(name)
        if isinstance(mine, tuple) and isinstance(theirs, list):
            theirs = tuple(theirs)
        if theirs != mine:
            raise ValueError(f"cannot load the saved {owner}: its {name} is {theirs!r}, this "
                             f"one's is {mine!r} (build it with the same arguments)")


def _load_array(owner: str, state: dict[str, Any], name: str, shape: tuple[int, ...],
                dtype: np.dtype) -> np.ndarray:
    values = np.asarray(state[name])
    if values.shape != shape or values.dtype != dtype:
        raise ValueError(f"cannot load the saved {owner}: {name} is {values.dtype} "
                         f"{values.shape}, expected {dtype} {shape}")
    return values


def _check_batch_size(batch_size: int, available: int) -> None:
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    if available == 0:
        raise ValueError("cannot sample from an empty replay memory: add transitions first")


def sample_minibatch(memory: dict[str, np.ndarray], size: int, batch_size: int,
                     rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A uniform minibatch, with replacement, from the filled part of a ring buffer.

    A ring buffer of capacity ``N`` preallocates its arrays, so until it is full only slots
    ``0 .. size-1`` hold transitions (the rest are zeros); once full (``size = N``) every slot
    does, wherever the write position is. One set of indices ``j ~ U{0, ..., size-1}`` is drawn
    and used for every array, so each sampled row is one whole transition.

    Args:
        memory: arrays with the same leading axis ``N`` (``obs (N, *obs_shape)``,
            ``actions (N,)``, ...).
        size: how many slots are filled, ``1 <= size <= N``.
        batch_size: ``B``.
        rng: the generator that draws the indices.

    Returns:
        the same keys, arrays with leading axis ``B``.
    """
    index = rng.integers(0, size, size=batch_size)  # (B,)
    return {name: values[index] for name, values in memory.items()}


class ReplayBuffer:
    """A ring buffer of ``capacity`` transitions with uniform, seeded minibatch sampling.

    Args:
        capacity: ``N``, the most transitions kept.
        obs_shape: shape of one observation, e.g. ``(4,)`` for CartPole.
        obs_dtype: dtype observations are stored in (float32 by default).
        seed: seeds the generator that draws minibatch indices.
        action_shape: shape of one action: ``()`` for a discrete index (the default),
            ``(act_dim,)`` for a continuous action.
        action_dtype: int64 for discrete actions (the default), float32 for continuous ones.
    """

    def __init__(self, capacity: int, obs_shape: tuple[int, ...],
                 obs_dtype: np.dtype | type = np.float32, seed: int = 0,
                 action_shape: tuple[int, ...] = (),
                 action_dtype: np.dtype | type = np.int64) -> None:
        _check_capacity(capacity)
        self.capacity = capacity
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.action_shape = tuple(int(d) for d in action_shape)
        self.obs = np.zeros((capacity, *self.obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros_like(self.obs)
        self.actions = np.zeros((capacity, *self.action_shape), dtype=action_dtype)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.truncated = np.zeros(capacity, dtype=np.float32)
        self.n_steps = np.ones(capacity, dtype=np.float32)
        self.position = 0  # the slot the next transition goes to
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, transitions: Transitions) -> None:
        """Append ``B`` transitions (a batch from a vector env; ``B`` may be 0).

        ``transitions`` holds ``obs`` and ``next_obs`` ``(B, *obs_shape)``, ``actions``
        ``(B, *action_shape)``, ``rewards``, ``terminated``, ``truncated`` and optionally
        ``n_steps`` (default 1), each ``(B,)``.
        """
        obs, next_obs = np.asarray(transitions.obs), transitions.next_obs
        actions, rewards = transitions.actions, transitions.rewards
        terminated, truncated = transitions.terminated, transitions.truncated
        n_steps = transitions.n_steps
        count = len(obs)
        if obs.shape[1:] != self.obs_shape or np.shape(next_obs) != obs.shape:
            raise ValueError(f"obs and next_obs must have shape (B, {self.obs_shape}), got "
                             f"{obs.shape} and {np.shape(next_obs)}")
        if np.shape(actions) != (count, *self.action_shape):
            raise ValueError(f"actions must have shape {(count, *self.action_shape)}, got "
                             f"{np.shape(actions)}")
        for name, values in (("rewards", rewards), ("terminated", terminated),
                             ("truncated", truncated)):
            if np.shape(values) != (count,):
                raise ValueError(f"{name} must have shape ({count},), got {np.shape(values)}")
        if count > self.capacity:
            raise ValueError(f"cannot add {count} transitions at once to a memory of capacity "
                             f"{self.capacity}")
        slots = (self.position + np.arange(count)) % self.capacity
        self.obs[slots] = obs
        self.next_obs[slots] = next_obs
        self.actions[slots] = actions
        self.rewards[slots] = rewards
        self.terminated[slots] = terminated
        self.truncated[slots] = truncated
        self.n_steps[slots] = 1 if n_steps is None else n_steps
        self.position = (self.position + count) % self.capacity
        self.size = min(self.size + count, self.capacity)

    def sample(self, batch_size: int) -> ReplaySample:
        """``batch_size`` transitions drawn uniformly with replacement from the stored ones."""
        _check_batch_size(batch_size, self.size)
        memory = {"obs": self.obs, "actions": self.actions, "rewards": self.rewards,
                  "next_obs": self.next_obs, "terminated": self.terminated,
                  "truncated": self.truncated, "n_steps": self.n_steps}
        batch = sample_minibatch(memory, self.size, batch_size, self.rng)
        return ReplaySample(**{name: torch.from_numpy(values) for name, values in batch.items()})

    def _settings(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "obs_shape": self.obs_shape,
                "obs_dtype": str(self.obs.dtype), "action_shape": self.action_shape,
                "action_dtype": str(self.actions.dtype)}

    _ARRAYS = ("obs", "next_obs", "actions", "rewards", "terminated", "truncated", "n_steps")

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to carry on exactly: the settings, ``position``, ``size``, the
        sampling generator's state and copies of the filled rows of every array."""
        state: dict[str, Any] = {"kind": "ReplayBuffer", **self._settings(),
                                 "position": self.position, "size": self.size,
                                 "rng_state": _rng_state(self.rng)}
        for name in self._ARRAYS:
            state[name] = getattr(self, name)[:self.size].copy()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Load a ``state_dict`` into this buffer, built with the same arguments (a
        ``ValueError`` names the first mismatch: capacity, shapes, dtypes)."""
        _check_state_matches("ReplayBuffer", self._settings(), state)
        size, position = int(state["size"]), int(state["position"])
        if not 0 <= size <= self.capacity or not 0 <= position < self.capacity:
            raise ValueError(f"cannot load the saved ReplayBuffer: size {size} and position "
                             f"{position} do not fit a capacity of {self.capacity}")
        loaded = {name: _load_array("ReplayBuffer", state, name,
                                    (size, *getattr(self, name).shape[1:]),
                                    getattr(self, name).dtype) for name in self._ARRAYS}
        for name, values in loaded.items():
            array = getattr(self, name)
            array[:size] = values
            array[size:] = 1 if name == "n_steps" else 0
        self.size, self.position = size, position
        self.rng.bit_generator.state = state["rng_state"]

    def bytes_per_transition(self) -> float:
        """Memory of the preallocated arrays divided by the capacity."""
        arrays = (self.obs, self.next_obs, self.actions, self.rewards, self.terminated,
                  self.truncated, self.n_steps)
        return sum(a.nbytes for a in arrays) / self.capacity


class FrameStackReplay:
    """Replay for stacked pixel observations that stores every frame once.

    Slot ``i`` holds frame ``x_i`` and, once the agent has acted on it, the transition
    ``(a_i, r_i, terminated_i, truncated_i)``; its states are rebuilt at sampling time:

        s_i = (x_{i-3}, ..., x_i),   s_{i+1} = (x_{i-2}, ..., x_{i+1}),

    where a frame from before the episode's first frame is replaced by that first frame (as
    ``rlcourse.pixels.FrameStack`` pads at reset), so a stack never crosses an episode start.
    An episode of ``T`` steps takes ``T + 1`` slots: the final frame has no action.

    Use: ``add(transitions)`` after every step, with one transition (``B = 1``: one
    environment). A new episode starts by itself at the first transition and after one that
    ended (or whenever ``obs`` does not continue from the last ``next_obs``).

    Args:
        capacity: number of frame slots (about the number of transitions kept).
        frame_shape: ``(H, W)`` of one frame, ``(84, 84)`` for DQN.
        stack: frames per observation, 4 for DQN.
        seed: seeds the generator that draws minibatch indices.
    """

    def __init__(self, capacity: int, frame_shape: tuple[int, int] = (84, 84), stack: int = 4,
                 seed: int = 0) -> None:
        _check_capacity(capacity)
        if not isinstance(stack, int) or stack < 1:
            raise ValueError(f"stack must be a positive integer, got {stack!r}")
        if capacity <= stack:
            raise ValueError(f"capacity ({capacity}) must exceed the stack size ({stack})")
        self.capacity, self.stack = capacity, stack
        self.frame_shape = tuple(int(d) for d in frame_shape)
        self.frames = np.zeros((capacity, *self.frame_shape), dtype=np.uint8)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.truncated = np.zeros(capacity, dtype=np.float32)
        # Which episode a slot's frame belongs to and when it was written (a global counter):
        # together they tell whether slot i-k still holds frame x_{i-k} of the same episode.
        self.episode = np.full(capacity, -1, dtype=np.int64)
        self.written_at = np.full(capacity, -1, dtype=np.int64)
        self.has_transition = np.zeros(capacity, dtype=bool)
        self.current = -1  # slot of the newest frame (the one the agent acts on next)
        self.writes = 0
        self.episodes = 0
        self._ended = False  # the newest frame ended its episode
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return int(self.has_transition.sum())

    def _check_obs(self, obs: np.ndarray, name: str) -> np.ndarray:
        obs = np.asarray(obs)
        expected = (self.stack, *self.frame_shape)
        if obs.shape != expected or obs.dtype != np.uint8:
            raise ValueError(f"{name} must be a uint8 array of shape {expected} (one stacked "
                             f"observation), got {obs.dtype} {obs.shape}")
        return obs

    def _write_frame(self, frame: np.ndarray) -> None:
        slot = self.writes % self.capacity
        self.frames[slot] = frame
        self.episode[slot] = self.episodes
        self.written_at[slot] = self.writes
        self.has_transition[slot] = False  # the old transition here lost its frame
        self.current = slot
        self.writes += 1

    def start_episode(self, obs: np.ndarray) -> None:
        """Store the first frame of a new episode: the newest frame of the reset stack ``obs``
        ``(stack, H, W)`` uint8."""
        obs = self._check_obs(obs, "obs")
        self.episodes += 1
        self._ended = False
        self._write_frame(obs[-1])

    def add(self, transitions: Transitions) -> None:
        """Record one step: ``obs`` and ``next_obs`` are stacks ``(1, stack, H, W)`` uint8;
        only the newest frame of ``next_obs`` is stored (and of ``obs`` at an episode start)."""
        if len(transitions) != 1:
            raise ValueError(f"FrameStackReplay takes one transition at a time (one "
                             f"environment), got {len(transitions)}")
        obs = self._check_obs(transitions.obs[0], "obs")
        continues = (self.current >= 0 and not self._ended
                     and np.array_equal(obs[-1], self.frames[self.current]))
        if not continues:
            self.start_episode(obs)
        self._record(int(np.asarray(transitions.actions).reshape(-1)[0]),
                     float(transitions.rewards[0]), transitions.next_obs[0],
                     bool(transitions.terminated[0]), bool(transitions.truncated[0]))

    def _record(self, action: int, reward: float, next_obs: np.ndarray, terminated: bool,
                truncated: bool) -> None:
        """Record the step taken from the newest frame: ``next_obs`` is the stack
        ``(stack, H, W)`` the environment returned; only its newest frame is stored."""
        if self.current < 0:
            raise RuntimeError("start_episode(obs) must come before the first step")
        next_obs = self._check_obs(next_obs, "next_obs")
        self._ended = terminated or truncated
        slot = self.current
        self.actions[slot] = action
        self.rewards[slot] = reward
        self.terminated[slot] = float(terminated)
        self.truncated[slot] = float(truncated)
        self._write_frame(next_obs[-1])
        self.has_transition[slot] = True  # after the write: it may not be overwritten now

    def stack_indices(self, slots: np.ndarray) -> np.ndarray:
        """Slot indices ``(B, stack)`` of the frames of ``s_i`` for each slot ``i`` in ``slots``,
        oldest first, repeating the episode's first frame where the stack would cross it."""
        slots = np.asarray(slots, dtype=np.int64)
        offsets = np.arange(self.stack - 1, -1, -1)  # stack-1, ..., 1, 0
        candidates = (slots[:, None] - offsets[None, :]) % self.capacity
        same_frame = ((self.episode[candidates] == self.episode[slots][:, None])
                      & (self.written_at[candidates]
                         == self.written_at[slots][:, None] - offsets[None, :]))
        # Walk from the newest frame back: where a frame is not this episode's, repeat the
        # oldest valid one (validity only ever shrinks going back, so this is the first frame).
        for k in range(self.stack - 2, -1, -1):
            candidates[:, k] = np.where(same_frame[:, k], candidates[:, k], candidates[:, k + 1])
        return candidates

    def sample(self, batch_size: int) -> ReplaySample:
        """``batch_size`` transitions drawn uniformly with replacement; states ``(B, stack, H,
        W)`` uint8 rebuilt from the frames."""
        valid = np.flatnonzero(self.has_transition)
        _check_batch_size(batch_size, len(valid))
        slots = valid[self.rng.integers(0, len(valid), size=batch_size)]
        next_slots = (slots + 1) % self.capacity
        return ReplaySample(
            obs=torch.from_numpy(self.frames[self.stack_indices(slots)]),
            actions=torch.from_numpy(self.actions[slots]),
            rewards=torch.from_numpy(self.rewards[slots]),
            next_obs=torch.from_numpy(self.frames[self.stack_indices(next_slots)]),
            terminated=torch.from_numpy(self.terminated[slots]),
            truncated=torch.from_numpy(self.truncated[slots]),
            n_steps=torch.ones(batch_size),
        )

    def _settings(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "frame_shape": self.frame_shape, "stack": self.stack}

    _ARRAYS = ("frames", "actions", "rewards", "terminated", "truncated", "episode",
               "written_at", "has_transition")

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to carry on exactly: the settings, the counters, the sampling
        generator's state and copies of the written slots of the frame ring and of its
        episode bookkeeping."""
        filled = min(self.writes, self.capacity)  # slots are written in order from 0
        state: dict[str, Any] = {"kind": "FrameStackReplay", **self._settings(),
                                 "current": self.current, "writes": self.writes,
                                 "episodes": self.episodes, "ended": self._ended,
                                 "rng_state": _rng_state(self.rng)}
        for name in self._ARRAYS:
            state[name] = getattr(self, name)[:filled].copy()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Load a ``state_dict`` into this memory, built with the same arguments (a
        ``ValueError`` names the first mismatch: capacity, frame shape, stack)."""
        _check_state_matches("FrameStackReplay", self._settings(), state)
        writes = int(state["writes"])
        if writes < 0:
            raise ValueError(f"cannot load the saved FrameStackReplay: writes is {writes}")
        filled = min(writes, self.capacity)
        loaded = {name: _load_array("FrameStackReplay", state, name,
                                    (filled, *getattr(self, name).shape[1:]),
                                    getattr(self, name).dtype) for name in self._ARRAYS}
        unwritten = {"episode": -1, "written_at": -1}  # as __init__ leaves them; others 0
        for name, values in loaded.items():
            array = getattr(self, name)
            array[:filled] = values
            array[filled:] = unwritten.get(name, 0)
        self.current, self.writes = int(state["current"]), writes
        self.episodes, self._ended = int(state["episodes"]), bool(state["ended"])
        self.rng.bit_generator.state = state["rng_state"]

    def bytes_per_transition(self) -> float:
        """Memory of the preallocated arrays divided by the capacity: about one frame
        (``H * W`` bytes) plus a few dozen bytes of bookkeeping."""
        arrays = (self.frames, self.actions, self.rewards, self.terminated, self.truncated,
                  self.episode, self.written_at, self.has_transition)
        return sum(a.nbytes for a in arrays) / self.capacity


class NStepAccumulator:
    """Turns the 1-step transitions of ``num_envs`` lockstep environments into n-step ones.

    For each environment it keeps the last ``n`` steps; once ``n`` are pending, the oldest
    becomes

        (s_t, a_t, G = sum_{k=0}^{m-1} gamma^k r_{t+k}, s_{t+m}, terminated, truncated, m)

    with ``m = n``. When an episode ends every pending step is emitted with a shorter ``m``
    (ending at the final observation), so n-step targets never reach into the next episode.
    The DQN target is then ``G + gamma^m (1 - terminated) max_a Q'(s_{t+m}, a)``.
    """

    def __init__(self, n: int, gamma: float, num_envs: int) -> None:
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
        self.n, self.gamma = n, gamma
        self.pending: list[list[tuple]] = [[] for _ in range(num_envs)]

    def state_dict(self) -> dict[str, Any]:
        """``n``, ``gamma`` and, per environment ``i``, copies of its pending steps as arrays
        ``pending_obs_i`` ``(k, *obs_shape)``, ``pending_actions_i`` and ``pending_rewards_i``
        (float64, the exact Python floats)."""
        state: dict[str, Any] = {"kind": "NStepAccumulator", "n": self.n, "gamma": self.gamma,
                                 "num_envs": len(self.pending)}
        for env, queue in enumerate(self.pending):
            state[f"pending_obs_{env}"] = (np.stack([np.array(q[0]) for q in queue])
                                           if queue else np.zeros(0))
            state[f"pending_actions_{env}"] = (np.stack([np.array(q[1]) for q in queue])
                                               if queue else np.zeros(0))
            state[f"pending_rewards_{env}"] = np.array([q[2] for q in queue], dtype=np.float64)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Load a ``state_dict`` into an accumulator with the same ``n``, ``gamma`` and
        ``num_envs`` (a ``ValueError`` names the mismatch)."""
        _check_state_matches("NStepAccumulator", {"n": self.n, "gamma": self.gamma,
                                                  "num_envs": len(self.pending)}, state)
        pending: list[list[tuple]] = []
        for env in range(len(self.pending)):
            obs = np.asarray(state[f"pending_obs_{env}"])
            actions = np.asarray(state[f"pending_actions_{env}"])
            rewards = np.asarray(state[f"pending_rewards_{env}"], dtype=np.float64)
            if not len(obs) == len(actions) == len(rewards) or len(rewards) > self.n:
                raise ValueError(f"cannot load the saved NStepAccumulator: environment {env} "
                                 f"has {len(obs)} observations, {len(actions)} actions and "
                                 f"{len(rewards)} rewards pending (n = {self.n})")
            pending.append([(obs[k].copy(), actions[k].copy() if actions.ndim > 1
                             else actions[k], float(rewards[k])) for k in range(len(rewards))])
        self.pending = pending

    def add(self, step: Any) -> Transitions | None:
        """Take one vector step (a ``rlcourse.training.VectorStep``: arrays ``(num_envs, ...)``
        whose ``valid`` masks out the steps that only reset an environment) and return the
        n-step transitions it finished, or None."""
        obs, actions, rewards, next_obs = step.obs, step.actions, step.rewards, step.next_obs
        terminated, truncated, valid = step.terminated, step.truncated, step.valid
        finished = []
        for env in np.flatnonzero(valid):
            queue = self.pending[env]
            queue.append((obs[env], actions[env], float(rewards[env])))
            ended = bool(terminated[env] or truncated[env])
            if len(queue) < self.n and not ended:
                continue
            emit = queue if ended else queue[:1]
            for first in range(len(emit)):
                steps = queue[first:]
                discounted = sum(self.gamma**k * pending[2] for k, pending in enumerate(steps))
                finished.append((steps[0][0], steps[0][1], discounted, next_obs[env],
                                 bool(terminated[env]) if ended else False,
                                 bool(truncated[env]) if ended else False, len(steps)))
            self.pending[env] = [] if ended else queue[1:]
        if not finished:
            return None
        columns = list(zip(*finished, strict=True))
        return Transitions(obs=np.stack(columns[0]), actions=np.asarray(columns[1]),
                           rewards=np.asarray(columns[2], dtype=np.float32),
                           next_obs=np.stack(columns[3]),
                           terminated=np.asarray(columns[4], dtype=np.float32),
                           truncated=np.asarray(columns[5], dtype=np.float32),
                           n_steps=np.asarray(columns[6], dtype=np.float32))


Memory = ReplayBuffer | FrameStackReplay | NStepAccumulator

_META = "__meta__"


def save_memory(path: str | os.PathLike, memory: Memory) -> None:
    """Write ``memory.state_dict()`` to ``path`` as a compressed ``.npz`` (its arrays, and its
    plain values as JSON), atomically: into a temporary file in the same folder, then
    ``os.replace``, so a run killed while saving leaves the previous file whole."""
    state = memory.state_dict()
    arrays = {name: value for name, value in state.items() if isinstance(value, np.ndarray)}
    meta = {name: value for name, value in state.items() if name not in arrays}
    if _META in arrays:
        raise ValueError(f"a memory's state may not have an array named {_META}")
    arrays[_META] = np.array(json.dumps(meta))
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    handle, temporary = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=folder)
    try:
        with os.fdopen(handle, "wb") as file:
            np.savez_compressed(file, **arrays)  # type: ignore[arg-type]
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


def load_memory(path: str | os.PathLike, memory: Memory) -> None:
    """Load into ``memory`` (built with the same arguments) the state ``save_memory`` wrote to
    ``path``. Raises a ``ValueError`` naming the file if it is truncated or corrupt, and one
    naming the mismatch if it holds another kind or size of memory."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            state: dict[str, Any] = {name: archive[name] for name in archive.files}
        meta = json.loads(str(state.pop(_META)))
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as error:
        raise ValueError(f"cannot read the replay memory file {path}: it is truncated or "
                         f"corrupt ({type(error).__name__}: {error})") from error
    state.update(meta)
    memory.load_state_dict(state)
