"""Grade submitted notebooks: run each in a sandbox, score it in the grader's own process.

A submission is a notebook (student id = its file stem) or a folder of notebooks (student id =
the folder name). Each notebook is matched to a lesson, executed in a sandbox
(``rlcourse.grading.sandbox``), and every exercise of that lesson is scored on its fixed cases
plus random cases drawn here at grading time. The expected outputs come from the reference
implementations, called in this process; the child only ever sends plain JSON data back, and
only data that has exactly the shape of the expected output can pass. Points per exercise come
from the instructor's ``solutions/`` notebook (never from the student's copy, whose metadata
the student controls); the verdicts of the cases become points by the one rule of
``rlcourse.grading.scoring`` (``exercise_score``).

The same batch gets the same grade every time: the random cases come from ``seed``
(``RELEASE_SEED`` unless given), and nothing time- or order-dependent is written. Each graded
notebook's result is written to ``out_dir/.partial/<key>.json`` as it finishes (the key: the
submission's path, its content's hash, the seed, its points and the rule's version), and a
batch started again with the same command reuses them: a stopped batch resumes.

Output in ``out_dir``: ``grades.csv`` (with the ``seed`` used), ``feedback/<student>.md``,
``summary.md`` (per exercise: mean, spread and the most frequent diagnoses) and ``.partial/``.
"""

from __future__ import annotations

import ast
import csv
import hashlib
import io
import json
import os
import queue
import re
import sys
import threading
import zlib
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import rlcourse
from rlcourse.checkpoints import atomic_write_bytes
from rlcourse.exercises import all_exercises
from rlcourse.exercises.spec import Case, Exercise, describe_inputs, diagnosis_parts
from rlcourse.grading import sandbox
from rlcourse.grading.sandbox import Isolation, SandboxLimits, SandboxOutcome
from rlcourse.grading.sandbox_common import parse_cell
from rlcourse.grading.scoring import (
    ERROR,
    FAILED,
    NOT_IMPLEMENTED,
    PARTIAL,
    PASSED,
    RULE,
    RULE_VERSION,
    CaseVerdict,
    exercise_score,
)
from rlcourse.progress import progress_bar

__all__ = ["CSV_COLUMNS", "RELEASE_SEED", "TOTAL", "CaseVerdict", "GradeRow", "grade",
           "identify_lesson", "release_seed", "same_structure"]

MISSING = "missing"
INVALID_NOTEBOOK, UNKNOWN_LESSON = "invalid_notebook", "unknown_lesson"
TOTAL = "TOTAL"
CSV_COLUMNS = ("student", "lesson", "exercise", "points", "max_points", "status", "message",
               "seed")
BACKENDS = ("local", "ray")


def release_seed(version: str = rlcourse.__version__) -> int:
    """The default seed of the random cases for a course release: ``crc32("rlcourse-<version>")``,
    so every grading of one release draws the same cases (``--seed`` overrides it)."""
    return zlib.crc32(f"rlcourse-{version}".encode())


RELEASE_SEED = release_seed()
DEFAULT_SOLUTIONS_DIR = sandbox.PACKAGE_ROOT / "solutions"
MAX_NOTEBOOK_BYTES = 50 * 2**20
# A case's own verdict, when the child reported an error for it.
_CASE_STATUS = {"not_implemented": NOT_IMPLEMENTED, "wrong_output": FAILED, "error": ERROR,
                "memory_limit": sandbox.MEMORY_LIMIT}


@dataclass(frozen=True)
class GradeRow:
    """One line of ``grades.csv``: an exercise's score, or a student's ``TOTAL``."""

    student: str
    lesson: str
    exercise: str
    points: float
    max_points: float
    status: str
    message: str = ""


@dataclass
class _NotebookResult:
    student: str
    file_name: str
    lesson: str
    rows: list[GradeRow]
    verdicts: dict[str, list[CaseVerdict]] = field(default_factory=dict)
    explanations: dict[str, str] = field(default_factory=dict)
    source: str = ""  # the submission's path, to order notebooks of the same file name


@dataclass
class _Submission:
    """A readable notebook of a known lesson, waiting to be graded (or found in ``.partial``)."""

    student: str
    path: Path
    data: bytes
    lesson: str
    points: dict[str, float]
    key: str


