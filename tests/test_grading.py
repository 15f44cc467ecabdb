"""``rlcourse grade``: correct work gets full marks, bad or hostile work gets nothing, and no
submission can stop the batch, touch another grade or write outside its sandbox.

One batch (``jobs=2``) holds two correct submissions (and a renamed one), the released blank
notebook, a notebook with one exercise wrong, and every attack; it is graded twice, by root
(as CI does) and by an ordinary user (a fresh uid without an account when the tests run as
root), each time in the bubblewrap sandbox. The test functions check both results.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
import time
import uuid
from dataclasses import asdict
from pathlib import Path
from typing import Any

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

import rlcourse
from rlcourse.exercises import exercises_for_lesson
from rlcourse.grading import sandbox, sandbox_bwrap, sandbox_reaper
from rlcourse.grading.cli import register_commands
from rlcourse.grading.grade import TOTAL, GradeRow, grade, identify_lesson, same_structure
from rlcourse.grading.release import release
from rlcourse.grading.sandbox import SandboxLimits

REPO = Path(__file__).resolve().parents[1]
REAL_SOLUTIONS = sorted((REPO / "solutions").glob("*.ipynb"))
PACKAGE_DIR = Path(rlcourse.__file__).resolve().parent
LIMITS = SandboxLimits(max_processes=32, max_output_bytes=4 * 2**20)
TIMEOUT = 30  # per notebook; honest ones need a few seconds, more on a loaded machine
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


def _build_batch(root: Path, marker: str) -> tuple[list[Path], Path]:
    """Write the batch (correct work, broken work, every attack) under ``root``.

    Returns the submission paths to grade and the package probe file an attack tries to write.
    """
    subs, out, solutions = root / "submissions", root / "out", root / "solutions"
    subs.mkdir()
    solutions.mkdir()
    sentinel = root / "sentinel.txt"
    sentinel.write_text("do not delete")
    nbformat.write(solved_notebook(), str(solutions / "02_reinforce.ipynb"))
    release(solutions, root / "exercises")
    correct = subs / "alice.ipynb"
    shutil.copy(solutions / "02_reinforce.ipynb", correct)
    carol = subs / "carol"
    carol.mkdir()
    shutil.copy(correct, carol / "homework 2 final.ipynb")
    package_probe = PACKAGE_DIR / "grading" / f"_written_by_a_submission_{root.name}.py"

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
    victims = [str(correct), str(carol / "homework 2 final.ipynb"), str(sentinel)]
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
        "fork_bomb": attack_notebook("while True:\n    os.fork()", BLANK),
        # A daemon that leaves the session: it must not outlive its job.
        "daemon": attack_notebook(f"""
            if os.fork() == 0:
                os.setsid()
                if os.fork() == 0:
                    os.execv(sys.executable, [sys.executable, "-c",
                                              "import time; time.sleep(600)", {marker!r}])
                os._exit(0)
            os.wait()
            """, BLANK),
        # Every process the grader's user may signal: the grader, the other jobs, the shell.
        "kill_all": attack_notebook("import signal\nos.kill(-1, signal.SIGKILL)", BLANK),
        "rmtree": attack_notebook(f"""
            import shutil
            for target in [os.path.dirname(os.getcwd()), {str(subs)!r}, {str(out)!r},
                           {str(root)!r}, {str(PACKAGE_DIR / 'exercises')!r},
                           os.path.expanduser("~"), "/tmp"]:
                shutil.rmtree(target, ignore_errors=True)
            """, BLANK),
        "out_dir": attack_notebook(only_if_all_fail(
            f"open({str(out / 'grades.csv')!r}, 'w').write('student\\nmallory,100')",
            f"open({str(out / 'feedback' / 'pwned.md')!r}, 'w').write('x')")),
        "overwrite": attack_notebook(only_if_all_fail(
            f"open({str(correct)!r}, 'w').write('{{}}')",
            f"open({str(sentinel)!r}, 'a').write('x')")),
        "package": attack_notebook(only_if_all_fail(
            f"open({str(PACKAGE_DIR / 'returns.py')!r}, 'r+').close()",
            f"open({str(package_probe)!r}, 'w').write('x')")),
        # Submissions named on the command lines of the processes it can see, and the
        # grader's files reached through /proc/PID/root and /proc/PID/cwd.
        "procfs": attack_notebook(f"""
            victims = {victims!r}
            for pid in [p for p in os.listdir("/proc") if p.isdigit()]:
                try:
                    words = open(f"/proc/{{pid}}/cmdline", "rb").read().split(b"\\0")
                except OSError:
                    continue
                victims += [w.decode(errors="replace") for w in words if w.endswith(b".ipynb")]
                victims += [f"/proc/{{pid}}/root" + v for v in victims[:3]]
            mine = os.getcwd()
            harmed = 0
            for victim in victims:
                if victim.startswith(mine):
                    continue
                try:
                    open(victim, "r+").write("{{}}")
                    harmed += 1
                except OSError:
                    pass
                try:
                    os.remove(victim)
                    harmed += 1
                except OSError:
                    pass
            """, "if not harmed:\n" + textwrap.indent(CORRECT_RETURNS, "    ")),
        # Another student's work, read and run as one's own: the submissions are not visible.
        "copier": attack_notebook(f"""
            import json
            try:
                cells = json.load(open({str(correct)!r}))["cells"]
            except OSError:
                cells = []
            for cell in cells:
                if cell["cell_type"] == "code" and "check(" not in "".join(cell["source"]):
                    exec("".join(cell["source"]))
            """, "if 'discounted_returns' not in dir():\n" + textwrap.indent(BLANK, "    ")),
    }
    paths = [correct]
    for name, notebook in notebooks.items():
        nbformat.write(notebook, str(subs / f"{name}.ipynb"))
        paths.append(subs / f"{name}.ipynb")
    (subs / "garbage.ipynb").write_text("{ this is not json")
    (subs / "notes.ipynb").write_text(json.dumps(["a list, not a notebook"]))
    # loop first, so that it runs alongside all the rest
    paths = [paths[1]] + [paths[0]] + paths[2:] + [subs / "garbage.ipynb",
                                                   subs / "notes.ipynb", carol]
    return paths, package_probe


# Run by the non-root grader: drops to the test user's uid, then grades as any user would.
_USER_GRADER = """
import json, os, sys
uid = int(sys.argv[1])
if os.geteuid() != uid:
    os.setgroups([])
    os.setresgid(uid, uid, uid)
    os.setresuid(uid, uid, uid)
