"""Seeding: the same seed gives the same numbers on the same machine."""

from __future__ import annotations

import random

import numpy as np
import torch


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python's, NumPy's and PyTorch's global generators and return a fresh NumPy Generator.

    Environments are seeded separately, through ``env.reset(seed=...)``.
    """
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002  (legacy global generator, still used by some code)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)