@dataclass
class _Job:
    student: str
    path: Path
    data: bytes
    lesson: str
    cases: dict[str, list[Case]]
    expected: dict[str, list[Any]]
    points: dict[str, float]


# --------------------------------------------------------------------------------------------
# Public entry point
# --------------------------------------------------------------------------------------------

def grade(submissions: list[Path], out_dir: Path, timeout: float = 120, jobs: int = 1,
          seed: int | None = None, *, solutions_dir: Path | None = None,
          limits: SandboxLimits | None = None, show_progress: bool | None = None,
          isolation: str | Isolation = sandbox.BWRAP, backend: str = "local",
          address: str | None = None) -> list[GradeRow]:
    """Grade ``submissions`` into ``out_dir/grades.csv`` and ``out_dir/feedback/*.md``.

    Args:
        submissions: notebooks and folders of notebooks (one folder per student).
        out_dir: where the grades and feedback go (created; the sandboxes do not see it).
        timeout: wall-clock seconds per notebook (its cells and its graded functions).
        jobs: notebooks graded at once, each in its own sandbox (and uid, as root); with
            ``backend="ray"`` and no ``address``, the CPUs of the local Ray instance.
        seed: seed of the random cases (per student and lesson); None: ``RELEASE_SEED``.
        solutions_dir: the instructor's solved notebooks, source of each exercise's points
            (default: ``solutions/`` of the repository; 1 point where none is given).
        limits: sandbox resource limits (default ``SandboxLimits()``).
        show_progress: the progress bar (None: only on a terminal or in a notebook).
        isolation: ``"bwrap"`` (the bubblewrap sandbox; ``sandbox.SandboxUnavailable`` when
            it cannot run here), ``"none"`` (resource limits only: trusted code only), or an
            ``Isolation`` from ``sandbox.check_sandbox``.
        backend: ``"local"`` (threads here) or ``"ray"``: each notebook is a Ray task, graded
            on a worker in the sandbox ``isolation`` names, checked on that worker (a node
            where it does not work fails the batch with ``SandboxUnavailable``).
        address: the Ray cluster to join (``HOST:PORT``); None starts a local instance.

    Returns:
        every row of ``grades.csv``: per student, one per graded exercise, then ``TOTAL``.
    """
    submissions = [Path(p) for p in submissions]
    missing = [str(p) for p in submissions if not p.exists()]
    if missing:
        raise FileNotFoundError(f"no such submission: {', '.join(missing)} (give notebooks "
                                "or folders of notebooks)")
    if not 1 <= jobs <= sandbox.MAX_JOBS:
        raise ValueError(f"jobs must lie in 1..{sandbox.MAX_JOBS}, got {jobs}")
    if not timeout > 0:
        raise ValueError(f"timeout must be a positive number of seconds, got {timeout}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address and backend != "ray":
        raise ValueError("an address applies to the ray backend only")
    out_dir = Path(out_dir)
    limits = limits or SandboxLimits()
    seed = RELEASE_SEED if seed is None else seed
    solutions_dir = DEFAULT_SOLUTIONS_DIR if solutions_dir is None else Path(solutions_dir)
    if backend == "ray":
        kind = isolation.kind if isinstance(isolation, Isolation) else isolation
        if kind not in sandbox_kinds():
            raise ValueError(f"sandbox must be one of {', '.join(sandbox_kinds())}, got {kind!r}")
        feedback_dir = _prepare_out_dir(out_dir)
        from rlcourse.grading.ray_backend import run_on_ray

        def run_ray(tasks: list[_Submission], done: Callable[[_Submission, str], None]) -> None:
            run_on_ray([_task_payload(t, seed, timeout, limits) for t in tasks], kind, address,
                       jobs, lambda index, text: done(tasks[index], text))

        return _grade_all(submissions, out_dir, feedback_dir, seed, solutions_dir,
                          show_progress, run_ray)
    if not isinstance(isolation, Isolation):
        isolation = sandbox.check_sandbox(isolation)  # refuses before anything is written
    feedback_dir = _prepare_out_dir(out_dir)
    if os.geteuid() == 0:
        sandbox.become_subreaper()  # so the zombies of killed sandboxes can be reaped
    _warn_about(isolation)
    local_isolation = isolation

    def run_local(tasks: list[_Submission], done: Callable[[_Submission, str], None]) -> None:
        slots: queue.Queue[int] = queue.Queue()
        for slot in range(jobs):
            slots.put(slot)

        def run(task: _Submission) -> str:
            slot = slots.get()
            try:
                return grade_submission(_task_payload(task, seed, timeout, limits),
                                        local_isolation, slot)
            finally:
                slots.put(slot)

        pool = ThreadPoolExecutor(max_workers=jobs)
        futures = {pool.submit(run, task): task for task in tasks}
        handled: set[Future[str]] = set()
        try:
            for future in as_completed(futures):
                handled.add(future)
                done(futures[future], future.result())
        except BaseException:
            # Ctrl-C (or a failure): the queued notebooks are dropped, the running ones (their
            # sandboxes are in their own sessions, out of reach of the terminal's SIGINT) end
            # within their timeout and are kept, so the same command resumes after them.
            running = [f for f in futures if f not in handled and not f.cancel()]
            if running:
                print(f"rlcourse grade: stopping: finishing the {len(running)} notebooks being "
                      "graded; the same command resumes the batch", file=sys.stderr)
            for future in running:
                if future.exception() is None:
                    done(futures[future], future.result())
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    with sandbox.adopting_orphans():  # so the inits of finished sandboxes can be reaped
        return _grade_all(submissions, out_dir, feedback_dir, seed, solutions_dir,
                          show_progress, run_local)


def sandbox_kinds() -> tuple[str, ...]:
    """The sandboxes ``grade`` knows (``--sandbox``)."""
    return (sandbox.BWRAP, sandbox.NO_SANDBOX)


Runner = Callable[[list[_Submission], Callable[[_Submission, str], None]], None]


def _grade_all(submissions: list[Path], out_dir: Path, feedback_dir: Path, seed: int,
               solutions_dir: Path, show_progress: bool | None, runner: Runner) -> list[GradeRow]:
    results: list[_NotebookResult] = []
    pending: list[_Submission] = []
    partial_dir = out_dir / PARTIAL_DIR
    for student, path in _collect_notebooks(submissions):
        loaded = _load(student, path, seed, solutions_dir)
        if isinstance(loaded, _NotebookResult):
            results.append(loaded)
            continue
        reused = _read_partial(partial_dir / f"{loaded.key}.json")
        if reused is None:
            pending.append(loaded)
        else:
            results.append(reused)

    bar = progress_bar(len(pending), desc="grading", enabled=show_progress, unit="notebook")

    def done(task: _Submission, text: str) -> None:
        # Written as it finishes, and read back from the same text: a resumed batch and an
        # uninterrupted one assemble exactly the same results.
        atomic_write_bytes(partial_dir / f"{task.key}.json", text.encode("utf-8"))
        results.append(result_from_json(text))
        bar.update(1)

    try:
        runner(pending, done)
    finally:
        bar.close()

    rows, feedback, kept = _assemble(results)
    _write_outputs(out_dir, feedback_dir, rows, feedback, seed)
    from rlcourse.grading.summary import summary_markdown

    atomic_write_bytes(out_dir / "summary.md",
                       summary_markdown(kept, seed).encode("utf-8"))
    return rows


def _warn_about(isolation: Isolation) -> None:
    """Say on stderr when the isolation is weaker than the bubblewrap sandbox with uids."""
    root = os.geteuid() == 0
    if isolation.kind == sandbox.NO_SANDBOX:
        if isolation.per_job_uids:
            where = ("with resource limits and per-job uids only; they can read what any user "
                     "may and use the network")
        elif root:
            where = ("as root with resource limits only (the course or its environment lies "
                     "in a folder other users cannot enter, so no per-job uids); they can do "
                     "anything")
        else:
            where = ("with resource limits only; they can read and change what your user can "
                     "and stop your processes")
        print(f"rlcourse grade: warning: --sandbox none: submissions run {where}: trusted "
              "code only", file=sys.stderr)
    elif root and not isolation.per_job_uids:
        print("rlcourse grade: warning: the course or its environment is not readable by "
              "other users, so inside the sandbox submissions keep uid 0 (without "
              "capabilities, in a user namespace); make it readable (chmod -R o+rX) for "
              "per-job uids", file=sys.stderr)


# --------------------------------------------------------------------------------------------
# Finding notebooks and their lessons
# --------------------------------------------------------------------------------------------

PARTIAL_DIR = ".partial"


def _prepare_out_dir(out_dir: Path) -> Path:
    """Create ``out_dir``, ``feedback/`` and ``.partial/`` before any sandbox runs, and refuse a
    folder that someone else controls (a symlink, or owned by another user) so no write can be
    redirected."""
    feedback_dir = out_dir / "feedback"
    for folder in (out_dir, feedback_dir, out_dir / PARTIAL_DIR):
        folder.mkdir(parents=True, exist_ok=True)
        info = folder.lstat()
        if folder.is_symlink() or info.st_uid != os.geteuid():
            raise PermissionError(f"{folder} must be a real folder owned by the grader's user "
                                  "(it is a symlink or belongs to someone else)")
    return feedback_dir


def _collect_notebooks(submissions: list[Path]) -> list[tuple[str, Path | None]]:
    """(student, notebook) pairs; ``None`` stands for a folder without any notebook."""
    pairs: list[tuple[str, Path | None]] = []
    for submission in submissions:
        if submission.is_dir():
            notebooks = sorted(p for p in submission.rglob("*.ipynb")
                               if ".ipynb_checkpoints" not in p.parts and p.is_file())
            student = submission.resolve().name
            pairs.extend((student, p) for p in notebooks)
            if not notebooks:
                pairs.append((student, None))
        else:
            pairs.append((submission.stem, submission))
    return pairs


def _load(student: str, path: Path | None, seed: int,
          solutions_dir: Path) -> _Submission | _NotebookResult:
    if path is None:
        return _single_row(student, "", "", INVALID_NOTEBOOK,
                           "the folder contains no .ipynb notebook")
    try:
        if path.stat().st_size > MAX_NOTEBOOK_BYTES:
            raise ValueError(f"larger than {MAX_NOTEBOOK_BYTES // 2**20} MiB")
        data = path.read_bytes()
        notebook = _parse_notebook(data)
    except (OSError, ValueError) as error:
        return _single_row(student, path.name, "", INVALID_NOTEBOOK,
                           f"{path.name} is not a readable Jupyter notebook: {error}")
    lesson = identify_lesson(notebook, path.name)
    if lesson is None:
        lessons = ", ".join(sorted(_lessons()))
        return _single_row(student, path.name, "", UNKNOWN_LESSON,
                           f"{path.name} matches no lesson with exercises ({lessons}): keep "
                           "the exercise notebook's cells, or its file name")
    points = exercise_points(lesson, solutions_dir)
    identity = [str(path.resolve()), student, hashlib.sha256(data).hexdigest(), seed, lesson,
                points, RULE_VERSION, rlcourse.__version__]
    key = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:32]
    return _Submission(student, path, data, lesson, points, key)


