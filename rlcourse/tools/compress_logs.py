"""Store shipped agents' training logs gzip-compressed.

    python -m rlcourse.tools.compress_logs notebooks/agents/*

In every run directory (and every run directory one level down, as in a sweep folder such as
``comparison-CartPole-v1/``) ``metrics.csv`` and ``updates.csv`` are replaced by
``metrics.csv.gz`` and ``updates.csv.gz`` (``rlcourse.runs.compress_logs``: level 9, no
timestamp, so the same log always gives the same bytes). Everything that reads a log reads
either form (``read_metrics``, ``open_log``, ``plot_updates``), so nothing else changes; the
logs take a third of the room or less. It prints what it saved, per folder and in all.

A live training rewrites ``metrics.csv`` every minute: run this on finished runs only.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from rlcourse.runs import compress_logs


def run_directories(paths: Sequence[str | Path]) -> Iterator[Path]:
    """The run directories (folders with a ``config.json``) among ``paths`` and their
    immediate subfolders, in sorted order; a clear error for a path that is not a folder."""
    for path in map(Path, paths):
        if not path.is_dir():
            raise NotADirectoryError(f"{path} is not a folder: give run directories or "
                                     "folders of them")
        if (path / "config.json").is_file():
            yield path
        for child in sorted(path.iterdir()):
            if child.is_dir() and (child / "config.json").is_file():
                yield child


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; prints one line per run directory that had a log to compress."""
    parser = argparse.ArgumentParser(prog="python -m rlcourse.tools.compress_logs",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", help="run directories, or folders of them")
    args = parser.parse_args(argv)
    try:
        folders = list(run_directories(args.paths))
    except NotADirectoryError as error:
        parser.error(str(error))
    total = 0
    for folder in folders:
        saved = compress_logs(folder)
        if not saved:
            continue
        total += sum(saved.values())
        print(f"{folder}: {', '.join(saved)} compressed, {sum(saved.values()):,} bytes saved")
    print(f"{total:,} bytes saved in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
