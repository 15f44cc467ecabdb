"""A training's resumable state: what ``rlcourse train --resume DIR`` continues from.

Every ``checkpoint_minutes`` a training session (``rlcourse.training.TrainingSession``) takes a
snapshot of everything its next step depends on: the networks and their targets, the optimisers
and schedules, the counters, the exploration state, keep-best's record, the logs, the random
states of Python, NumPy, torch and every environment copy, and (``save_replay``) the replay
memory. The run directory keeps it in two files, each written atomically:

* ``resume.pt``: the state (``torch.save``; NumPy arrays are stored as tensors and bit
  generators' states as plain data, so it loads with ``weights_only=True``);
* ``resume-replay.npz``: the replay memory, compressed (``rlcourse.replay.save_memory``), with
  the step it belongs to.

The state written before is kept as ``resume.prev.pt`` (and its memory as
``resume-replay.prev.npz``), so a state file cut short by a crash loses nothing: the error names
the file and the previous state is still there.
"""

from __future__ import annotations

import io
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

FORMAT = 1
"""The version of the resumable state; a state of another version is refused."""
STATE_FILE = "resume.pt"
PREVIOUS_STATE_FILE = "resume.prev.pt"
REPLAY_FILE = "resume-replay.npz"
PREVIOUS_REPLAY_FILE = "resume-replay.prev.npz"
RESUME_FILES = (STATE_FILE, PREVIOUS_STATE_FILE, REPLAY_FILE, PREVIOUS_REPLAY_FILE)
"""What a run directory holds to be resumed (a shipped agent does not carry these)."""

_NUMPY = "__numpy__"


class ResumeError(ValueError):
    """A run cannot be resumed as asked: the message says what is wrong and what is accepted;
    nothing in the run directory was changed."""


def to_saveable(value: Any) -> Any:
    """``value`` with every NumPy array (and NumPy scalar) replaced by a tensor marked as one,
    so that ``torch.load(weights_only=True)`` reads it back; tuples become lists."""
    if isinstance(value, np.ndarray):
        return {_NUMPY: torch.from_numpy(np.ascontiguousarray(value).copy())}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {key: to_saveable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_saveable(item) for item in value]
    return value


def from_saveable(value: Any) -> Any:
    """The inverse of ``to_saveable`` (tuples come back as lists)."""
    if isinstance(value, dict):
        if set(value) == {_NUMPY}:
            return value[_NUMPY].numpy().copy()
        return {key: from_saveable(item) for key, item in value.items()}
    if isinstance(value, list):
        return [from_saveable(item) for item in value]
    return value


def global_random_states() -> dict[str, Any]:
    """The states of Python's, NumPy's legacy and torch's global generators."""
    version, internal, gauss = random.getstate()
    return {"python": [version, list(internal), gauss],
            "numpy": list(np.random.get_state(legacy=True)),  # noqa: NPY002
            "torch": torch.get_rng_state()}


def set_global_random_states(states: dict[str, Any]) -> None:
    """Put back what ``global_random_states`` returned (after ``from_saveable``)."""
    version, internal, gauss = states["python"]
    random.setstate((version, tuple(internal), gauss))
    name, keys, position, has_gauss, cached = states["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), int(position),  # noqa: NPY002
                         int(has_gauss), float(cached)))
    torch.set_rng_state(states["torch"])


def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """A NumPy ``Generator``'s bit-generator state (plain data)."""
    return dict(rng.bit_generator.state)


def set_generator_state(rng: np.random.Generator, state: dict[str, Any]) -> None:
    """Put a saved bit-generator state back into ``rng`` (the same object keeps being used)."""
    rng.bit_generator.state = state


def write_state(run_dir: str | os.PathLike, state: dict[str, Any]) -> None:
    """Write ``state`` as ``resume.pt`` in ``run_dir``, keeping the one before as
    ``resume.prev.pt``: the new file is written whole under another name first, so at every
    moment at least one complete state is on disk."""
    from rlcourse.checkpoints import atomic_write_bytes

    run_dir = Path(run_dir)
    current, previous = run_dir / STATE_FILE, run_dir / PREVIOUS_STATE_FILE
    fresh = run_dir / f".{STATE_FILE}.new"
    buffer = io.BytesIO()
    torch.save(to_saveable(state), buffer)
    atomic_write_bytes(fresh, buffer.getvalue())
    if current.exists():
        os.replace(current, previous)
    os.replace(fresh, current)


def read_state(run_dir: str | os.PathLike) -> dict[str, Any]:
    """The state saved in ``run_dir/resume.pt``; a ``ResumeError`` naming the file when there
    is none or it cannot be read (the previous state, if any, is named too and left alone)."""
    run_dir = Path(run_dir)
    path = run_dir / STATE_FILE
    previous = run_dir / PREVIOUS_STATE_FILE
    kept = (f"; the state saved before it is kept in {previous} (move it to {path} to resume "
            "from there)" if previous.is_file() else "")
    if not path.is_file():
        raise ResumeError(f"{run_dir} holds no resumable state ({STATE_FILE}): only a run "
                          "trained by this version of rlcourse train, which writes one every "
                          f"checkpoint_minutes, can be resumed{kept}")
    try:
        state = torch.load(path, weights_only=True)
    except Exception as error:  # noqa: BLE001  (a truncated or corrupt file, whatever the cause)
        raise ResumeError(f"{path} is corrupt or cut short ({type(error).__name__}); it was "
                          f"not changed{kept}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else None
        raise ResumeError(f"{path} is a resumable state of format {found!r}; this version of "
                          f"rlcourse resumes format {FORMAT} only{kept}")
    return from_saveable(state)
