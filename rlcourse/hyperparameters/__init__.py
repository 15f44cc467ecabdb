"""The tuned hyperparameters of every algorithm, as plain data (in the manner of RL Zoo's files).

One module per algorithm, ``rlcourse/hyperparameters/<algo>.py``, holds ``TUNED``: for each
environment id a ``Tuned`` entry with

* ``settings``: what ``rlcourse.algos.<algo>.DEFAULTS[env_id]`` is (anything not listed keeps
  the config dataclass's default; ``--set key=value`` overrides any of them);
* ``command``: the command recorded in the ``config.json`` of the run directory that shows the
  settings at work (``agent``), or, where no run is shipped, a command that uses them;
* ``result``: what was measured, as the course's notes give it, or "not measured";
* ``agent``: that run directory, or None;
* ``notes``: how the settings were found: the runs tried and what they scored.

``defaults(algo)`` gives the settings alone, which is what each algorithm module's ``DEFAULTS``
is; ``tuned(algo)`` the whole entries (``python -m rlcourse.tools.results`` writes them into
RESULTS.md).
"""

from __future__ import annotations

import copy
import importlib
from dataclasses import dataclass
from typing import Any

MODULES: dict[str, str] = {"reinforce": "reinforce", "dqn": "dqn", "a2c": "a2c",
                           "actor-critic": "actor_critic", "ppo": "ppo", "a3c": "a3c",
                           "ddpg": "ddpg", "td3": "td3"}
"""Each algorithm's name on the command line, and its module here (the same as in ``algos/``)."""


@dataclass(frozen=True)
class Tuned:
    """One algorithm's tuned settings for one environment, and where they come from."""

    settings: dict[str, Any]
    command: str
    result: str
    agent: str | None = None
    notes: str = ""


def tuned(algo: str) -> dict[str, Tuned]:
    """``TUNED`` of ``algo``'s module: environment id to ``Tuned``."""
    if algo not in MODULES:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of: {', '.join(MODULES)}")
    return importlib.import_module(f"{__name__}.{MODULES[algo]}").TUNED


def defaults(algo: str) -> dict[str, dict[str, Any]]:
    """Environment id to settings (fresh copies): an algorithm module's ``DEFAULTS``."""
    return {env_id: copy.deepcopy(entry.settings) for env_id, entry in tuned(algo).items()}


__all__ = ["MODULES", "Tuned", "defaults", "tuned"]
