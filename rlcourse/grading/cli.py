"""``rlcourse release`` and ``rlcourse grade``: the instructor's two commands.

``register_commands(subparsers)`` adds them to the ``rlcourse`` command line; each parsed
namespace carries ``func(args) -> exit code``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPOSITORY_ROOT = Path(__file__).resolve().parents[2]  # the folder that holds rlcourse/


def register_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``release`` and ``grade`` subcommands to ``subparsers``."""
    release = subparsers.add_parser(
        "release", help="generate exercises/ from solutions/",
        description="Blank the solution blocks of solutions/*.ipynb into exercises/ "
                    "(outputs cleared). With --check, write nothing and fail if out of date.")
    release.add_argument("--check", action="store_true",
                         help="only check that exercises/ is in sync (exit code 1 if not)")
    release.add_argument("--solutions", type=Path, default=REPOSITORY_ROOT / "solutions",
                         metavar="DIR", help="solved notebooks (default: %(default)s)")
    release.add_argument("--exercises", type=Path, default=REPOSITORY_ROOT / "exercises",
                         metavar="DIR", help="generated notebooks (default: %(default)s)")
    release.set_defaults(func=run_release)

    grade = subparsers.add_parser(
        "grade", help="grade submitted notebooks in a sandbox",
        description="Run each submitted notebook in a bubblewrap sandbox and grade its "
                    "functions; writes DIR/grades.csv, DIR/feedback/STUDENT.md and "
                    "DIR/summary.md. A stopped batch resumes with the same command (DIR/.partial "
                    "holds what was graded). `rlcourse grade --check-sandbox` says whether the "
                    "sandbox works here.")
    grade.add_argument("submissions", nargs="*", type=Path, metavar="SUBMISSION",
                       help="a notebook (student = file stem) or a folder of notebooks "
                            "(student = folder name)")
    grade.add_argument("--out", type=Path, metavar="DIR",
                       help="output folder for grades.csv and feedback/ (required)")
    grade.add_argument("--timeout", type=float, default=120.0, metavar="SECONDS",
                       help="wall-clock limit per notebook (default: %(default)s)")
    grade.add_argument("--jobs", type=int, default=1, metavar="N",
                       help="notebooks graded at once; with --backend ray and no --address, "
                            "the local Ray instance's CPUs (default: %(default)s)")
    grade.add_argument("--seed", type=int, default=None, metavar="N",
                       help="seed of the random cases (default: the release's fixed seed, "
                            "rlcourse.grading.grade.RELEASE_SEED)")
    grade.add_argument("--backend", choices=("local", "ray"), default="local",
                       help="local (default): sandboxes on this machine; ray: each notebook "
                            "a Ray task, sandboxed on its worker")
    grade.add_argument("--address", default=None, metavar="HOST:PORT",
                       help="the Ray cluster to join (--backend ray; default: a local "
                            "instance)")
    grade.add_argument("--solutions", type=Path, default=REPOSITORY_ROOT / "solutions",
                       metavar="DIR", help="solved notebooks, source of the points "
                                           "(default: %(default)s)")
    grade.add_argument("--sandbox", choices=("bwrap", "none"), default="bwrap",
                       help="bwrap (default): each notebook in an unprivileged bubblewrap "
                            "sandbox, refused where it cannot run; none: UNSAFE, resource "
                            "limits only, for trusted code")
    grade.add_argument("--check-sandbox", action="store_true",
                       help="only say which sandbox grading would use and whether it works "
                            "here (exit code 1 if not), then exit")
    grade.set_defaults(func=run_grade)


def run_release(args: argparse.Namespace) -> int:
    """``rlcourse release``: write (or with ``--check`` list) the out-of-date notebooks."""
    from rlcourse.grading.release import ReleaseError, release

    try:
        changed = release(args.solutions, args.exercises, check=args.check)
    except (FileNotFoundError, ReleaseError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.check:
        if changed:
            print(f"{len(changed)} exercise notebook(s) out of date with {args.solutions}; "
                  "run `rlcourse release`:")
            for path in changed:
                print(f"  {path}")
            return 1
        print(f"{args.exercises} is in sync with {args.solutions}")
        return 0
    for path in changed:
        print(f"{'wrote' if path.exists() else 'removed'} {path}")
    if not changed:
        print(f"{args.exercises} was already up to date")
    return 0


def run_grade(args: argparse.Namespace) -> int:
    """``rlcourse grade``: grade the submissions and print each student's total (or, with
    ``--check-sandbox``, only check the sandbox)."""
    from rlcourse.grading.grade import TOTAL, grade
    from rlcourse.grading.sandbox import SandboxUnavailable, check_sandbox

    if args.check_sandbox:
        try:
            isolation = check_sandbox(args.sandbox)
        except SandboxUnavailable as error:
            print(f"error: sandbox {args.sandbox} does not work here: {error}", file=sys.stderr)
            return 1
        print(f"sandbox {args.sandbox} works: {isolation.describe()}")
        return 0
    if args.address and args.backend != "ray":
        print("error: --address applies to --backend ray", file=sys.stderr)
        return 2
    if not args.submissions or args.out is None:
        print("error: give the submissions and --out DIR (or only --check-sandbox)",
              file=sys.stderr)
        return 2
    try:
        rows = grade(args.submissions, args.out, timeout=args.timeout, jobs=args.jobs,
                     seed=args.seed, solutions_dir=args.solutions, isolation=args.sandbox,
                     backend=args.backend, address=args.address)
    except SandboxUnavailable as error:
        print(f"error: cannot sandbox the submissions: {error} (what was graded is kept in "
              f"{args.out / '.partial'}: the same command resumes)", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError, PermissionError, RuntimeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    totals = [row for row in rows if row.exercise == TOTAL]
    width = max([len("student")] + [len(row.student) for row in totals])
    print(f"{'student':<{width}}  {'points':>8}  {'max':>6}  lessons")
    for row in totals:
        print(f"{row.student:<{width}}  {row.points:>8.2f}  {row.max_points:>6.2f}  "
              f"{row.lesson or '-'}")
    summary = (args.out / "summary.md").read_text(encoding="utf-8")
    print()
    print(summary.split("\n", 2)[2].rstrip())  # without its title
    print()
    print(f"grades: {args.out / 'grades.csv'}, feedback: {args.out / 'feedback'}, summary: "
          f"{args.out / 'summary.md'}")
    return 0
