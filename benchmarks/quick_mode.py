"""Benchmark: seconds each lecture and solutions notebook takes in quick mode (what CI runs).

    python benchmarks/quick_mode.py [--repeats 3] [NOTEBOOK ...]

Each notebook runs top to bottom in a fresh kernel with ``RLCOURSE_QUICK=1`` (the way nbval
runs it in ``make test``, one at a time), ``--repeats`` times; the median wall-clock seconds
are printed against the course's limit of 60 s, with the quick-mode time each lecture's
cell 0 states. Run it on an otherwise idle machine: the figures are the machine's, not the
notebook's, when other work shares the cores.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

from rlcourse.quick import QUICK_ENV_VAR
from rlcourse.tools.audit_lectures import QUICK_LIMIT_S, stated_quick_seconds

ROOT = Path(__file__).resolve().parents[1]


def quick_seconds(path: Path) -> float:
    """Wall-clock seconds to execute ``path`` in quick mode in a fresh kernel."""
    nb = nbformat.read(path, as_version=4)
    previous = os.environ.get(QUICK_ENV_VAR)
    os.environ[QUICK_ENV_VAR] = "1"
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        with tempfile.TemporaryDirectory():
            start = time.perf_counter()
            NotebookClient(nb, timeout=600, kernel_name="python3",
                           resources={"metadata": {"path": str(path.parent)}}).execute()
            return time.perf_counter() - start
    finally:
        if previous is None:
            os.environ.pop(QUICK_ENV_VAR, None)
        else:
            os.environ[QUICK_ENV_VAR] = previous


def stated_quick(path: Path) -> str:
    """What cell 0 says quick mode takes ("13 s"), or "-"."""
    stated = stated_quick_seconds(nbformat.read(path, as_version=4))
    return "-" if stated is None else f"{stated:.0f} s"


def main(argv: list[str] | None = None) -> int:
    """Time each notebook and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("notebooks", nargs="*", type=Path)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    paths = args.notebooks or sorted((ROOT / "notebooks").glob("*.ipynb")) + sorted(
        (ROOT / "solutions").glob("*.ipynb"))
    print(f"| notebook | median s ({args.repeats} runs) | range | stated "
          f"| within {QUICK_LIMIT_S:.0f} s |")
    print("|---|---|---|---|---|")
    over = 0
    for path in paths:
        times = [quick_seconds(path) for _ in range(args.repeats)]
        median = statistics.median(times)
        over += median > QUICK_LIMIT_S
        name = f"{path.parent.name}/{path.name}"
        print(f"| {name} | {median:.0f} | {min(times):.0f}-{max(times):.0f} | "
              f"{stated_quick(path)} | {'yes' if median <= QUICK_LIMIT_S else 'NO'} |", flush=True)
    print(f"\n{len(paths) - over} of {len(paths)} within {QUICK_LIMIT_S:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
