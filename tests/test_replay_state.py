"""Saving and restoring the replay memories exactly (issue #39): ``state_dict`` /
``load_state_dict`` and ``save_memory`` / ``load_memory`` in ``rlcourse.replay``."""

from __future__ import annotations

import os

import numpy as np
import pytest

from rlcourse.replay import (
    FrameStackReplay,
    NStepAccumulator,
    ReplayBuffer,
    Transitions,
    load_memory,
    save_memory,
)
from rlcourse.training import VectorStep


def _random_transitions(rng, count, obs_shape=(3,), action_shape=()):
    dtype = np.float32 if action_shape else np.int64
    actions = (rng.normal(size=(count, *action_shape)).astype(dtype) if action_shape
               else rng.integers(0, 4, size=count))
    return Transitions(rng.normal(size=(count, *obs_shape)).astype(np.float32), actions,
                       rng.normal(size=count).astype(np.float32),
                       rng.normal(size=(count, *obs_shape)).astype(np.float32),
                       rng.random(count) < 0.1, rng.random(count) < 0.05,
                       rng.integers(1, 4, size=count).astype(np.float32))


def _assert_same_minibatches(a, b, batches=5, batch_size=16):
    for _ in range(batches):
        left, right = a.sample(batch_size), b.sample(batch_size)
        for name in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated",
                     "n_steps"):
            x, y = getattr(left, name), getattr(right, name)
            assert x.dtype == y.dtype and x.shape == y.shape
            assert np.array_equal(x.numpy(), y.numpy()), name


@pytest.mark.parametrize(("added", "action_shape"), [(37, ()), (130, ()), (130, (2,))],
                         ids=["partly-filled", "wrapped", "continuous-wrapped"])
