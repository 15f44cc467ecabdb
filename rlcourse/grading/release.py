"""Generate the student notebooks ``exercises/`` from the solved ones in ``solutions/``.

The markers are nbgrader's: in a cell, the lines from ``### BEGIN SOLUTION`` to
``### END SOLUTION`` (both included) become ``# YOUR CODE HERE`` and
``raise NotImplementedError()`` in a code cell, ``YOUR ANSWER HERE`` in a markdown cell, at the
indentation of the BEGIN line. A solution cell (nbgrader ``"solution": true``) without markers
is replaced as a whole. Outputs and execution counts are cleared; metadata, cell ids and every
other cell are kept, so the output depends only on the input (deterministic and idempotent).
"""

from __future__ import annotations

import copy
import re
from pathlib import Path

import nbformat

from rlcourse.checkpoints import atomic_write_bytes

BEGIN, END = "### BEGIN SOLUTION", "### END SOLUTION"
CODE_STUB = ("# YOUR CODE HERE", "raise NotImplementedError()")
ANSWER_STUB = "YOUR ANSWER HERE"


class ReleaseError(ValueError):
    """A solution notebook cannot be released (unbalanced solution markers, for instance)."""


def release(solutions_dir: Path, exercises_dir: Path, check: bool = False) -> list[Path]:
    """Write the exercise notebook of every ``solutions_dir/*.ipynb`` into ``exercises_dir``.

    Args:
        solutions_dir: the solved notebooks (the single source).
        exercises_dir: the generated student notebooks.
        check: write nothing; only report what is out of date.

    Returns:
        the notebooks in ``exercises_dir`` that are (with ``check``) or were out of date:
        missing, different from what the solutions give, or without a solution (those are
        removed when not checking: ``exercises_dir`` holds generated files only).
    """
    solutions_dir, exercises_dir = Path(solutions_dir), Path(exercises_dir)
    if not solutions_dir.is_dir():
        raise FileNotFoundError(f"no solutions folder at {solutions_dir}: expected a folder "
                                "of solved notebooks (NN_name.ipynb)")
    out_of_date: list[Path] = []
    sources = sorted(solutions_dir.glob("*.ipynb"))
    for source in sources:
        target = exercises_dir / source.name
        data = release_notebook_bytes(source)
        if not target.is_file() or target.read_bytes() != data:
            out_of_date.append(target)
            if not check:
                atomic_write_bytes(target, data)
    wanted = {source.name for source in sources}
    extras = sorted(p for p in exercises_dir.glob("*.ipynb") if p.name not in wanted) \
        if exercises_dir.is_dir() else []
    for extra in extras:
        out_of_date.append(extra)
        if not check:
            extra.unlink()
    return out_of_date


def release_notebook_bytes(solution_path: Path) -> bytes:
    """The exercise notebook of one solved notebook, as the bytes ``release`` writes."""
    notebook = nbformat.read(str(solution_path), as_version=4)
    released = copy.deepcopy(notebook)
    for number, cell in enumerate(released.cells, 1):
        try:
            _blank_cell(cell)
        except ReleaseError as error:
            raise ReleaseError(f"{solution_path}, cell {number}: {error}") from None
    return (nbformat.writes(released) + "\n").encode("utf-8")


def _blank_cell(cell: nbformat.NotebookNode) -> None:
    if cell.cell_type == "code":
        cell.outputs = []
        cell.execution_count = None
    if cell.cell_type not in ("code", "markdown"):
        return
    is_solution = bool(cell.get("metadata", {}).get("nbgrader", {}).get("solution", False))
    stub = CODE_STUB if cell.cell_type == "code" else (ANSWER_STUB,)
    source, replaced = _replace_solution_blocks(cell.source, stub)
    if not replaced and is_solution:
        source = "\n".join(stub)
    cell.source = source


def _replace_solution_blocks(source: str, stub: tuple[str, ...]) -> tuple[str, bool]:
    """``source`` with each BEGIN..END block replaced by ``stub`` at the BEGIN indentation."""
    lines = source.split("\n")
    out: list[str] = []
    inside = False
    replaced = False
    for line in lines:
        stripped = line.strip()
        if stripped == BEGIN:
            if inside:
                raise ReleaseError(f"a second '{BEGIN}' before '{END}'")
            inside, replaced = True, True
            leading = re.match(r"[ \t]*", line)
            assert leading is not None  # [ \t]* matches every line, if only with ""
            indent = leading.group(0)
            out.extend(indent + stub_line for stub_line in stub)
        elif stripped == END:
            if not inside:
                raise ReleaseError(f"'{END}' without '{BEGIN}'")
            inside = False
        elif not inside:
            out.append(line)
    if inside:
        raise ReleaseError(f"'{BEGIN}' without '{END}'")
    return "\n".join(out), replaced