# The references seed the global random generators (and a diagnosis may rerun them): one at a
# time in this process, so that every expected output is the same whatever runs beside it.
_reference_lock = threading.Lock()


def _build_job(task: dict[str, Any]) -> _Job:
    student, lesson, seed = task["student"], task["lesson"], task["seed"]
    exercises = [e for e in all_exercises().values() if e.lesson == lesson]
    rng = np.random.default_rng([seed, zlib.crc32(student.encode()), zlib.crc32(lesson.encode())])
    cases = {e.name: [_plain_case(c) for c in e.cases() + e.random_cases(rng)]
             for e in exercises}
    # The expected outputs are computed here, by the real references, in the grader's process.
    expected = {e.name: [e.call(e.reference, c.inputs) for c in cases[e.name]]
                for e in exercises}
    return _Job(student, Path(task["file_name"]), task["data"], lesson, cases, expected,
                task["points"])


def _task_payload(task: _Submission, seed: int, timeout: float,
                  limits: SandboxLimits) -> dict[str, Any]:
    """What a worker needs to grade one notebook (plain data, for a Ray task as well)."""
    return {"student": task.student, "file_name": task.path.name, "source": str(task.path),
            "data": task.data, "lesson": task.lesson, "points": task.points, "seed": seed,
            "timeout": timeout, "limits": asdict(limits)}


