"""Thread settings for tiny tensors."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Run the block (or, as a decorator, the function) with ``torch.set_num_threads(count)``,
    then restore the previous setting.

    Experiments on tiny tensors (tabular methods vectorised over runs) gain nothing from more
    threads but pay for their synchronisation: on a busy 2-core machine that made them several
    times slower.
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
