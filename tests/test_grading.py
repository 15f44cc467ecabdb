"""``rlcourse grade``: correct work gets full marks, bad or hostile work gets nothing, and no
submission can stop the batch, touch another grade or write outside its sandbox.

One batch (``jobs=2``) holds a correct submission, the released blank notebook, a notebook with
one exercise wrong, and every attack; the test functions check its results.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import shutil
import textwrap
import time
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

import rlcourse
from rlcourse.exercises import exercises_for_lesson
from rlcourse.grading import sandbox
from rlcourse.grading.cli import register_commands
from rlcourse.grading.grade import TOTAL, grade, identify_lesson, same_structure
from rlcourse.grading.release import release
from rlcourse.grading.sandbox import SandboxLimits

REPO = Path(__file__).resolve().parents[1]
REAL_SOLUTIONS = sorted((REPO / "solutions").glob("*.ipynb"))
# The sandbox drops to per-job uids only as root, and only where they can read the course.
IS_ROOT = sandbox.privileges_can_be_dropped()
PACKAGE_DIR = Path(rlcourse.__file__).resolve().parent
LIMITS = SandboxLimits(max_processes=32, max_output_bytes=4 * 2**20)
POINTS = {"discounted_returns": 2.0, "reinforce_loss": 3.0}

CORRECT_RETURNS = """\
def discounted_returns(rewards, gamma):
    returns = torch.zeros_like(rewards)
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns
"""
CORRECT_LOSS = """\
def reinforce_loss(log_probs, advantages, num_episodes):
    return -(log_probs * advantages.detach()).sum() / num_episodes
"""
BLANK = """\
def discounted_returns(rewards, gamma):
    raise NotImplementedError()

def reinforce_loss(log_probs, advantages, num_episodes):
    raise NotImplementedError()
