"""Lines of code of the package's files, counted as "ease of implementation" (lesson 09).

A code line is a line that holds a Python token other than a comment, and is not part of a
docstring (the string that opens a module, class or function body). Blank lines, comment
lines and docstring lines do not count; a line with code and a trailing comment counts once.
"""

from __future__ import annotations

import ast
import io
import os
import tokenize
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent

_NOT_CODE = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
             tokenize.ENCODING, tokenize.ENDMARKER}


def _docstring_lines(tree: ast.AST) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if (body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                end = body[0].end_lineno or body[0].lineno
                lines.update(range(body[0].lineno, end + 1))
    return lines


def code_lines(source: str) -> int:
    """The number of code lines in ``source`` (see the module docstring)."""
    tree = ast.parse(source)
    docstrings = _docstring_lines(tree)
    lines: set[int] = set()
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type in _NOT_CODE:
            continue
        lines.update(range(token.start[0], token.end[0] + 1))
    return len(lines - docstrings)


def file_code_lines(path: str | os.PathLike) -> int:
    """``code_lines`` of one file."""
    return code_lines(Path(path).read_text())


def package_code_lines(folder: str = "algos") -> dict[str, int]:
    """Code lines of every ``.py`` file of ``rlcourse/<folder>`` (``""``: the package's top
    level), by file stem, ``__init__`` left out."""
    base = PACKAGE_DIR / folder if folder else PACKAGE_DIR
    return {path.stem: file_code_lines(path) for path in sorted(base.glob("*.py"))
            if path.stem != "__init__"}
