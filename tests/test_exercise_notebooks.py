"""The released exercise notebooks: every blank raises NotImplementedError, and every check
cell, run on the blank, says "not implemented yet" instead of crashing."""

import contextlib
import io
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXERCISES = sorted((ROOT / "exercises").glob("*.ipynb"))


def nbgrader(cell) -> dict:
    return cell.metadata.get("nbgrader", {})


def test_there_are_exercise_notebooks():
    assert EXERCISES, "exercises/ is empty: run `rlcourse release`"


@pytest.mark.parametrize("path", EXERCISES, ids=lambda p: p.stem)
def test_blanks_raise_and_checks_say_not_implemented(path, monkeypatch):
    monkeypatch.setenv("RLCOURSE_QUICK", "1")
    notebook = nbformat.read(path, as_version=4)
    namespace: dict = {}
    checked = blanks = 0
    for index, cell in enumerate(notebook.cells):
        if cell.cell_type != "code" or "grading-skip" in cell.metadata.get("tags", []):
            continue
        meta = nbgrader(cell)
        source = "\n".join(line for line in cell.source.splitlines()
                           if not line.lstrip().startswith("%"))  # IPython magics
        code = compile(source, f"{path.name}, cell {index}", "exec")
        if meta.get("solution"):
            assert "raise NotImplementedError()" in cell.source
            assert "### BEGIN SOLUTION" not in cell.source
            exec(code, namespace)
            blanks += 1
            function = namespace[meta["grade_id"]]
            with pytest.raises(NotImplementedError):
                function(*([None] * function.__code__.co_argcount))
        elif meta.get("grade"):
            output = io.StringIO()
            with contextlib.redirect_stdout(output):
                exec(code, namespace)
            assert "not implemented yet" in output.getvalue(), output.getvalue()
            checked += 1
        else:
            # Demonstration cells may use a blank function; nothing else may fail.
            quiet = contextlib.redirect_stdout(io.StringIO())
            with contextlib.suppress(NotImplementedError), quiet:
                exec(code, namespace)
    assert blanks >= 1 and checked == blanks  # every exercise has its check cell
