"""Checkpoints: written atomically, loaded safely.

A checkpoint is a dict of tensors and plain data (str, int, float, bool, lists, dicts), so
``torch.load(..., weights_only=True)`` can read it without running any pickled code.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import torch


def _readable_like_a_normal_file(fd: int) -> None:
    # mkstemp creates 0600 files; a run directory's files should get the usual permissions.
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the new one.

    The bytes go to a temporary file in the same folder, are flushed to disk, and then the
    temporary file is renamed over ``path`` (``os.replace`` is atomic on POSIX and Windows).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        _readable_like_a_normal_file(fd)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Save ``payload`` (tensors and plain data) atomically with ``torch.save``.

    The payload is serialised in memory first, so a failure while pickling leaves the old file
    untouched.
    """
    if not isinstance(payload, dict):
        raise TypeError(f"a checkpoint payload must be a dict, got {type(payload).__name__}")
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def _network_states(payload: dict[str, Any]) -> list[dict[str, Any]]:
    networks = payload.get("networks")
    if not isinstance(networks, dict):
        return []
    return [entry["state"] for entry in networks.values()
            if isinstance(entry, dict) and isinstance(entry.get("state"), dict)]


def with_half_precision_weights(payload: dict[str, Any]) -> dict[str, Any]:
    """A copy of the checkpoint whose networks' float32 tensors are stored as float16.

    Half the bytes on disk; ``load_checkpoint`` turns them back into float32, so every loader
    works unchanged. Each weight ``w`` becomes ``fp32(fp16(w))``: a relative rounding of at
    most 2^-11, which may or may not change what a greedy policy does, so a shipped agent is
    halved only where its test episodes come out the same (``rlcourse.tools.half_precision``).
    Other tensors (e.g. running statistics in float64) and plain data are kept as they are.
    """
    if not isinstance(payload, dict) or "networks" not in payload:
        raise ValueError("expected a checkpoint of the shape {'algo', 'config', 'networks': "
                         "{name: {'spec', 'state'}}}")
    halved = dict(payload)
    halved["networks"] = {
        name: {**entry, "state": {key: value.half() if isinstance(value, torch.Tensor)
                                  and value.dtype == torch.float32 else value
                                  for key, value in entry["state"].items()}}
        for name, entry in payload["networks"].items()}
    return halved


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; a clear error if it is missing or unsafe.

    Weights stored in half precision (``with_half_precision_weights``) come back as float32.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}: expected a model.pt written by training")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for corrupt or unsafe files
        raise ValueError(
            f"{path} is not a readable rlcourse checkpoint ({type(error).__name__}: {error}); "
            "checkpoints hold only tensors and plain data"
        ) from None
    if not isinstance(payload, dict):
        raise ValueError(f"{path} holds a {type(payload).__name__}, expected a checkpoint dict")
    for state in _network_states(payload):
        for key, value in state.items():
            if isinstance(value, torch.Tensor) and value.dtype == torch.float16:
                state[key] = value.float()
    return payload
