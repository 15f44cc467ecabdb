"""Checkpoints are atomic and load safely."""

import os

import pytest
import torch

from rlcourse.checkpoints import atomic_write_bytes, load_checkpoint, save_checkpoint


def test_round_trip(tmp_path):
    payload = {"weights": torch.arange(3.0), "spec": {"kind": "categorical", "sizes": [4, 2]}}
    save_checkpoint(tmp_path / "model.pt", payload)
    loaded = load_checkpoint(tmp_path / "model.pt")
    torch.testing.assert_close(loaded["weights"], payload["weights"])
    assert loaded["spec"] == payload["spec"]
    assert os.listdir(tmp_path) == ["model.pt"]  # no temporary file left behind


def test_a_failed_write_keeps_the_old_checkpoint(tmp_path):
    path = tmp_path / "model.pt"
    save_checkpoint(path, {"version": 1})

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("cannot save this")

    with pytest.raises(RuntimeError):
        save_checkpoint(path, {"version": 2, "bad": Unpicklable()})
    assert load_checkpoint(path) == {"version": 1}
    assert os.listdir(tmp_path) == ["model.pt"]


class ArbitraryObject:
    """Unpickling this would run code from the file's author: weights_only refuses it."""


def test_unsafe_pickles_are_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"object": ArbitraryObject()}, path)
    with pytest.raises(ValueError, match="not a readable rlcourse checkpoint"):
        load_checkpoint(path)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nothing.pt")


def test_atomic_write_bytes_gives_normal_permissions(tmp_path):
    atomic_write_bytes(tmp_path / "a.txt", b"hello")
    assert (tmp_path / "a.txt").read_bytes() == b"hello"
    assert (tmp_path / "a.txt").stat().st_mode & 0o044  # readable by others, as usual
