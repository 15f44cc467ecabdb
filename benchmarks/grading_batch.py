"""Benchmark: seconds per submission of ``rlcourse grade``, per lesson and for a class.

    python benchmarks/grading_batch.py [--per-lesson] [--batch 40] [--repeats 1] [--jobs 2]

``--per-lesson`` (the default when nothing is chosen): each lesson's solved notebook from
``solutions/`` graded alone ``--repeats`` times, the median printed (``jobs=1``, the
bubblewrap sandbox, a fresh output folder, so nothing is reused from ``.partial``):
wall-clock seconds for that one submission, which include computing the expected outputs of
every case in the grader's process.

``--batch N``: N submissions (copies of the solved notebooks, one lesson after another, each
its own student) graded with the local backend and ``--jobs`` threads, then with the Ray
backend on a local instance of ``--jobs`` CPUs (its start included); ``--repeats`` times each,
alternating, and the median seconds per submission printed. On a 2-core machine the
40-submission batch takes tens of minutes per repeat.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rlcourse.exercises import exercises_for_lesson
from rlcourse.grading import sandbox
from rlcourse.grading.grade import grade

SOLUTIONS = Path(__file__).resolve().parents[1] / "solutions"


def _solved() -> list[Path]:
    return [p for p in sorted(SOLUTIONS.glob("*.ipynb")) if exercises_for_lesson(p.stem)]


def _timed(paths: list[Path], jobs: int, backend: str, timeout: float) -> float:
    with tempfile.TemporaryDirectory(prefix="rlcourse-bench-") as out:
        isolation: str | sandbox.Isolation = (sandbox.BWRAP if backend == "ray"
                                              else sandbox.check_sandbox())
        started = time.perf_counter()
        rows = grade(paths, Path(out), timeout=timeout, jobs=jobs, show_progress=False,
                     isolation=isolation, backend=backend)
        seconds = time.perf_counter() - started
    failed = [r for r in rows if r.exercise and r.exercise != "TOTAL" and r.status != "passed"]
    if failed:
        print(f"warning: {len(failed)} exercises of solved notebooks did not pass, e.g. "
              f"{failed[0]}", file=sys.stderr)
    return seconds


def per_lesson(timeout: float, repeats: int) -> None:
    print(f"| lesson | exercises | median seconds for one submission (jobs=1, {repeats} "
          "runs) |")
    print("|---|---|---|")
    for path in _solved():
        times = []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory(prefix="rlcourse-bench-sub-") as folder:
                copy = Path(folder) / path.name
                shutil.copy(path, copy)
                times.append(_timed([copy], 1, "local", timeout))
        print(f"| {path.stem} | {len(exercises_for_lesson(path.stem))} | "
              f"{statistics.median(times):.1f} |", flush=True)


def batch(size: int, jobs: int, repeats: int, timeout: float) -> None:
    solved = _solved()
    with tempfile.TemporaryDirectory(prefix="rlcourse-bench-batch-") as folder:
        paths = []
        for index in range(size):
            source = solved[index % len(solved)]
            paths.append(Path(folder) / f"student{index:03d}_{source.name}")
            shutil.copy(source, paths[-1])
        times: dict[str, list[float]] = {"local": [], "ray": []}
        for _ in range(repeats):
            for backend in times:
                times[backend].append(_timed(paths, jobs, backend, timeout) / size)
                print(f"  {backend}: {times[backend][-1]:.2f} s per submission", flush=True)
    print(f"| backend ({size} submissions, {jobs} workers) | median s per submission "
          f"({repeats} runs) |")
    print("|---|---|")
    print(f"| local, --jobs {jobs} | {statistics.median(times['local']):.2f} |")
    print(f"| ray, {jobs} workers (local instance) | {statistics.median(times['ray']):.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--per-lesson", action="store_true")
    parser.add_argument("--batch", type=int, default=0, metavar="N")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=600.0)
    args = parser.parse_args()
    if args.per_lesson or not args.batch:
        per_lesson(args.timeout, args.repeats)
    if args.batch:
        batch(args.batch, args.jobs, args.repeats, args.timeout)


if __name__ == "__main__":
    main()
