"""Execute lecture notebooks in full mode and commit them with their outputs.

    python -m rlcourse.tools.execute_notebooks notebooks/*.ipynb

Each notebook runs in a fresh kernel in its own folder, with quick mode switched off. Outputs
are scrubbed of this machine's paths, and a notebook over the size limit is refused, so the
committed notebooks read well on a repository page without leaking anything local.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

from rlcourse.quick import QUICK_ENV_VAR

MAX_NOTEBOOK_BYTES = 2_000_000


def scrub_paths(nb: nbformat.NotebookNode, paths: list[str]) -> None:
    """Replace every occurrence of the given machine paths in text outputs by ``...``."""
    for cell in nb.cells:
        for output in cell.get("outputs", []):
            if "text" in output:
                output["text"] = _scrub(output["text"], paths)
            for mime, value in output.get("data", {}).items():
                if mime.startswith("text/") and isinstance(value, str):
                    output["data"][mime] = _scrub(value, paths)
            if "traceback" in output:
                output["traceback"] = [_scrub(line, paths) for line in output["traceback"]]


def _scrub(text: str, paths: list[str]) -> str:
    for path in sorted(paths, key=len, reverse=True):
        text = text.replace(path, "...")
    return text


def execute(path: Path, timeout_per_cell: int = 3600) -> float:
    """Execute one notebook in place (full mode); returns the seconds it took."""
    nb = nbformat.read(path, as_version=4)
    env_quick = os.environ.pop(QUICK_ENV_VAR, None)
    start = time.perf_counter()
    try:
        client = NotebookClient(nb, timeout=timeout_per_cell, kernel_name="python3",
                                resources={"metadata": {"path": str(path.parent)}})
        client.execute()
    finally:
        if env_quick is not None:
            os.environ[QUICK_ENV_VAR] = env_quick
    seconds = time.perf_counter() - start
    repo = str(Path(__file__).resolve().parents[2])
    scrub_paths(nb, [repo, str(Path.home()), sys.prefix, "/tmp/"])
    text = nbformat.writes(nb)
    size = len(text.encode())
    if size > MAX_NOTEBOOK_BYTES:
        raise SystemExit(f"{path} would be {size / 1e6:.1f} MB, over the "
                         f"{MAX_NOTEBOOK_BYTES / 1e6:.0f} MB limit: shorten its videos or plots")
    path.write_text(text)
    return seconds


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("notebooks", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for path in args.notebooks:
        seconds = execute(path)
        print(f"{path}: executed in full mode in {seconds:.0f} s, "
              f"{path.stat().st_size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
