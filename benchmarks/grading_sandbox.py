"""Benchmark: what the bubblewrap sandbox costs ``rlcourse grade``, per submission.

    python benchmarks/grading_sandbox.py [--notebooks 4] [--repeats 3]

Grades ``--notebooks`` copies of a correct lesson-02 submission one at a time (``jobs=1``),
once in the bubblewrap sandbox (``--sandbox bwrap``, the default) and once with resource
limits only (``--sandbox none``), alternating the two ``--repeats`` times so that a change in
the machine's load hits both alike; it prints the median seconds per submission of each and
their difference. A second table times starting the sandbox alone: ``python -I -S -c pass``
inside bwrap with every flag a job gets (``sandbox_bwrap.run_sandboxed``, which also waits for the
sandbox's init to be gone), against the same command without it (medians of 20).
As root each job also gets its own uid in both modes; as an ordinary user bwrap adds a user
namespace.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_notebook

from rlcourse.grading import sandbox, sandbox_bwrap
from rlcourse.grading.grade import TOTAL, grade

CORRECT = """\
import torch

def discounted_returns(rewards, gamma):
    returns = torch.zeros_like(rewards)
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns

def reinforce_loss(log_probs, advantages, num_episodes):
    return -(log_probs * advantages.detach()).sum() / num_episodes
"""


def seconds_per_submission(submissions: list[Path], folder: Path, isolation: object) -> float:
    """Wall-clock seconds of grading ``submissions`` one at a time, per submission."""
    out = Path(tempfile.mkdtemp(dir=folder))
    start = time.perf_counter()
    rows = grade(submissions, out, timeout=300, jobs=1, seed=0, show_progress=False,
                 isolation=isolation)
    seconds = time.perf_counter() - start
    totals = [r for r in rows if r.exercise == TOTAL]
    # The two exercises it solves must pass in either mode, or the timing means nothing.
    solved = [r for r in rows if r.exercise in ("discounted_returns", "reinforce_loss")]
    assert len(totals) == len(submissions) and all(r.status == "passed" for r in solved), rows
    shutil.rmtree(out)
    return seconds / len(submissions)


def start_seconds(command: list[str], isolation: sandbox.Isolation | None,
                  repeats: int = 20) -> float:
    """Median seconds to run ``command`` to its end, in a job's sandbox or without one."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        if isolation is None:
            subprocess.run(command, check=True, capture_output=True)
        else:
            assert isolation.bwrap is not None
            code, stderr = sandbox_bwrap.run_sandboxed(isolation.bwrap, isolation.per_job_uids,
                                                       command)
            assert code == 0, stderr
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    """Run both timings and print them as Markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--notebooks", type=int, default=4, help="submissions per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each mode")
    args = parser.parse_args()
    try:
        bwrap = sandbox.check_sandbox(sandbox.BWRAP)
    except sandbox.SandboxUnavailable as error:
        sys.exit(f"no bubblewrap sandbox here: {error}")
    none = sandbox.check_sandbox(sandbox.NO_SANDBOX)
    print(f"sandbox: {bwrap.describe()}\n")
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        notebook = new_notebook(cells=[new_code_cell(CORRECT)])
        submissions = []
        for index in range(args.notebooks):
            path = folder / f"student{index}_02_reinforce.ipynb"
            nbformat.write(notebook, str(path))
            submissions.append(path)
        timings: dict[str, list[float]] = {"bwrap": [], "none": []}
        seconds_per_submission(submissions[:1], folder, bwrap)  # warm the file cache
        for _ in range(args.repeats):
            timings["bwrap"].append(seconds_per_submission(submissions, folder, bwrap))
            timings["none"].append(seconds_per_submission(submissions, folder, none))
        plain = [sys.executable, "-I", "-S", "-c", "pass"]
        started = {"bwrap": start_seconds(plain, bwrap), "none": start_seconds(plain, None)}

    with_sandbox, without = (statistics.median(timings[k]) for k in ("bwrap", "none"))
    print(f"Grading {args.notebooks} submissions one at a time, median of {args.repeats} runs:\n")
    print("| sandbox | seconds per submission |")
    print("|---|---:|")
    print(f"| bwrap | {with_sandbox:.2f} |")
    print(f"| none (limits only) | {without:.2f} |")
    print(f"\nThe sandbox adds {with_sandbox - without:+.2f} s per submission "
          f"({100 * (with_sandbox / without - 1):+.1f}%).\n")
    print("Starting `python -I -S -c pass`, median of 20:\n")
    print("| | milliseconds |")
    print("|---|---:|")
    print(f"| inside bwrap | {1000 * started['bwrap']:.1f} |")
    print(f"| without | {1000 * started['none']:.1f} |")


if __name__ == "__main__":
    main()