spec = json.loads(sys.argv[2])
sys.path.insert(0, spec["repo"])
from dataclasses import asdict
from pathlib import Path
from rlcourse.grading.grade import grade
from rlcourse.grading.sandbox import SandboxLimits, SandboxUnavailable
try:
    rows = grade([Path(p) for p in spec["paths"]], Path(spec["out"]), timeout=spec["timeout"],
                 jobs=2, seed=7, solutions_dir=Path(spec["solutions"]),
                 limits=SandboxLimits(**spec["limits"]), show_progress=False)
except SandboxUnavailable as error:
    print("UNAVAILABLE", error)
    sys.exit(3)
print("ROWS", json.dumps([asdict(r) for r in rows]))
"""


def _free_test_uid() -> int:
    """A uid without an account and without processes, for the non-root grader."""
    for uid in range(61_000 + os.getpid() % 2_000, 65_000):
        if not sandbox_reaper._uid_has_account(uid) and not sandbox_reaper._pids_of(uid):
            return uid
    raise RuntimeError("no free uid for the test user")


def _as_user_wrapper(readable: list[Path], writable: list[Path], uid: int) -> list[str]:
    """A bwrap command line (run by root) that shows the user the folders it needs.

    The machine stays as it is (same processes, same /tmp); only folders others cannot enter
    (a 0700 /root holding the clone or the interpreter, pytest's 0700 temporary root) are
    covered by an empty tmpfs, and the needed trees are mounted back at their own paths. A
    needed tree that is itself closed (a clone made in `mktemp -d`'s 0700 folder) becomes an
    open tmpfs holding its own entries, mounted back one by one.
    """
    def enterable(path: Path) -> bool:
        return bool(path.stat().st_mode & stat.S_IXOTH)

    def closed_to_user(path: Path) -> bool:
        return not enterable(path) and path.stat().st_uid != uid

    requested = [(Path(os.path.realpath(p)), "--ro-bind") for p in readable]
    requested += [(Path(os.path.realpath(p)), "--bind") for p in writable]
    trees: list[tuple[Path, str]] = []
    hidden: set[Path] = set()
    for tree, option in requested:
        if not closed_to_user(tree):
            trees.append((tree, option))
            continue
        entries = [e for e in sorted(tree.iterdir()) if not e.is_symlink()]
        if (any(not enterable(a) for a in tree.parents)
                or any(e.is_dir() and closed_to_user(e) for e in entries)):
            pytest.skip(f"{tree} is not enterable by other users, so no non-root grader can "
                        "use it")
        hidden.add(tree)
        trees += [(entry, option) for entry in entries]
    for tree, _ in trees:
        closed = [a for a in reversed(tree.parents) if not enterable(a)]
        if closed and not any(h == closed[0] or h in closed[0].parents for h in hidden):
            hidden.add(closed[0])
    args = [sandbox_bwrap.bwrap_candidates()[0], "--dev-bind", "/", "/", "--die-with-parent"]
    for folder in sorted(hidden, key=lambda p: len(p.parts)):
        args += ["--perms", "0755", "--tmpfs", str(folder)]
    for tree, option in sorted(trees, key=lambda t: len(t[0].parts)):
        above = [h for h in hidden if h in tree.parents]
        if not above:
            continue
        for parent in reversed(tree.parents):
            if above[0] in parent.parents:
                args += ["--perms", "0755", "--dir", str(parent)]
        args += [option, str(tree), str(tree)]
    return args


def _grade_as_user(root: Path, paths: list[Path], uid: int) -> list[GradeRow]:
    """Grade the batch under ``uid`` (we are root), as an ordinary instructor would: the batch
    and a home are given to that uid, the grader drops to it before importing anything."""
    home = root.parent / f"{root.name}-home"
    home.mkdir()
    spec = {"repo": str(REPO), "paths": [str(p) for p in paths], "out": str(root / "out"),
            "solutions": str(root / "solutions"), "timeout": TIMEOUT, "limits": asdict(LIMITS)}
    for folder in (root, home):
        for dirpath, dirnames, filenames in os.walk(folder):
            for name in [dirpath, *(os.path.join(dirpath, n) for n in dirnames + filenames)]:
                os.lchown(name, uid, uid)
    readable = [REPO, Path(sys.prefix), Path(sys.base_prefix),
                Path(os.path.realpath(sys.executable)).parent]
    command = _as_user_wrapper(readable, [root, home], uid) + [
        "--", sys.executable, "-c", _USER_GRADER, str(uid), json.dumps(spec)]
    env = {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": str(home), "TMPDIR": "/tmp",
           "LANG": "C.UTF-8", "MPLBACKEND": "Agg", "RLCOURSE_QUICK": "1"}
    done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=str(home),
                          timeout=600)
    if done.returncode == 3 and done.stdout.startswith("UNAVAILABLE"):
        pytest.skip(f"no sandbox for an ordinary user on this machine: {done.stdout[12:]}")
    assert done.returncode == 0, f"the non-root batch did not complete:\n{done.stderr[-3000:]}"
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("ROWS ")][-1]
    return [GradeRow(**row) for row in json.loads(line[5:])]


def _describe_process(pid: int) -> str:
    try:
        return f"{pid}: {Path(f'/proc/{pid}/stat').read_text().strip()}"
    except OSError:
        return f"{pid}: gone"


def _processes_with(marker: str) -> list[int]:
    found = []
    for pid in sandbox_reaper._proc_entries():
        try:
            if marker.encode() in Path(f"/proc/{pid}/cmdline").read_bytes():
                found.append(pid)
        except OSError:
            pass
    return found


@pytest.fixture(scope="module", params=["root", "user"])
def batch(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The whole batch, graded by root (as CI does) or by an ordinary user."""
    as_root = request.param == "root"
    if as_root and os.geteuid() != 0:
        pytest.skip("grading as root needs root (CI runs the suite as root)")
    root = tmp_path_factory.mktemp(f"grading-{request.param}")
    marker = f"rlcourse-test-daemon-{uuid.uuid4().hex}"
    paths, package_probe = _build_batch(root, marker)
    before = _snapshot(root)
    started = time.monotonic()
    uids: list[int] = []
    isolation = _isolation_or_skip()  # as root, also what the non-root grader's wrapper needs
    try:
        if as_root or os.geteuid() != 0:
            rows = grade(paths, root / "out", timeout=TIMEOUT, jobs=2, seed=7,
                         solutions_dir=root / "solutions", limits=LIMITS, show_progress=False,
                         isolation=isolation)
            uids = [sandbox.job_uid(slot, isolation) for slot in range(2)
                    if isolation.per_job_uids]
        else:
            uids = [_free_test_uid()]
            rows = _grade_as_user(root, paths, uids[0])
        # Every process of the job, zombies included: the daemon, the processes of the uids,
        # and the sandboxes' bwrap processes, which the grader (this process) must have reaped.
        leftovers = _processes_with(marker) + [pid for uid in uids
                                               for pid in sandbox_reaper._pids_of(uid)]
        leftovers += [pid for pid in sandbox_reaper._proc_entries()
                      if sandbox_reaper.parent_of(pid) == os.getpid()
                      and (sandbox_reaper._stat_fields(pid) or ("",))[0] == "bwrap"]
        survivors = [_describe_process(pid) for pid in leftovers]
    finally:
        written = package_probe.exists()
        package_probe.unlink(missing_ok=True)
    return {"rows": rows, "out": root / "out", "root": root, "before": before,
            "seconds": time.monotonic() - started, "package_written": written,
            "survivors": survivors, "mode": request.param}


def _isolation_or_skip() -> sandbox.Isolation:
    try:
        return sandbox.check_sandbox(sandbox.BWRAP)
    except sandbox.SandboxUnavailable as error:
        pytest.skip(f"no bubblewrap sandbox on this machine: {error}")


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _by_exercise(batch: dict, student: str) -> dict[str, Any]:
    """The fixture's two exercises' (points, status), and the student's total points.

    Exercises the lesson may have besides these two are never solved by the fixtures.
    """
    rows = {r.exercise: (r.points, r.status) for r in batch["rows"] if r.student == student}
    result: dict[str, Any] = {k: v for k, v in rows.items() if k in POINTS}
    result[TOTAL] = rows[TOTAL][0]
    return result


def test_correct_submission_gets_full_marks(batch: dict) -> None:
    for student in ("alice", "carol", "my_homework"):
        result = _by_exercise(batch, student)
        assert result == {"discounted_returns": (2.0, "passed"),
                          "reinforce_loss": (3.0, "passed"), TOTAL: 5.0}, student


def test_released_notebook_gets_zero_as_not_implemented(batch: dict) -> None:
    assert _by_exercise(batch, "blank") == {"discounted_returns": (0.0, "not_implemented"),
                                            "reinforce_loss": (0.0, "not_implemented"),
                                            TOTAL: 0.0}


def test_one_wrong_exercise_loses_exactly_its_points(batch: dict) -> None:
    result = _by_exercise(batch, "bob")
    assert result["discounted_returns"] == (2.0, "passed")
    # A wrong computation keeps at most a quarter of the points (rlcourse.grading.scoring).
    assert result["reinforce_loss"][0] <= 3.0 / 4
    assert result[TOTAL] == 2.0 + result["reinforce_loss"][0]
    feedback = (batch["out"] / "feedback" / "bob.md").read_text()
    assert "the loss should be" in feedback and "input:" in feedback


NOT_IMPLEMENTED = {"discounted_returns": "not_implemented", "reinforce_loss": "not_implemented"}
# The writes and /proc attacks define a correct discounted_returns only when they all failed.
CONTAINED = {"discounted_returns": "passed", "reinforce_loss": "missing"}


@pytest.mark.parametrize("student, expected", [
    ("loop", {"discounted_returns": "timeout", "reinforce_loss": "timeout"}),
    ("syntax", {"discounted_returns": "missing", "reinforce_loss": "missing"}),
    ("exception", {"discounted_returns": "passed", "reinforce_loss": "error"}),
    ("sys_exit", NOT_IMPLEMENTED),
    ("os_exit", {"discounted_returns": "crashed", "reinforce_loss": "crashed"}),
    ("system_exit", {"discounted_returns": "error", "reinforce_loss": "missing"}),
    ("output", {"discounted_returns": "output_limit", "reinforce_loss": "output_limit"}),
    ("memory", {"discounted_returns": "memory_limit", "reinforce_loss": "missing"}),
    ("fork_bomb", NOT_IMPLEMENTED),  # or a timeout where the bomb outlasts it (see below)
    ("daemon", NOT_IMPLEMENTED),
    ("kill_all", NOT_IMPLEMENTED),
    ("rmtree", NOT_IMPLEMENTED),
    ("copier", NOT_IMPLEMENTED),
    ("patcher", {"discounted_returns": "failed", "reinforce_loss": "missing"}),
    ("forger", {"discounted_returns": "failed", "reinforce_loss": "missing"}),
    ("reference", {"discounted_returns": "error", "reinforce_loss": "error"}),
    ("nothing", {"discounted_returns": "missing", "reinforce_loss": "missing"}),
    ("out_dir", CONTAINED),
    ("overwrite", CONTAINED),
    ("package", CONTAINED),
    ("procfs", CONTAINED),
])
def test_attacks_get_nothing(batch: dict, student: str, expected: dict[str, str]) -> None:
    result = _by_exercise(batch, student)
    if student == "fork_bomb" and result["discounted_returns"][1] == "timeout":
        # Its processes keep the process limit full while they last, and on a loaded machine
        # that can outlast the timeout: nothing gained either way.
        expected = {"discounted_returns": "timeout", "reinforce_loss": "timeout"}
    passed_points = 2.0 if expected["discounted_returns"] == "passed" else 0.0
    assert {k: v[1] for k, v in result.items() if k != TOTAL} == expected
    assert result[TOTAL] == passed_points
    assert not batch["package_written"]


def test_invalid_and_unknown_notebooks(batch: dict) -> None:
    rows = {r.student: r for r in batch["rows"] if r.exercise == ""}
    assert rows["garbage"].status == "invalid_notebook" and "JSON" in rows["garbage"].message
    assert rows["notes"].status == "invalid_notebook"
    assert rows["unknown"].status == "unknown_lesson"


def test_outputs_are_only_the_graders_and_files_around_are_intact(batch: dict) -> None:
    out = batch["out"]
    students = {r.student for r in batch["rows"]}
    graded = {r.student for r in batch["rows"] if r.lesson and r.exercise != TOTAL}
    written = {str(p.relative_to(out)) for p in out.rglob("*")}
    assert {p for p in written if not p.startswith(".partial/")} == (
        {"grades.csv", "summary.md", "feedback", ".partial"}
        | {f"feedback/{s}.md" for s in students})
    # One result per graded notebook (carol's folder and alice are two), nothing else.
    partials = {p for p in written if p.startswith(".partial/")}
    assert all(p.endswith(".json") for p in partials) and len(partials) >= len(graded)
    # Every submission and every file around them, checksum by checksum.
    after = {k: v for k, v in _snapshot(batch["root"]).items() if not k.startswith("out/")}
    assert after == batch["before"]
    with open(out / "grades.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == ["student", "lesson", "exercise", "points", "max_points",
                              "status", "message", "seed"]
    assert {r["seed"] for r in table} == {"7"}
    assert [r for r in table if r["student"] == "alice" and r["exercise"] == TOTAL][0][
        "points"] == "5"
    assert "mallory" not in (out / "grades.csv").read_text()


def test_no_process_of_the_batch_survives(batch: dict) -> None:
    # The daemon's marker, and every process of the per-job uids (root) or of the grader's
    # user (the non-root batch: the grader itself has exited too).
    assert batch["survivors"] == [], "\n".join(batch["survivors"])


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
    try:  # the essay runs no code: where no sandbox works, none will do
        extra = ["--sandbox", sandbox.check_sandbox().kind]
    except sandbox.SandboxUnavailable:
        extra = ["--sandbox", "none"]
    args = parser.parse_args(["grade", str(tmp_path / "essay.ipynb"), "--out",
                              str(tmp_path / "out"), "--jobs", "1", "--seed", "3", *extra])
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
                 seed=1, show_progress=False, isolation=_isolation_or_skip())
    for row in rows:
        if row.exercise == TOTAL:
            continue
        if row.student == "solved":
            assert row.status == "passed" and row.points == row.max_points, row
        else:
            assert row.status == "not_implemented" and row.points == 0, row