def test_replay_buffer_round_trips_through_a_file(tmp_path, added, action_shape):
    rng = np.random.default_rng(0)
    kwargs = {"action_shape": action_shape,
              "action_dtype": np.float32 if action_shape else np.int64}
    buffer = ReplayBuffer(50, (3,), seed=4, **kwargs)
    for _ in range(added // 10):
        buffer.add(_random_transitions(rng, 10, action_shape=action_shape))
    buffer.add(_random_transitions(rng, added % 10, action_shape=action_shape))
    buffer.sample(8)  # the generator has moved on from its seed
    path = tmp_path / "replay.npz"
    save_memory(path, buffer)
    assert [p.name for p in tmp_path.iterdir()] == ["replay.npz"]  # no temporary file left
    restored = ReplayBuffer(50, (3,), seed=99, **kwargs)
    load_memory(path, restored)
    assert (restored.size, restored.position) == (buffer.size, buffer.position)
    _assert_same_minibatches(buffer, restored)
    more = _random_transitions(rng, 7, action_shape=action_shape)  # and they go on alike
    buffer.add(more)
    restored.add(more)
    _assert_same_minibatches(buffer, restored)


def test_replay_buffer_refuses_another_capacity_shape_or_dtype():
    buffer = ReplayBuffer(20, (3,))
    buffer.add(_random_transitions(np.random.default_rng(0), 5))
    state = buffer.state_dict()
    for other, setting in ((ReplayBuffer(30, (3,)), "capacity"),
                           (ReplayBuffer(20, (4,)), "obs_shape"),
                           (ReplayBuffer(20, (3,), obs_dtype=np.uint8), "obs_dtype"),
                           (ReplayBuffer(20, (3,), action_shape=(2,)), "action_shape"),
                           (FrameStackReplay(20, (2, 2)), "ReplayBuffer")):
        with pytest.raises(ValueError, match=setting):
            other.load_state_dict(state)


def _frame_episodes(memory, rng, steps, frame_shape=(6, 5)):
    """Play random pixel episodes of 3 to 9 steps into ``memory`` through ``add``."""
    stack = memory.stack
    obs = rng.integers(0, 255, size=(stack, *frame_shape), dtype=np.uint8)
    left = int(rng.integers(3, 10))
    for _ in range(steps):
        frame = rng.integers(0, 255, size=(1, *frame_shape), dtype=np.uint8)
        next_obs = np.concatenate([obs[1:], frame])
        left -= 1
        terminated = left == 0 and rng.random() < 0.5
        truncated = left == 0 and not terminated
        memory.add(Transitions(obs[None], np.array([rng.integers(0, 4)]),
                               np.array([rng.normal()], dtype=np.float32), next_obs[None],
                               np.array([terminated]), np.array([truncated])))
        obs = next_obs
        if left == 0:
            obs = rng.integers(0, 255, size=(stack, *frame_shape), dtype=np.uint8)
            left = int(rng.integers(3, 10))


@pytest.mark.parametrize("steps", [25, 140], ids=["partly-filled", "wrapped"])
def test_frame_stack_replay_round_trips_through_a_file(tmp_path, steps):
    rng = np.random.default_rng(1)
    memory = FrameStackReplay(60, (6, 5), stack=4, seed=3)
    _frame_episodes(memory, rng, steps)
    path = tmp_path / "frames.npz"
    save_memory(path, memory)
    restored = FrameStackReplay(60, (6, 5), stack=4, seed=0)
    load_memory(path, restored)
    _assert_same_minibatches(memory, restored)
    state = np.random.default_rng(5).bit_generator.state  # the same further episodes
    for target in (memory, restored):
        further = np.random.default_rng(5)
        further.bit_generator.state = state
        _frame_episodes(target, further, 30)
    _assert_same_minibatches(memory, restored)
    with pytest.raises(ValueError, match="stack"):
        FrameStackReplay(60, (6, 5), stack=3).load_state_dict(memory.state_dict())


def _vector_steps(rng, count, num_envs=3):
    steps = []
    for _ in range(count):
        ended = rng.random(num_envs) < 0.15
        steps.append(VectorStep(rng.normal(size=(num_envs, 2)).astype(np.float32),
                                rng.integers(0, 3, size=num_envs),
                                rng.normal(size=num_envs).astype(np.float32),
                                rng.normal(size=(num_envs, 2)).astype(np.float32),
                                ended & (rng.random(num_envs) < 0.5),
                                ended & (rng.random(num_envs) >= 0.5),
                                rng.random(num_envs) < 0.9))
    return steps


def test_n_step_accumulator_mid_episode_gives_the_same_transitions(tmp_path):
    rng = np.random.default_rng(2)
    accumulator = NStepAccumulator(n=4, gamma=0.97, num_envs=3)
    for step in _vector_steps(rng, 9):
        accumulator.add(step)
    assert any(accumulator.pending)  # mid-episode
    path = tmp_path / "nstep.npz"
    save_memory(path, accumulator)
    restored = NStepAccumulator(n=4, gamma=0.97, num_envs=3)
    load_memory(path, restored)
    for step in _vector_steps(rng, 30):
        mine, theirs = accumulator.add(step), restored.add(step)
        assert (mine is None) == (theirs is None)
        if mine is not None:
            for name in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated",
                         "n_steps"):
                x, y = getattr(mine, name), getattr(theirs, name)
                assert x.dtype == y.dtype and np.array_equal(x, y), name
    with pytest.raises(ValueError, match="gamma"):
        NStepAccumulator(n=4, gamma=0.9, num_envs=3).load_state_dict(accumulator.state_dict())


def test_a_truncated_or_corrupt_file_is_named_in_the_error(tmp_path):
    buffer = ReplayBuffer(40, (3,))
    buffer.add(_random_transitions(np.random.default_rng(0), 30))
    path = tmp_path / "replay.npz"
    save_memory(path, buffer)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="replay.npz.*truncated or corrupt"):
        load_memory(path, ReplayBuffer(40, (3,)))
    path.write_bytes(b"not an npz at all")
    with pytest.raises(ValueError, match="replay.npz"):
        load_memory(path, ReplayBuffer(40, (3,)))


def test_saving_replaces_the_old_file_atomically(tmp_path, monkeypatch):
    buffer = ReplayBuffer(10, (3,))
    path = tmp_path / "replay.npz"
    save_memory(path, buffer)
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", fail)
    buffer.add(_random_transitions(np.random.default_rng(0), 5))
    with pytest.raises(OSError, match="disk full"):
        save_memory(path, buffer)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["replay.npz"]
