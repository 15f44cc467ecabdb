"""Reproductions of published figures and tables, run with this package's code.

Each reproduction is a function ``run(quick, out_dir) -> dict`` returning plain data (our
numbers beside the published ones) and, when ``out_dir`` is given, writing its figure there.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

AGENTS_DIR = Path(__file__).resolve().parents[2] / "notebooks" / "agents"
"""Where the shipped run directories that the tables test live."""


def agent_dir(algo: str, env_id: str, root: Path | None = None) -> Path:
    """The shipped run directory of ``algo`` on ``env_id``: ``root / "ALGO-ENV"`` (``root``
    defaults to ``AGENTS_DIR``), with ``ENV`` the id without its ``rlcourse/`` prefix
    (``a3c-BipedalWalkerDiscrete-v0``)."""
    return (root or AGENTS_DIR) / f"{algo}-{env_id.split('/')[-1]}"


@dataclass(frozen=True)
class Reproduction:
    """A published figure or table and the function that regenerates it."""

    id: str
    title: str
    module: str
    function: str
    formatter: str | None = None
    """A function of the same module that renders the results as a table for people."""
    agents: str | None = None
    """A function of the same module listing the run directories of the trained agents the
    reproduction reads (``rlcourse reproduce ID --train`` retrains them)."""
    options: tuple[str, ...] = ()
    """Keyword arguments of the runner besides ``quick`` and ``out_dir`` (the command line's
    ``--env``, ``--seeds``, ... of the same names)."""

    def runner(self) -> Callable[..., dict[str, Any]]:
        """The ``run(quick: bool, out_dir: Path | None) -> dict`` function."""
        return getattr(importlib.import_module(self.module), self.function)

    def format(self, results: dict[str, Any]) -> str | None:
        """The results as a table, or None where the reproduction has no formatter."""
        if self.formatter is None:
            return None
        return getattr(importlib.import_module(self.module), self.formatter)(results)

    def agent_dirs(self) -> list[Path]:
        """The run directories of the agents it tests; empty where it trains nothing."""
        if self.agents is None:
            return []
        return list(getattr(importlib.import_module(self.module), self.agents)())


REPRODUCTIONS: dict[str, Reproduction] = {
    r.id: r for r in [
        Reproduction("sutton-barto-13.1",
                     "Sutton & Barto Figure 13.1: REINFORCE on the short corridor",
                     "rlcourse.reproduce.sutton_barto", "figure_13_1"),
        Reproduction("sutton-barto-13.2",
                     "Sutton & Barto Figure 13.2: REINFORCE with and without a baseline",
                     "rlcourse.reproduce.sutton_barto", "figure_13_2"),
        # lesson 04
        Reproduction("sutton-barto-7.2",
                     "Sutton & Barto Figure 7.2: n-step TD on the 19-state random walk",
                     "rlcourse.reproduce.sutton_barto_7_2", "figure_7_2"),
        # lesson 08
        Reproduction("racetrack-table-iv",
                     "Racetrack paper Table IV: test reward with 0, 3 and 8 other vehicles",
                     "rlcourse.reproduce.racetrack", "table_iv", "format_table", "agent_dirs"),
        # lesson 09
        Reproduction("comparison-table-1",
                     "DQN/A3C/DDPG comparison report Table 1: max / mean / std over 100 test "
                     "episodes",
                     "rlcourse.reproduce.comparison", "table_1", "format_table", "agent_dirs",
                     options=("cells",)),
        Reproduction("learning-curves",
                     "Every algorithm on one environment with the same seeds: learning curves "
                     "and 100-episode tests (--env, --seeds, --algos, --out)",
                     "rlcourse.reproduce.learning_curves", "learning_curves", "format_summary",
                     options=("env", "seeds", "algos", "episodes", "slim")),
    ]
}


def get_reproduction(reproduction_id: str) -> Reproduction:
    """The reproduction called ``reproduction_id``; a clear error listing the valid ids."""
    if reproduction_id not in REPRODUCTIONS:
        raise KeyError(f"unknown reproduction {reproduction_id!r}; choose one of: "
                       f"{', '.join(REPRODUCTIONS)}")
    return REPRODUCTIONS[reproduction_id]


STORED_RESULTS_DIR = AGENTS_DIR / "comparison-tables"
"""Where the papers' tables are stored as ``rlcourse reproduce ID --json`` printed them, so
that a lesson can show them without testing every agent again."""


def stored_results(reproduction_id: str) -> dict[str, Any]:
    """The results of ``reproduction_id`` stored in ``STORED_RESULTS_DIR / "ID.json"``; a
    clear error where none are stored or the file is empty."""
    path = STORED_RESULTS_DIR / f"{get_reproduction(reproduction_id).id}.json"
    if not path.exists():
        stored = sorted(p.stem for p in STORED_RESULTS_DIR.glob("*.json"))
        raise FileNotFoundError(f"no stored results for {reproduction_id!r} ({path}); stored: "
                                f"{', '.join(stored) or 'none'}")
    text = path.read_text()
    if not text.strip():
        raise ValueError(f"the stored results {path} are empty; a shell redirect into the file a "
                         "command reads empties it before the command starts: write to another "
                         "file, then move it there")
    return json.loads(text)


def run_reproduction(reproduction_id: str, quick: bool = False,
                     out_dir: str | Path | None = None, **options: Any) -> dict[str, Any]:
    """Run one reproduction and return its results as plain data; ``options`` are the
    keyword arguments its ``options`` names (a ValueError for any other)."""
    reproduction = get_reproduction(reproduction_id)
    unknown = sorted(set(options) - set(reproduction.options))
    if unknown:
        raise ValueError(f"{reproduction_id} takes no option {unknown[0]!r}"
                         + (f"; it takes {', '.join(reproduction.options)}"
                            if reproduction.options else ""))
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    return reproduction.runner()(quick=quick, out_dir=None if out_dir is None else Path(out_dir),
                                 **options)
