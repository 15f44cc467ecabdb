"""Quick mode: one switch that scales every training budget down so CI runs fast.

Set ``RLCOURSE_QUICK=1`` in the environment. Full mode (the default) is what students run.
"""

from __future__ import annotations

import os

QUICK_ENV_VAR = "RLCOURSE_QUICK"


def is_quick() -> bool:
    """True when ``RLCOURSE_QUICK`` is set to a true value (``1``, ``true``, ``yes``, ``on``)."""
    return os.environ.get(QUICK_ENV_VAR, "").strip().lower() in {"1", "true", "yes", "on"}


def budget(full: int, quick: int) -> int:
    """Return ``quick`` in quick mode and ``full`` otherwise.

    Notebooks and the CLI call this for every training budget (steps, episodes, runs), so that
    the quick value is written next to the full one where a reader can see both.
    """
    if full < 0 or quick < 0:
        raise ValueError(f"budgets must be non-negative, got full={full}, quick={quick}")
    return quick if is_quick() else full