def grade_submission(task: dict[str, Any], isolation: Isolation, slot: int) -> str:
    """Grade one notebook (``_task_payload``) in the sandbox: its cases and expected outputs,
    the sandboxed run in job slot ``slot``, the scores; the result as JSON text."""
    with _reference_lock:
        job = _build_job(task)
    outcome = sandbox.run_in_sandbox(
        job.data, job.path.name, job.lesson,
        {name: [c.inputs for c in cs] for name, cs in job.cases.items()}, task["timeout"],
        SandboxLimits(**task["limits"]), sandbox.job_uid(slot, isolation), isolation)
    with _reference_lock:
        result = _score(job, outcome)
    result.source = task["source"]
    return result_to_json(result)


def result_to_json(result: _NotebookResult) -> str:
    """A graded notebook as JSON text (``.partial/<key>.json``)."""
    return json.dumps({
        "student": result.student, "file_name": result.file_name, "lesson": result.lesson,
        "source": result.source, "rows": [asdict(row) for row in result.rows],
        "verdicts": {name: [{"case": asdict(v.case), "status": v.status, "message": v.message,
                             "part": v.part} for v in verdicts]
                     for name, verdicts in result.verdicts.items()},
        "explanations": result.explanations}, sort_keys=True, allow_nan=True)


