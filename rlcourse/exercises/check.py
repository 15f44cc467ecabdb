"""The check cells: try a student's function on every case and explain the first failure."""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rlcourse.exercises.spec import (
    Case,
    Exercise,
    WrongOutput,
    describe_inputs,
    diagnosis_parts,
)

PASSED, FAILED, NOT_IMPLEMENTED, ERROR = "passed", "failed", "not implemented", "error"
_PACKAGE_DIR = str(Path(__file__).resolve().parents[1])


@dataclass(frozen=True)
class CaseResult:
    """The outcome of one case: ``status`` is passed, failed, not implemented or error."""

    case: Case
    status: str
    message: str = ""


def _where_it_failed(error: BaseException) -> str:
    """The innermost frame of the student's own code, as ``line N: source``."""
    frames = [f for f in traceback.extract_tb(error.__traceback__)
              if not f.filename.startswith(_PACKAGE_DIR) and "site-packages" not in f.filename]
    if not frames:
        return ""
    frame = frames[-1]
    return f" (at line {frame.lineno}: {frame.line})" if frame.line else ""


def run_case(exercise: Exercise, fn: Callable[..., Any], case: Case) -> CaseResult:
    """Run ``fn`` on one case and compare it with the reference implementation."""
    expected = exercise.call(exercise.reference, case.inputs)
    try:
        got = exercise.call(fn, case.inputs)
    except NotImplementedError:
        return CaseResult(case, NOT_IMPLEMENTED,
                          f"{exercise.name} is not implemented yet: replace "
                          "`raise NotImplementedError()` with your code")
    except WrongOutput as error:
        return CaseResult(case, FAILED, str(error))
    except Exception as error:  # the student's code may raise anything
        return CaseResult(case, ERROR, f"{exercise.name} raised {type(error).__name__}: {error}"
                          f"{_where_it_failed(error)}")
    message, _ = diagnosis_parts(exercise.compare(case, expected, got))
    return CaseResult(case, PASSED if message is None else FAILED, message or "")


def run_check(exercise: Exercise, fn: Callable[..., Any],
              cases: list[Case] | None = None) -> list[CaseResult]:
    """Results for every case, stopping after the first not-implemented one."""
    results = []
    for case in exercise.cases() if cases is None else cases:
        result = run_case(exercise, fn, case)
        results.append(result)
        if result.status == NOT_IMPLEMENTED:
            break
    return results


def format_report(exercise: Exercise, results: list[CaseResult]) -> str:
    """One line when everything passed, otherwise a diagnosis of the first failing case."""
    failures = [r for r in results if r.status != PASSED]
    if not failures:
        return f"✓ {exercise.name}: all {len(results)} cases passed."
    first = failures[0]
    if first.status == NOT_IMPLEMENTED:
        return f"… {first.message}."
    lines = [f"✗ {exercise.name}: case '{first.case.name}' {first.status}"
             f" ({len(results) - len(failures)} of {len(results)} cases passed)."]
    if first.case.inputs:  # a question has no inputs
        lines.append(f"  input:  {describe_inputs(first.case.inputs)}")
    lines.append(f"  {first.message}")
    if first.case.hint and first.status == FAILED:
        lines.append(f"  hint:   {first.case.hint}")
    return "\n".join(lines)


@dataclass(frozen=True)
class Verdict:
    """What ``check`` returns: true when every case passed. It shows nothing in a notebook (the
    report is already printed), so a check cell ends with the message, not a stray ``True``."""

    passed: bool
    report: str

    def __bool__(self) -> bool:
        return self.passed

    def _ipython_display_(self) -> None:
        pass


def check(name: str, fn: Callable[..., Any]) -> Verdict:
    """Check a student's ``fn`` against exercise ``name``; print the verdict and return it.

    Never raises for a problem in ``fn``: not implemented, a wrong shape and an exception each
    get their own message.
    """
    from rlcourse.exercises import get_exercise

    exercise = get_exercise(name)
    if not callable(fn):
        report = f"✗ {name}: expected a function, got {type(fn).__name__}"
        print(report)
        return Verdict(False, report)
    results = run_check(exercise, fn)
    report = format_report(exercise, results)
    print(report)
    return Verdict(all(r.status == PASSED for r in results), report)
