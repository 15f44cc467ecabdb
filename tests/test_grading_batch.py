"""A batch's grades are the same every time, a stopped batch resumes, and Ray grades alike.

One small lesson-02 batch (a correct notebook, a wrong one, the blank one, one that raises) is
graded with ``jobs=2`` in the bubblewrap sandbox: a second fresh grading gives byte-identical
outputs; a resumed one (one result and the outputs deleted) grades only the missing notebook
and writes the same bytes; the Ray backend (a local instance of 2 CPUs) writes the same
``grades.csv``.
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_notebook

import rlcourse.grading.grade as grade_module
from rlcourse.grading import sandbox
from rlcourse.grading.grade import RELEASE_SEED, TOTAL, grade
from rlcourse.grading.sandbox import SandboxLimits

LIMITS = SandboxLimits(max_processes=32, max_output_bytes=4 * 2**20)
TIMEOUT = 60
RETURNS = """\
def discounted_returns(rewards, gamma):
    returns = torch.zeros_like(rewards)
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns
"""
LOSS = """\
def reinforce_loss(log_probs, advantages, num_episodes):
    return -(log_probs * advantages.detach()).sum() / num_episodes
"""


def _notebook(*cells: str) -> nbformat.NotebookNode:
    notebook = new_notebook(cells=[new_code_cell("import torch")]
                            + [new_code_cell(c) for c in cells])
    notebook.cells[0].metadata = {"nbgrader": {"grade": False, "grade_id": "discounted_returns",
                                               "solution": True, "schema_version": 3}}
    return notebook


def _isolation() -> sandbox.Isolation:
    try:
        return sandbox.check_sandbox(sandbox.BWRAP)
    except sandbox.SandboxUnavailable as error:
        pytest.skip(f"no bubblewrap sandbox on this machine: {error}")


def _outputs(out: Path) -> dict[str, bytes]:
    """Every file ``grade`` wrote but the ``.partial`` results."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and ".partial" not in p.parts}


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("grading-batch")
    subs = root / "subs"
    subs.mkdir()
    notebooks = {
        "alice": _notebook(RETURNS, LOSS),
        "bob": _notebook(RETURNS, LOSS.replace(".sum() / num_episodes", ".mean()")),
        "blank": _notebook("def discounted_returns(rewards, gamma):\n"
                           "    raise NotImplementedError()"),
        "erin": _notebook(RETURNS.replace("gamma * running", "gamma * running + 1"),
                          "def reinforce_loss(*args):\n    raise ValueError('no')"),
    }
    paths = []
    for name, notebook in notebooks.items():
        nbformat.write(notebook, str(subs / f"{name}.ipynb"))
        paths.append(subs / f"{name}.ipynb")
    isolation = _isolation()
    rows = grade(paths, root / "out", timeout=TIMEOUT, jobs=2, limits=LIMITS,
                 show_progress=False, isolation=isolation)
    return {"root": root, "paths": paths, "rows": rows, "isolation": isolation,
            "out": root / "out", "outputs": _outputs(root / "out")}


def test_grades_follow_the_rule_and_record_the_seed(batch: dict) -> None:
    rows = {(r.student, r.exercise): r for r in batch["rows"]}
    for exercise in ("discounted_returns", "reinforce_loss"):
        assert rows[("alice", exercise)].status == "passed"
        assert rows[("alice", exercise)].points == rows[("alice", exercise)].max_points > 0
    bob = rows[("bob", "reinforce_loss")]
    assert 0 < bob.points <= bob.max_points / 4  # a wrong computation
    assert rows[("erin", "reinforce_loss")].status == "error"
    assert rows[("blank", "discounted_returns")].status == "not_implemented"
    with open(batch["out"] / "grades.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert {r["seed"] for r in table} == {str(RELEASE_SEED)}
    assert [r["student"] for r in table if r["exercise"] == TOTAL] == [
        "alice", "blank", "bob", "erin"]
    feedback = (batch["out"] / "feedback" / "bob.md").read_text()
    assert "Score: what it computes is wrong" in feedback and "How points are given" in feedback
    summary = (batch["out"] / "summary.md").read_text()
    assert "| 02_reinforce | reinforce_loss | 4 |" in summary
    assert "reinforce_loss: reinforce_loss raised ValueError: no" in summary


def test_the_same_batch_gets_byte_identical_outputs(batch: dict) -> None:
    again = batch["root"] / "again"
    grade(batch["paths"], again, timeout=TIMEOUT, jobs=2, limits=LIMITS, show_progress=False,
          isolation=batch["isolation"])
    assert _outputs(again) == batch["outputs"]


def test_a_stopped_batch_resumes_grading_only_what_is_missing(
        batch: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    resumed = batch["root"] / "resumed"
    shutil.copytree(batch["out"], resumed)
    partials = sorted((resumed / ".partial").glob("*.json"))
    assert len(partials) == len(batch["paths"])
    partials[0].unlink()
    for path in [resumed / "grades.csv", resumed / "summary.md",
                 *(resumed / "feedback").iterdir()]:
        path.unlink()
    graded: list[str] = []
    real = grade_module.grade_submission

    def counting(task: dict, *args: object) -> str:
        graded.append(task["student"])
        return real(task, *args)

    monkeypatch.setattr(grade_module, "grade_submission", counting)
    grade(batch["paths"], resumed, timeout=TIMEOUT, jobs=2, limits=LIMITS, show_progress=False,
          isolation=batch["isolation"])
    assert len(graded) == 1
    assert _outputs(resumed) == batch["outputs"]
    assert sorted(p.name for p in (resumed / ".partial").glob("*.json")) == sorted(
        p.name for p in (batch["out"] / ".partial").glob("*.json"))


def test_ray_backend_writes_the_same_grades(batch: dict) -> None:
    pytest.importorskip("ray")
    out = batch["root"] / "ray"
    grade(batch["paths"], out, timeout=TIMEOUT, jobs=2, limits=LIMITS, show_progress=False,
          isolation=sandbox.BWRAP, backend="ray")
    assert (out / "grades.csv").read_bytes() == batch["outputs"]["grades.csv"]
    assert _outputs(out) == batch["outputs"]


def test_one_bug_is_charged_once_on_the_exercise_where_it_is_made(tmp_path: Path) -> None:
    """Lesson 07's solved notebook with one bug in td3_target (the terminal flag ignored):
    td3_target keeps at most a quarter of its points; ddpg_update, which calls it, is graded
    with the reference td3_target and keeps all of its own."""
    solved = Path(__file__).parents[1] / "solutions" / "07_ddpg_td3.ipynb"
    notebook = nbformat.read(str(solved), as_version=4)
    right = "config.gamma * (1.0 - sample.terminated) * values.min(dim=0).values"
    cells = [cell for cell in notebook.cells if right in cell.source]
    assert len(cells) == 1
    cells[0].source = cells[0].source.replace(right, "config.gamma * values.min(dim=0).values")
    nbformat.write(notebook, str(tmp_path / "student.ipynb"))
    rows = grade([tmp_path / "student.ipynb"], tmp_path / "out", timeout=TIMEOUT, jobs=1,
                 limits=LIMITS, show_progress=False, isolation=_isolation())
    by_exercise = {row.exercise: row for row in rows}
    target, update = by_exercise["td3_target"], by_exercise["ddpg_update"]
    assert target.points <= target.max_points / 4, target
    assert update.points == update.max_points and update.status == "passed", update