def result_from_json(text: str) -> _NotebookResult:
    """The inverse of ``result_to_json``."""
    data = json.loads(text)
    return _NotebookResult(
        data["student"], data["file_name"], data["lesson"],
        [GradeRow(**row) for row in data["rows"]],
        {name: [CaseVerdict(Case(**v["case"]), v["status"], v["message"], v["part"])
                for v in verdicts] for name, verdicts in data["verdicts"].items()},
        dict(data["explanations"]), data["source"])


def _read_partial(path: Path) -> _NotebookResult | None:
    """A result written by an earlier run of the batch, or None (absent or unreadable)."""
    try:
        return result_from_json(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _parse_notebook(data: bytes) -> dict[str, Any]:
    """The notebook as a dict; ``ValueError`` saying what is wrong with it otherwise."""
    try:
        notebook = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise ValueError(f"not valid JSON ({type(error).__name__})") from None
    if not isinstance(notebook, dict) or not isinstance(notebook.get("cells"), list):
        raise ValueError("no list of cells (an nbformat 4 notebook is expected)")
    if notebook.get("nbformat", 4) != 4:
        raise ValueError(f"nbformat {notebook.get('nbformat')!r}, expected 4")
    for number, cell in enumerate(notebook["cells"], 1):
        source = cell.get("source", "") if isinstance(cell, dict) else None
        if not isinstance(cell, dict) or not (isinstance(source, str) or (
                isinstance(source, list) and all(isinstance(s, str) for s in source))):
            raise ValueError(f"cell {number} is malformed")
    return notebook


def _lessons() -> dict[str, set[str]]:
    lessons: dict[str, set[str]] = {}
    for exercise in all_exercises().values():
        lessons.setdefault(exercise.lesson, set()).add(exercise.name)
    return lessons


def identify_lesson(notebook: dict[str, Any], file_name: str) -> str | None:
    """The lesson a submitted notebook belongs to, or None.

    Tried in order, so a renamed file or stripped metadata still works: the nbgrader
    ``grade_id`` of its cells (exercise names and ``check_<name>``), the file name (containing
    a lesson stem such as ``02_reinforce``, or its name part ``reinforce``), and finally the
    exercise functions it defines.
    """
    lessons = _lessons()
    grade_ids = set()
    for cell in notebook.get("cells", []):
        nbgrader = (cell.get("metadata") or {}).get("nbgrader") if isinstance(
            cell.get("metadata"), dict) else None
        if isinstance(nbgrader, dict) and isinstance(nbgrader.get("grade_id"), str):
            grade_ids.add(nbgrader["grade_id"].removeprefix("check_"))
    by_ids = _best_overlap(lessons, grade_ids)
    if by_ids:
        return by_ids
    stem = Path(file_name).stem.lower()
    for lesson in sorted(lessons):
        if lesson.lower() in stem:
            return lesson
    by_name = [lesson for lesson in lessons
               if lesson.split("_", 1)[-1].lower() in stem]
    if len(by_name) == 1:
        return by_name[0]
    return _best_overlap(lessons, _defined_functions(notebook))


def _best_overlap(lessons: dict[str, set[str]], names: set[str]) -> str | None:
    scores = {lesson: len(exercises & names) for lesson, exercises in lessons.items()}
    best = max(scores.values(), default=0)
    winners = [lesson for lesson, score in scores.items() if score == best]
    return winners[0] if best > 0 and len(winners) == 1 else None


def _defined_functions(notebook: dict[str, Any]) -> set[str]:
    names: set[str] = set()
    for cell in notebook.get("cells", []):
        if cell.get("cell_type") != "code":
            continue
        source = cell.get("source", "")
        source = "".join(source) if isinstance(source, list) else source
        tree = parse_cell(source)
        if tree is None:
            continue
        names.update(node.name for node in tree.body if isinstance(node, ast.FunctionDef))
    return names


def exercise_points(lesson: str, solutions_dir: Path) -> dict[str, float]:
    """Points of each exercise of ``lesson``: the nbgrader ``points`` of its check cell in the
    instructor's ``solutions_dir/<lesson>.ipynb``; 1 where the notebook or the value is missing."""
    points = {e.name: 1.0 for e in all_exercises().values() if e.lesson == lesson}
    path = Path(solutions_dir) / f"{lesson}.ipynb"
    try:
        notebook = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return points
    for cell in notebook.get("cells", []):
        nbgrader = cell.get("metadata", {}).get("nbgrader", {})
        grade_id = nbgrader.get("grade_id", "")
        name = grade_id.removeprefix("check_")
        if nbgrader.get("grade") and grade_id.startswith("check_") and name in points:
            value = nbgrader.get("points")
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0:
                points[name] = float(value)
    return points


def _plain_case(case: Case) -> Case:
    # A JSON round trip: what the child receives is exactly what the parent scores against.
    return Case(case.name, json.loads(json.dumps(case.inputs)), case.hint, case.group)


def _single_row(student: str, file_name: str, lesson: str, status: str,
                message: str) -> _NotebookResult:
    return _NotebookResult(student, file_name, lesson,
                           [GradeRow(student, lesson, "", 0.0, 0.0, status, message)])


# --------------------------------------------------------------------------------------------
# Scoring (in the grader's process)
# --------------------------------------------------------------------------------------------

def _score(job: _Job, outcome: SandboxOutcome) -> _NotebookResult:
    result = _NotebookResult(job.student, job.path.name, job.lesson, [])
    exercises = all_exercises()
    for name, cases in job.cases.items():
        row, verdicts, explanation = _score_exercise(job, exercises[name], cases, outcome)
        result.rows.append(row)
        result.verdicts[name] = verdicts
        result.explanations[name] = explanation
    return result


def _score_exercise(job: _Job, exercise: Exercise, cases: list[Case],
                    outcome: SandboxOutcome) -> tuple[GradeRow, list[CaseVerdict], str]:
    points = job.points.get(exercise.name, 1.0)
    report = outcome.reports.get(exercise.name, {"missing": False, "cases": {},
                                                 "malformed": None})

    def row(status: str, earned: float, message: str) -> GradeRow:
        return GradeRow(job.student, job.lesson, exercise.name, round(earned, 4), points,
                        status, message)

    problem = outcome.malformed or report["malformed"]
    if problem:
        return row(ERROR, 0.0, f"the notebook's results were malformed ({problem}): "
                   "no credit"), [], "no points"
    if report["missing"]:
        return row(MISSING, 0.0, f"no function named {exercise.name} was defined (keep the "
                   "name and the signature of the exercise)"), [], "no points"
    verdicts = [_judge_case(exercise, case, job.expected[exercise.name][index],
                            report["cases"].get(index), outcome)
                for index, case in enumerate(cases)]
    score = exercise_score(points, verdicts, exercise.logged_share)
    failures = [v for v in verdicts if v.status != PASSED]
    if not failures:
        return (row(PASSED, score.earned, f"all {len(cases)} cases passed"), verdicts,
                score.explanation)
    first = next((v for v in failures if v.status == score.status), failures[0])
    if score.status in (PARTIAL, FAILED):
        passed = sum(v.status == PASSED for v in verdicts)
        message = (f"{passed} of {len(cases)} cases passed; case '{first.case.name}': "
                   f"{first.message}")
    else:
        message = first.message
    return row(score.status, score.earned, message), verdicts, score.explanation


def _judge_case(exercise: Exercise, case: Case, expected: Any,
                reported: tuple[str, Any] | None, outcome: SandboxOutcome) -> CaseVerdict:
    if reported is None:
        if outcome.status == sandbox.OK:
            return CaseVerdict(case, ERROR, "no result came back for this case")
        return CaseVerdict(case, outcome.status, outcome.message)
    kind, value = reported
    if kind != "output":
        return CaseVerdict(case, _CASE_STATUS[kind], _clean(value))
    try:
        diagnosis, part = diagnosis_parts(exercise.compare(case, expected, value))
    except Exception:  # the data came from the sandbox: any shape is possible
        return CaseVerdict(case, FAILED, "the returned data could not be compared "
                           "(wrong structure)")
    if not same_structure(expected, value):
        # compare() trusts its input; a forged result must match the expected layout exactly,
        # and a result of another layout is wrong in what it computes, whatever compare says.
        if diagnosis is None:
            return CaseVerdict(case, FAILED, "the returned data do not have the expected "
                               "structure")
        return CaseVerdict(case, FAILED, _clean(diagnosis))
    if diagnosis is None:
        return CaseVerdict(case, PASSED, "")
    return CaseVerdict(case, FAILED, _clean(diagnosis), part)


def same_structure(expected: Any, got: Any) -> bool:
    """True when ``got`` has exactly the layout of ``expected``: the same dict keys, list
    lengths and kinds of leaves (numbers, booleans, strings, None)."""
    if expected is None or isinstance(expected, bool):
        return type(got) is type(expected)
    if isinstance(expected, (int, float)):
        return isinstance(got, (int, float)) and not isinstance(got, bool)
    if isinstance(expected, str):
        return isinstance(got, str)
    if isinstance(expected, list):
        return (isinstance(got, list) and len(got) == len(expected)
                and all(same_structure(e, g) for e, g in zip(expected, got, strict=True)))
    if isinstance(expected, dict):
        return (isinstance(got, dict) and set(got) == set(expected)
                and all(same_structure(expected[k], got[k]) for k in expected))
    return False


def _clean(text: Any, limit: int = 400) -> str:
    """Student-influenced text on one line, without control characters, bounded."""
    text = re.sub(r"[\x00-\x1f\x7f]+", " ", str(text)).strip()
    return text if len(text) <= limit else text[:limit - 3] + "..."


# --------------------------------------------------------------------------------------------
# Assembling and writing the outputs
# --------------------------------------------------------------------------------------------

def _assemble(results: list[_NotebookResult]
              ) -> tuple[list[GradeRow], dict[str, str], list[_NotebookResult]]:
    by_student: dict[str, list[_NotebookResult]] = {}
    for result in results:
        by_student.setdefault(result.student, []).append(result)
    rows: list[GradeRow] = []
    feedback: dict[str, str] = {}
    every_kept: list[_NotebookResult] = []
    for student in sorted(by_student):
        submitted = sorted(by_student[student], key=_order)
        kept = _best_per_lesson(submitted)
        every_kept.extend(kept)
        student_rows = [r for result in kept for r in result.rows]
        earned = sum(r.points for r in student_rows)
        possible = sum(r.max_points for r in student_rows)
        status = PASSED if possible and earned >= possible else (PARTIAL if earned else FAILED)
        lessons = ";".join(sorted({r.lesson for r in student_rows if r.lesson}))
        total = GradeRow(student, lessons, TOTAL, round(earned, 4), possible, status, "")
        rows.extend(student_rows + [total])
        feedback[student] = _feedback_text(student, kept, total, submitted)
    return rows, feedback, every_kept


def _order(result: _NotebookResult) -> tuple[str, str, str]:
    return result.file_name, result.source, result.lesson


def _best_per_lesson(results: list[_NotebookResult]) -> list[_NotebookResult]:
    """One result per lesson (the best scoring notebook); ungraded notebooks are all kept."""
    best: dict[str, _NotebookResult] = {}
    kept: list[_NotebookResult] = []
    for result in sorted(results, key=_order):
        if not result.lesson:
            kept.append(result)
            continue
        score = sum(r.points for r in result.rows)
        if result.lesson not in best or score > sum(r.points for r in best[result.lesson].rows):
            best[result.lesson] = result
    return kept + [best[lesson] for lesson in sorted(best)]


def _feedback_text(student: str, kept: list[_NotebookResult], total: GradeRow,
                   submitted: list[_NotebookResult]) -> str:
    lines = [f"# Feedback for {_clean(student)}", "",
             f"**Total: {_fmt(total.points)} / {_fmt(total.max_points)}**", ""]
    dropped = [r.file_name for r in submitted if r not in kept]
    if dropped:
        lines += [f"Other notebooks for the same lesson, not counted (a better one was): "
                  f"{', '.join(_clean(name) for name in dropped)}", ""]
    for result in kept:
        lines.append(f"## {result.lesson or 'not graded'} ({_clean(result.file_name)})")
        lines.append("")
        for row in result.rows:
            if not row.exercise:
                lines += [f"{row.status}: {row.message}", ""]
                continue
            lines += [f"### {row.exercise}: {_fmt(row.points)} / {_fmt(row.max_points)} "
                      f"({row.status})", ""]
            verdicts = result.verdicts.get(row.exercise, [])
            failures = [v for v in verdicts if v.status != PASSED]
            explanation = result.explanations.get(row.exercise)
            if explanation:
                lines += [f"Score: {explanation}.", ""]
            if not verdicts:
                lines += [row.message, ""]
            elif not failures:
                lines += [f"All {len(verdicts)} cases passed.", ""]
            elif row.status != FAILED and len({v.message for v in failures}) == 1:
                # Not implemented, timed out...: one sentence says it for every case.
                count = f"{len(failures)} of {len(verdicts)} cases failed"
                lines += [f"{count}: {failures[0].message}", ""]
            else:
                lines += _case_lines(failures) + [""]
    lines += ["---", "", RULE]
    return "\n".join(lines).rstrip() + "\n"


def _case_lines(failures: list[CaseVerdict]) -> list[str]:
    lines = []
    for verdict in failures:
        part = " in what it logs" if verdict.part != "computed" else ""
        group = (f", group '{_clean(verdict.case.group)}'" if verdict.case.group else "")
        lines.append(f"- case '{_clean(verdict.case.name)}' ({verdict.status}{part}{group})")
        lines.append(f"  - input: `{_clean(describe_inputs(verdict.case.inputs), 300)}`")
        lines.append(f"  - {verdict.message}")
        if verdict.case.hint and verdict.status == FAILED:
            lines.append(f"  - hint: {verdict.case.hint}")
    return lines


def _fmt(value: float) -> str:
    return f"{round(value, 3):g}"


def _csv_text(value: str) -> str:
    # A spreadsheet would run a cell starting with these as a formula (CSV injection).
    return "'" + value if value[:1] in ("=", "+", "-", "@", "\t", "\r") else value


def _write_outputs(out_dir: Path, feedback_dir: Path, rows: Iterable[GradeRow],
                   feedback: dict[str, str], seed: int) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for row in rows:
        writer.writerow([_csv_text(row.student), row.lesson, row.exercise, _fmt(row.points),
                         _fmt(row.max_points), row.status, _csv_text(row.message), seed])
    atomic_write_bytes(out_dir / "grades.csv", buffer.getvalue().encode("utf-8"))
    used: set[str] = set()
    for student, text in feedback.items():
        name = feedback_file_name(student, used)
        used.add(name)
        atomic_write_bytes(feedback_dir / name, text.encode("utf-8"))


def feedback_file_name(student: str, taken: set[str] | None = None) -> str:
    """``<student>.md`` made safe as a file name (and unique among ``taken``)."""
    base = re.sub(r"[^A-Za-z0-9._-]", "_", student).lstrip(".") or "student"
    name, number = f"{base}.md", 2
    while taken and name in taken:
        name, number = f"{base}-{number}.md", number + 1
    return name
