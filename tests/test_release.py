"""``rlcourse release``: solutions/ -> exercises/ blanks the solutions and stays in sync."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook, new_output

from rlcourse.grading.cli import register_commands
from rlcourse.grading.release import ReleaseError, release, release_notebook_bytes

REPO = Path(__file__).resolve().parents[1]
REAL_SOLUTIONS = sorted((REPO / "solutions").glob("*.ipynb"))


def _solution_meta(name: str) -> dict:
    return {"nbgrader": {"grade": False, "grade_id": name, "locked": False,
                         "schema_version": 3, "solution": True, "task": False}}


def _check_meta(name: str, points: int) -> dict:
    return {"nbgrader": {"grade": True, "grade_id": f"check_{name}", "locked": True,
                         "points": points, "schema_version": 3, "solution": False,
                         "task": False}}


def fixture_solution_notebook() -> nbformat.NotebookNode:
    """A small solved lesson-02 notebook following the nbgrader conventions."""
    returns = new_code_cell(
        "def discounted_returns(rewards, gamma):\n"
        "    \"\"\"G_t = r_t + gamma G_(t+1).\"\"\"\n"
        "    ### BEGIN SOLUTION\n"
        "    returns = torch.zeros_like(rewards)\n"
        "    running = 0.0\n"
        "    for t in reversed(range(len(rewards))):\n"
        "        running = rewards[t] + gamma * running\n"
        "        returns[t] = running\n"
        "    return returns\n"
        "    ### END SOLUTION", metadata=_solution_meta("discounted_returns"))
    returns.outputs = [new_output("stream", name="stdout", text="ran\n")]
    returns.execution_count = 3
    return new_notebook(cells=[
        new_markdown_cell("# REINFORCE exercises"),
        new_code_cell("import torch\nfrom rlcourse.exercises import check", execution_count=1),
        returns,
        new_code_cell('check("discounted_returns", discounted_returns)',
                      metadata=_check_meta("discounted_returns", 2)),
        new_code_cell(
            "def reinforce_loss(log_probs, advantages, num_episodes):\n"
            "    ### BEGIN SOLUTION\n"
            "    return -(log_probs * advantages.detach()).sum() / num_episodes\n"
            "    ### END SOLUTION", metadata=_solution_meta("reinforce_loss")),
        new_code_cell('check("reinforce_loss", reinforce_loss)',
                      metadata=_check_meta("reinforce_loss", 3)),
        new_markdown_cell("Why detach the advantages?\n\n### BEGIN SOLUTION\n"
                          "They are weights, not functions of the parameters.\n"
                          "### END SOLUTION", metadata=_solution_meta("why_detach")),
    ])


@pytest.fixture
def dirs(tmp_path: Path) -> tuple[Path, Path]:
    solutions, exercises = tmp_path / "solutions", tmp_path / "exercises"
    solutions.mkdir()
    nbformat.write(fixture_solution_notebook(), str(solutions / "02_reinforce.ipynb"))
    return solutions, exercises


def _run_blank(source: str) -> None:
    namespace: dict = {}
    exec(source, namespace)  # noqa: S102  (our own generated notebook)
    fn = namespace["discounted_returns"] if "discounted_returns" in namespace \
        else namespace["reinforce_loss"]
    with pytest.raises(NotImplementedError):
        fn(None, None) if fn.__name__ == "discounted_returns" else fn(None, None, 1)


def test_release_blanks_solutions_and_clears_outputs(dirs: tuple[Path, Path]) -> None:
    solutions, exercises = dirs
    written = release(solutions, exercises)
    assert written == [exercises / "02_reinforce.ipynb"]
    released = nbformat.read(str(written[0]), as_version=4)
    original = nbformat.read(str(solutions / "02_reinforce.ipynb"), as_version=4)
    assert len(released.cells) == len(original.cells)
    for before, after in zip(original.cells, released.cells, strict=True):
        assert before.metadata == after.metadata  # nbgrader metadata kept
        assert "BEGIN SOLUTION" not in after.source
        if after.cell_type == "code":
            assert after.outputs == [] and after.execution_count is None
    code = released.cells[2].source
    assert "    # YOUR CODE HERE\n    raise NotImplementedError()" in code
    assert '"""G_t = r_t + gamma G_(t+1)."""' in code  # the rest of the cell is kept
    _run_blank(code)
    _run_blank(released.cells[4].source)
    assert released.cells[6].source == "Why detach the advantages?\n\nYOUR ANSWER HERE"
    assert written[0].read_bytes().endswith(b"}\n")


def test_release_is_idempotent_and_deterministic(dirs: tuple[Path, Path]) -> None:
    solutions, exercises = dirs
    release(solutions, exercises)
    first = (exercises / "02_reinforce.ipynb").read_bytes()
    assert release(solutions, exercises) == []
    assert (exercises / "02_reinforce.ipynb").read_bytes() == first
    assert release_notebook_bytes(solutions / "02_reinforce.ipynb") == first


def test_check_passes_in_sync_and_names_the_stale_notebook(dirs: tuple[Path, Path]) -> None:
    solutions, exercises = dirs
    assert release(solutions, exercises, check=True) == [exercises / "02_reinforce.ipynb"]
    assert not exercises.exists()  # check writes nothing
    release(solutions, exercises)
    assert release(solutions, exercises, check=True) == []

    notebook = nbformat.read(str(solutions / "02_reinforce.ipynb"), as_version=4)
    notebook.cells[1].source += "\nimport math"  # an edit outside a solution block
    nbformat.write(notebook, str(solutions / "02_reinforce.ipynb"))
    assert release(solutions, exercises, check=True) == [exercises / "02_reinforce.ipynb"]

    release(solutions, exercises)
    (exercises / "99_stale.ipynb").write_text("{}")  # an exercise without a solution
    assert release(solutions, exercises, check=True) == [exercises / "99_stale.ipynb"]


def test_cli_release_check_exit_codes(dirs: tuple[Path, Path],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    solutions, exercises = dirs
    parser = argparse.ArgumentParser()
    register_commands(parser.add_subparsers())

    def run(*argv: str) -> int:
        args = parser.parse_args(["release", *argv, "--solutions", str(solutions),
                                  "--exercises", str(exercises)])
        return args.func(args)

    assert run("--check") == 1
    assert "02_reinforce.ipynb" in capsys.readouterr().out
    assert run() == 0
    assert "wrote" in capsys.readouterr().out
    assert run("--check") == 0
    path = solutions / "02_reinforce.ipynb"
    notebook = nbformat.read(str(path), as_version=4)
    # Inside the solution block: the student's notebook is the same, so still in sync.
    notebook.cells[4].source = notebook.cells[4].source.replace(".sum()", ".sum(dim=0)")
    nbformat.write(notebook, str(path))
    assert run("--check") == 0
    capsys.readouterr()
    # The solution cell's visible part (its signature): the exercise is now stale.
    notebook.cells[4].source = notebook.cells[4].source.replace("num_episodes)",
                                                                "num_episodes: int)", 1)
    nbformat.write(notebook, str(path))
    assert run("--check") == 1
    assert str(exercises / "02_reinforce.ipynb") in capsys.readouterr().out


def test_unbalanced_markers_are_a_clear_error(tmp_path: Path) -> None:
    notebook = new_notebook(cells=[new_code_cell("def f():\n    ### BEGIN SOLUTION\n    pass")])
    (tmp_path / "solutions").mkdir()
    nbformat.write(notebook, str(tmp_path / "solutions" / "03_dqn.ipynb"))
    with pytest.raises(ReleaseError, match=r"03_dqn.ipynb, cell 1: .*without"):
        release(tmp_path / "solutions", tmp_path / "exercises")
    with pytest.raises(FileNotFoundError, match="no solutions folder"):
        release(tmp_path / "nowhere", tmp_path / "exercises")


@pytest.mark.skipif(not REAL_SOLUTIONS, reason="no solutions/*.ipynb yet")
@pytest.mark.parametrize("solution", REAL_SOLUTIONS, ids=lambda p: p.name)
def test_real_solutions_release_cleanly(solution: Path, tmp_path: Path) -> None:
    (tmp_path / "solutions").mkdir()
    shutil.copy(solution, tmp_path / "solutions" / solution.name)
    written = release(tmp_path / "solutions", tmp_path / "exercises")
    released = nbformat.read(str(written[0]), as_version=4)
    for cell in released.cells:
        assert "### BEGIN SOLUTION" not in cell.source and "### END SOLUTION" not in cell.source
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None


@pytest.mark.skipif(not REAL_SOLUTIONS, reason="no solutions/*.ipynb yet")
def test_repository_exercises_are_in_sync_with_solutions() -> None:
    stale = release(REPO / "solutions", REPO / "exercises", check=True)
    assert stale == [], f"run `rlcourse release`: out of date: {[str(p) for p in stale]}"