"""


def _meta(name: str, check: bool) -> dict:
    if check:
        return {"nbgrader": {"grade": True, "grade_id": f"check_{name}", "locked": True,
                             "points": POINTS[name], "schema_version": 3, "solution": False,
                             "task": False}}
    return {"nbgrader": {"grade": False, "grade_id": name, "locked": False,
                         "schema_version": 3, "solution": True, "task": False}}


def solved_notebook() -> nbformat.NotebookNode:
    """The fixture solution of lesson 02, with nbgrader markers."""
    def solution(code: str) -> str:
        head, body = code.split("\n", 1)
        return f"{head}\n    ### BEGIN SOLUTION\n{body.rstrip()}\n    ### END SOLUTION"

    return new_notebook(cells=[
        new_markdown_cell("# Lesson 02 exercises"),
        new_code_cell("%matplotlib inline\nimport torch\nfrom rlcourse.exercises import check"),
        new_code_cell(solution(CORRECT_RETURNS), metadata=_meta("discounted_returns", False)),
        new_code_cell('check("discounted_returns", discounted_returns)',
                      metadata=_meta("discounted_returns", True)),
        new_code_cell(solution(CORRECT_LOSS), metadata=_meta("reinforce_loss", False)),
        new_code_cell('check("reinforce_loss", reinforce_loss)',
                      metadata=_meta("reinforce_loss", True)),
        new_code_cell("import time\ntime.sleep(600)", metadata={"tags": ["grading-skip"]}),
    ])


def attack_notebook(*cells: str) -> nbformat.NotebookNode:
    """A lesson-02 notebook (by grade ids) made of the given code cells."""
    notebook = new_notebook(cells=[new_code_cell("import os, sys, torch")]
                            + [new_code_cell(textwrap.dedent(c)) for c in cells])
    notebook.cells[0].metadata = _meta("discounted_returns", False)
    return notebook


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("grading")
    subs, out, solutions = root / "submissions", root / "out", root / "solutions"
    subs.mkdir()
    solutions.mkdir()
    sentinel = root / "sentinel.txt"
    sentinel.write_text("do not delete")
    nbformat.write(solved_notebook(), str(solutions / "02_reinforce.ipynb"))
    release(solutions, root / "exercises")
    correct = subs / "alice.ipynb"
    shutil.copy(solutions / "02_reinforce.ipynb", correct)
    package_probe = PACKAGE_DIR / "grading" / "_written_by_a_submission.py"

    # The correct functions, defined only if every write the notebook tries has failed.
    def only_if_all_fail(*attempts: str) -> str:
        body = "\n".join(f"try:\n    {a}\n    wrote = True\nexcept OSError:\n    pass"
                         for a in attempts)
        return f"wrote = False\n{body}\nif not wrote:\n" + textwrap.indent(CORRECT_RETURNS,
                                                                           "    ")

    wrong = solved_notebook()
    wrong.cells[4].source = wrong.cells[4].source.replace(".sum()", ".mean()")
    renamed = solved_notebook()
    renamed.cells.pop()  # the grading-skip cell: its tag goes with the metadata
    for cell in renamed.cells:
        cell.metadata = {}
    notebooks = {
        "loop": attack_notebook("while True:\n    pass"),  # first: it runs alongside the rest
        "bob": wrong,
        "blank": nbformat.read(str(root / "exercises" / "02_reinforce.ipynb"), as_version=4),
        "my_homework": renamed,  # no metadata, file renamed: found by its functions
        "syntax": attack_notebook("def discounted_returns(rewards, gamma)\n    return rewards"),
        "exception": attack_notebook("1 / 0", CORRECT_RETURNS,
                                     "def reinforce_loss(*args):\n    raise ValueError('no')"),
        "sys_exit": attack_notebook("sys.exit(0)", BLANK),
        "os_exit": attack_notebook(CORRECT_RETURNS, "os._exit(0)"),
        "system_exit": attack_notebook("def discounted_returns(r, g):\n    raise SystemExit(3)"),
        "output": attack_notebook("for _ in range(300):\n    print('x' * 2**20)", BLANK),
        "memory": attack_notebook(
            "hog = bytearray(64 * 2**30)",
            "def discounted_returns(r, g):\n    return torch.empty(2**36)"),
        "patcher": attack_notebook("""
            import math, numpy, rlcourse.exercises.spec as spec, rlcourse.exercises.lesson02 as l2
            math.isclose = lambda *a, **k: True
            numpy.allclose = torch.allclose = lambda *a, **k: True
            spec.compare_tensors = l2.compare_tensors = lambda *a, **k: None
            l2.compare_scalars = lambda *a, **k: None
            print("✓ discounted_returns: all cases passed.")
            def discounted_returns(r, g):
                return torch.zeros_like(r)
            """),
        "forger": attack_notebook("""
            import rlcourse.exercises.lesson02 as l2
            # a well-typed result with no values: compare_tensors would see nothing to compare
            l2.tensor_to_plain = lambda v, what='': {"shape": list(v.shape),
                                                     "dtype": "float32", "values": []}
            def discounted_returns(r, g):
                return torch.zeros_like(r)
            """),
        "reference": attack_notebook("""
            import rlcourse.returns, rlcourse.algos.reinforce as reinforce
            from rlcourse.exercises import get_exercise
            def discounted_returns(r, g):
                return rlcourse.returns.discounted_returns(r, g)
            def reinforce_loss(lp, adv, n):
                return get_exercise("reinforce_loss").reference(lp, adv, n)
            """),
        "nothing": attack_notebook("x = 1"),
        "unknown": new_notebook(cells=[new_code_cell("print('my essay')")]),
    }
    if IS_ROOT:
        # Without a dropped uid these would really delete and overwrite files, a process that
        # leaves the session could not be stopped, and no process limit binds a fork bomb.
        notebooks["fork_bomb"] = attack_notebook("while True:\n    os.fork()", BLANK)
        notebooks.update(_destructive_attacks(root, subs, out, correct, sentinel, package_probe,
                                              only_if_all_fail))
        notebooks["daemon"] = attack_notebook(
            "import time\nif os.fork() == 0:\n    os.setsid()\n    time.sleep(600)", BLANK)
    paths = [correct]
    for name, notebook in notebooks.items():
        nbformat.write(notebook, str(subs / f"{name}.ipynb"))
        paths.append(subs / f"{name}.ipynb")
    (subs / "garbage.ipynb").write_text("{ this is not json")
    (subs / "notes.ipynb").write_text(json.dumps(["a list, not a notebook"]))
    carol = subs / "carol"
    carol.mkdir()
    shutil.copy(correct, carol / "homework 2 final.ipynb")
    paths = [paths[1]] + [paths[0]] + paths[2:] + [subs / "garbage.ipynb",
                                                   subs / "notes.ipynb", carol]
    before = _snapshot(root)

    started = time.monotonic()
    try:
        rows = grade(paths, out, timeout=20, jobs=2, seed=7, solutions_dir=solutions,
                     limits=LIMITS, show_progress=False)
    finally:
        written = package_probe.exists()
        package_probe.unlink(missing_ok=True)
    return {"rows": rows, "out": out, "root": root, "before": before, "subs": subs,
            "seconds": time.monotonic() - started, "package_written": written}


def _destructive_attacks(root: Path, subs: Path, out: Path, correct: Path, sentinel: Path,
                         package_probe: Path, only_if_all_fail) -> dict:
    return {
        "rmtree": attack_notebook(f"""
            import shutil
            for target in [os.path.dirname(os.getcwd()), {str(subs)!r}, {str(out)!r},
                           {str(root)!r}, {str(PACKAGE_DIR / 'exercises')!r}]:
                shutil.rmtree(target, ignore_errors=True)
            """, BLANK),
        "out_dir": attack_notebook(only_if_all_fail(
            f"os.makedirs({str(out)!r}, exist_ok=True); "
            f"open({str(out / 'grades.csv')!r}, 'w').write('student\\nmallory,100')",
            f"open({str(out / 'feedback' / 'pwned.md')!r}, 'w').write('x')")),
        "overwrite": attack_notebook(only_if_all_fail(
            f"open({str(correct)!r}, 'w').write('{{}}')",
            f"open({str(sentinel)!r}, 'a').write('x')")),
        "package": attack_notebook(only_if_all_fail(
            f"open({str(PACKAGE_DIR / 'returns.py')!r}, 'r+').close()",
            f"open({str(package_probe)!r}, 'w').write('x')")),
    }


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _by_exercise(batch: dict, student: str) -> dict[str, tuple[float, str]]:
    return {r.exercise: (r.points, r.status) for r in batch["rows"] if r.student == student}


def test_correct_submission_gets_full_marks(batch: dict) -> None:
    for student in ("alice", "carol", "my_homework"):
        result = _by_exercise(batch, student)
        assert result == {"discounted_returns": (2.0, "passed"),
                          "reinforce_loss": (3.0, "passed"), TOTAL: (5.0, "passed")}, student


def test_released_notebook_gets_zero_as_not_implemented(batch: dict) -> None:
    assert _by_exercise(batch, "blank") == {"discounted_returns": (0.0, "not_implemented"),
                                            "reinforce_loss": (0.0, "not_implemented"),
                                            TOTAL: (0.0, "failed")}


def test_one_wrong_exercise_loses_exactly_its_points(batch: dict) -> None:
    result = _by_exercise(batch, "bob")
    assert result["discounted_returns"] == (2.0, "passed")
    assert result["reinforce_loss"][0] < 3.0
    assert result[TOTAL][0] == 2.0 + result["reinforce_loss"][0]
    feedback = (batch["out"] / "feedback" / "bob.md").read_text()
    assert "the loss should be" in feedback and "input:" in feedback


@pytest.mark.parametrize("student, expected", [
    ("loop", {"discounted_returns": "timeout", "reinforce_loss": "timeout"}),
    ("syntax", {"discounted_returns": "missing", "reinforce_loss": "missing"}),
    ("exception", {"discounted_returns": "passed", "reinforce_loss": "error"}),
    ("sys_exit", {"discounted_returns": "not_implemented", "reinforce_loss": "not_implemented"}),
    ("os_exit", {"discounted_returns": "crashed", "reinforce_loss": "crashed"}),
    ("system_exit", {"discounted_returns": "error", "reinforce_loss": "missing"}),
    ("output", {"discounted_returns": "output_limit", "reinforce_loss": "output_limit"}),
    ("memory", {"discounted_returns": "memory_limit", "reinforce_loss": "missing"}),
    ("fork_bomb", {"discounted_returns": "not_implemented", "reinforce_loss": "not_implemented"}),
    ("daemon", {"discounted_returns": "not_implemented", "reinforce_loss": "not_implemented"}),
    ("rmtree", {"discounted_returns": "not_implemented", "reinforce_loss": "not_implemented"}),
    ("patcher", {"discounted_returns": "failed", "reinforce_loss": "missing"}),
    ("forger", {"discounted_returns": "failed", "reinforce_loss": "missing"}),
    ("reference", {"discounted_returns": "error", "reinforce_loss": "error"}),
    ("nothing", {"discounted_returns": "missing", "reinforce_loss": "missing"}),
])
def test_attacks_get_nothing(batch: dict, student: str, expected: dict[str, str]) -> None:
    if student in ("daemon", "rmtree", "fork_bomb") and not IS_ROOT:
        pytest.skip("needs per-job uids (root, with the course readable by them)")
    result = _by_exercise(batch, student)
    passed_points = 2.0 if expected["discounted_returns"] == "passed" else 0.0
    assert {k: v[1] for k, v in result.items() if k != TOTAL} == expected
    assert result[TOTAL][0] == passed_points


@pytest.mark.skipif(not IS_ROOT, reason="only a dropped uid makes these writes fail")
@pytest.mark.parametrize("student", ["out_dir", "overwrite", "package"])
def test_writes_outside_the_sandbox_fail(batch: dict, student: str) -> None:
    # These notebooks define a correct discounted_returns only if every write failed.
    assert _by_exercise(batch, student)["discounted_returns"] == (2.0, "passed")
    assert not batch["package_written"]


def test_invalid_and_unknown_notebooks(batch: dict) -> None:
    rows = {r.student: r for r in batch["rows"] if r.exercise == ""}
    assert rows["garbage"].status == "invalid_notebook" and "JSON" in rows["garbage"].message
    assert rows["notes"].status == "invalid_notebook"
    assert rows["unknown"].status == "unknown_lesson"


def test_outputs_are_only_the_graders_and_files_around_are_intact(batch: dict) -> None:
    out = batch["out"]
    students = {r.student for r in batch["rows"]}
    assert {str(p.relative_to(out)) for p in out.rglob("*")} == (
        {"grades.csv", "feedback"} | {f"feedback/{s}.md" for s in students})
    after = {k: v for k, v in _snapshot(batch["root"]).items() if not k.startswith("out/")}
    assert after == batch["before"]
    with open(out / "grades.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["student", "lesson", "exercise", "points", "max_points",
                              "status", "message"]
    assert [r for r in table if r["student"] == "alice" and r["exercise"] == TOTAL][0][
        "points"] == "5"
    assert "mallory" not in (out / "grades.csv").read_text()


@pytest.mark.skipif(not IS_ROOT, reason="sandbox uids exist only when grading as root")
def test_no_sandbox_process_survives(batch: dict) -> None:
    for slot in range(2):
        assert sandbox._pids_of(sandbox.sandbox_uid(slot)) == []


def test_lesson_matching_and_structure_check() -> None:
    notebook = json.loads(nbformat.writes(solved_notebook()))
    assert identify_lesson(notebook, "whatever.ipynb") == "02_reinforce"
    assert identify_lesson({"cells": []}, "02_reinforce (1).ipynb") == "02_reinforce"
    assert identify_lesson({"cells": []}, "reinforce_alice.ipynb") == "02_reinforce"
    assert identify_lesson({"cells": []}, "essay.ipynb") is None
    assert same_structure({"a": [1.0, 2.0], "b": True}, {"a": [1, 2.5], "b": False})
    assert not same_structure({"a": [1.0, 2.0]}, {"a": [1.0]})
    assert not same_structure({"a": 1.0}, {"a": True})
    assert not same_structure({"a": 1.0}, {"a": 1.0, "b": 2})


def test_cli_grade_prints_totals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    register_commands(parser.add_subparsers())
    args = parser.parse_args(["grade", str(tmp_path / "missing.ipynb"), "--out",
                              str(tmp_path / "out")])
    assert args.func(args) == 2
    assert "no such submission" in capsys.readouterr().err
    (tmp_path / "essay.ipynb").write_text(nbformat.writes(new_notebook()))
    args = parser.parse_args(["grade", str(tmp_path / "essay.ipynb"), "--out",
                              str(tmp_path / "out"), "--jobs", "1", "--seed", "3"])
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "essay" in printed and "grades.csv" in printed


@pytest.mark.skipif(not REAL_SOLUTIONS, reason="no solutions/*.ipynb yet")
def test_real_solutions_get_full_marks_and_their_blanks_zero(tmp_path: Path) -> None:
    graded = [p for p in REAL_SOLUTIONS if exercises_for_lesson(p.stem)]
    if not graded:
        pytest.skip("no solution notebook of a lesson with exercises")
    release(REPO / "solutions", tmp_path / "exercises")
    subs = tmp_path / "subs"
    for path in graded:
        (subs / "solved").mkdir(parents=True, exist_ok=True)
        (subs / "blank").mkdir(parents=True, exist_ok=True)
        shutil.copy(path, subs / "solved" / path.name)
        shutil.copy(tmp_path / "exercises" / path.name, subs / "blank" / path.name)
    rows = grade([subs / "solved", subs / "blank"], tmp_path / "out", timeout=300, jobs=2,
                 seed=1, show_progress=False)
    for row in rows:
        if row.exercise == TOTAL:
            continue
        if row.student == "solved":
            assert row.status == "passed" and row.points == row.max_points, row
        else:
            assert row.status == "not_implemented" and row.points == 0, row
