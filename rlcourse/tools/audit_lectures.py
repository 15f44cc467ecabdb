"""Audit the committed lectures: run order, stated run time, unproduced numbers, shown answers.

    python -m rlcourse.tools.audit_lectures notebooks/*.ipynb

Five checks, each also a test (tests/test_lecture_audit.py):

* **one kernel, top to bottom**: the code cells' execution counts are 1, 2, 3, ... in order;
* **a true run time**: the full-mode time that cell 0 states ("about 5 minutes") is within 20%
  of the time the last code cell prints ("this notebook ran in 287 s (full mode)");
* **a quick mode that is quick**: cell 0 states the quick-mode time ("in quick mode
  (`RLCOURSE_QUICK=1`) ... in about 13 s"), at most 60 s (solutions notebooks too; the time
  itself is measured by ``benchmarks/quick_mode.py``, which prints it beside the stated one);
* **every number from a cell**: each number in the markdown with three or more significant
  digits, each percentage and each "N times" (or "Nx") is printed by a code cell of the same
  notebook, up to the rounding it is written with, or is listed in the notebook's table of cited
  figures (a markdown cell headed "Cited figures", one row per figure with its source);
* **no answer shown**: no lecture's code or output contains a key line of an exercise's
  reference solution (the lines between the release markers in ``solutions/``).
"""

from __future__ import annotations

import argparse
import html
import re
from dataclasses import dataclass
from pathlib import Path

import nbformat

from rlcourse.grading.release import BEGIN, END

TIME_TOLERANCE = 0.2
CITED_FIGURES_HEADING = re.compile(r"^#+\s*Cited figures", re.IGNORECASE | re.MULTILINE)
PRINTED_TIME = re.compile(r"this notebook ran in (\d+(?:\.\d+)?) s \(full mode\)")
STATED_TIME = re.compile(
    r"full mode[^.]*?\babout (\d+(?:\.\d+)?|half an?|an?|one|two|three|four|five|ten) "
    r"(seconds?|s|minutes?|min)\b", re.IGNORECASE | re.DOTALL)
QUICK_LIMIT_S = 60
STATED_QUICK_TIME = re.compile(r"quick mode \(`RLCOURSE_QUICK=1`[^.]*?\babout (\d+) s\b",
                               re.IGNORECASE | re.DOTALL)
_WORD_NUMBERS = {"half a": 0.5, "half an": 0.5, "a": 1, "an": 1, "one": 1, "two": 2,
                 "three": 3, "four": 4, "five": 5, "ten": 10}

# A number as prose writes it: 475, 1,488, 260.05, 0.0125, 2.5e-4, 50k, 1.5M. Not part of a
# name (v3, conv2d, LunarLander-v3), of a version (2.13.0) or of a dimension (84x84).
NUMBER = re.compile(
    r"(?<![\w.\\^{_-])(\d{1,3}(?:,\d{3})+|\d+)(\.\d+)?([eE][-+]?\d+)?([kM](?![\w]))?"
    r"(?![\w.]?\d)(?![A-Za-z_]\w)(\s*%|\s*percent\b|\s*(?:×|x\b)(?!\d)|\s+times\b)?")
# Numbers after these words name places in a book or paper ("Figures 13.1 and 13.2",
# "sections 6.5 (Q-learning) and 11.3"), not measurements.
REFERENCE_LIST = re.compile(
    r"\b(?:sections?|chapters?|equations?|eqs?\.|figures?|figs?\.|tables?|pages?|pp\.|§"
    r"|appendix|appendices|algorithms?|examples?|exercises?|lines?|lessons?|cells?)\s+"
    r"\d+(?:\.\d+)*(?:\s*(?:\([^)]*\)\s*)?(?:,|and|or|to|–|-)\s*\d+(?:\.\d+)*)*",
    re.IGNORECASE)
# A references list gives volumes, pages and years: citations, not measurements.
REFERENCES_HEADING = re.compile(r"^#+\s*(?:References|Further reading)",
                                re.IGNORECASE | re.MULTILINE)
DATE = re.compile(r"\b\d{4}-\d{2}-\d{2}\b")
CODE_FENCE = re.compile(r"```.*?```", re.DOTALL)
CODE_SPAN = re.compile(r"`[^`\n]*`")
LINK_TARGET = re.compile(r"\]\([^)]*\)|https?://\S+")
HTML_TAG = re.compile(r"<[^>]+>")


@dataclass(frozen=True)
class ProseNumber:
    """A number written in a markdown cell, as the audit reads it."""

    cell: int
    text: str  # as written, e.g. "1,488", "16x", "20%"
    value: float  # what it stands for, e.g. 1488.0, 16.0, 20.0
    decimals: int  # the precision it is written with (negative for 50k: -3)
    kind: str  # "number", "percent" or "times"
    context: str

    def __str__(self) -> str:
        return f"cell {self.cell}: {self.text!r} in \"...{self.context}...\""


def significant_digits(integer: str, fraction: str) -> int:
    """Significant digits of a written number; an integer's trailing zeros do not count."""
    digits = integer.replace(",", "") + fraction.lstrip(".")
    digits = digits.lstrip("0")
    if not fraction:
        digits = digits.rstrip("0")
    return len(digits)


def prose_text(markdown: str) -> str:
    """The prose of a markdown cell: code, link targets, HTML tags and dates blanked out."""
    for pattern in (CODE_FENCE, CODE_SPAN, LINK_TARGET, HTML_TAG, DATE, REFERENCE_LIST):
        markdown = pattern.sub(lambda m: " " * len(m.group(0)), markdown)
    return html.unescape(markdown)


def audited_numbers(markdown: str, cell: int = 0) -> list[ProseNumber]:
    """The numbers of one markdown cell that must come from a cell or a citation.

    Those with 3 or more significant digits, every percentage and every "N times"; years
    (1900-2030, without decimals) and numbers that follow "section", "equation", "table" and
    the like are references, not measurements, and are left out.
    """
    text = prose_text(markdown)
    found = []
    for match in NUMBER.finditer(text):
        integer, fraction, exponent, suffix, unit = (g or "" for g in match.groups())
        unit = unit.strip()
        kind = ("percent" if unit in ("%", "percent") else
                "times" if unit in ("x", "×", "times") else "number")
        if kind == "number":
            if exponent or significant_digits(integer, fraction) < 3:
                continue
            if not fraction and not suffix and 1900 <= int(integer.replace(",", "")) <= 2030:
                continue
        value = float(integer.replace(",", "") + fraction + exponent)
        decimals = len(fraction) - 1 if fraction else 0
        if suffix:
            scale = 1_000 if suffix == "k" else 1_000_000
            value *= scale
            decimals -= 3 if suffix == "k" else 6
        start, end = max(0, match.start() - 40), min(len(text), match.end() + 40)
        context = " ".join(text[start:end].split())
        found.append(ProseNumber(cell, match.group(0).strip(), value, decimals, kind, context))
    return found


def output_text(cell: nbformat.NotebookNode) -> str:
    """Everything a code cell printed or displayed as text."""
    parts = []
    for output in cell.get("outputs", []):
        if "text" in output:
            parts.append(output["text"])
        for mime, value in output.get("data", {}).items():
            if mime.startswith("text/") and isinstance(value, str):
                parts.append(HTML_TAG.sub(" ", value) if mime == "text/html" else value)
    return "\n".join(parts)


_OUTPUT_NUMBER = re.compile(r"(?<![\w.])-?(\d{1,3}(?:,\d{3})+|\d+)(\.\d+)?(?:[eE]([-+]?\d+))?")


def printed_values(nb: nbformat.NotebookNode) -> list[float]:
    """The absolute values of every number that the notebook's code cells printed."""
    values = []
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        for match in _OUTPUT_NUMBER.finditer(output_text(cell)):
            integer, fraction, exponent = match.groups()
            text = integer.replace(",", "") + (fraction or "")
            values.append(abs(float(text + (f"e{exponent}" if exponent else ""))))
    return values


def _matches(number: ProseNumber, value: float) -> bool:
    candidates = [value]
    if number.kind == "percent":
        candidates.append(value * 100)
    half_step = 0.5 * 10.0 ** (-number.decimals)
    return any(abs(candidate - number.value) <= half_step * (1 + 1e-9)
               for candidate in candidates)


def cited_figures_cells(nb: nbformat.NotebookNode) -> list[int]:
    """Indices of the markdown cells that hold the notebook's table of cited figures."""
    return [i for i, cell in enumerate(nb.cells)
            if cell.cell_type == "markdown" and CITED_FIGURES_HEADING.search(cell.source)]


def cited_figures_problems(nb: nbformat.NotebookNode) -> list[str]:
    """Rows of the cited-figures table that do not name a source."""
    problems = []
    for index in cited_figures_cells(nb):
        for line in nb.cells[index].source.splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not line.lstrip().startswith("|") or set("".join(cells)) <= set("-: "):
                continue
            if len(cells) < 2 or not cells[-1]:
                problems.append(f"cell {index}: row without a source: {line.strip()}")
            if "seeds/" in line or ".pdf" in line or "shared/" in line:
                problems.append(f"cell {index}: cite by title, not by file name: {line.strip()}")
    return problems


def unproduced_numbers(nb: nbformat.NotebookNode) -> list[ProseNumber]:
    """Audited numbers of the prose that no code cell printed and no citation lists."""
    printed = printed_values(nb)
    cited_cells = set(cited_figures_cells(nb))
    cited = [n for i in cited_cells for n in audited_numbers(nb.cells[i].source, i)]
    problems = []
    for index, cell in enumerate(nb.cells):
        if (cell.cell_type != "markdown" or index in cited_cells
                or REFERENCES_HEADING.search(cell.source)):
            continue
        for number in audited_numbers(cell.source, index):
            if any(_matches(number, value) for value in printed):
                continue
            if any(c.value == number.value and c.kind == number.kind for c in cited):
                continue
            problems.append(number)
    return problems


def execution_order_problems(nb: nbformat.NotebookNode) -> list[str]:
    """Why the code cells' execution counts are not 1, 2, 3, ... (empty when they are)."""
    counts = [cell.get("execution_count") for cell in nb.cells if cell.cell_type == "code"]
    expected = list(range(1, len(counts) + 1))
    if counts == expected:
        return []
    first = next(i for i, (c, e) in enumerate(zip(counts, expected, strict=True)) if c != e)
    return [f"execution counts {counts}: code cell {first + 1} ran as [{counts[first]}], "
            f"not [{expected[first]}] (re-execute it top to bottom in one kernel)"]


def stated_seconds(nb: nbformat.NotebookNode) -> float | None:
    """The full-mode run time that cell 0 states, in seconds ("about 5 minutes" -> 300)."""
    match = STATED_TIME.search(nb.cells[0].source)
    if match is None:
        return None
    amount, unit = match.group(1).lower(), match.group(2).lower()
    value = _WORD_NUMBERS.get(amount) or float(amount)
    return value * (60 if unit.startswith("min") else 1)


def stated_quick_seconds(nb: nbformat.NotebookNode) -> float | None:
    """The quick-mode run time that cell 0 states, in seconds, or None if it states none."""
    match = STATED_QUICK_TIME.search(nb.cells[0].source)
    return float(match.group(1)) if match else None


def quick_time_problems(nb: nbformat.NotebookNode) -> list[str]:
    """Why cell 0 does not state a quick-mode time within the course's limit (empty if it does)."""
    stated = stated_quick_seconds(nb)
    if stated is None:
        return ["cell 0 states no quick-mode time (write 'in quick mode (`RLCOURSE_QUICK=1`) "
                "... in about N s', N from benchmarks/quick_mode.py)"]
    if stated > QUICK_LIMIT_S:
        return [f"cell 0 states {stated:.0f} s in quick mode, over the limit of "
                f"{QUICK_LIMIT_S} s"]
    return []


def printed_seconds(nb: nbformat.NotebookNode) -> float | None:
    """The full-mode run time that the last code cell printed, in seconds."""
    code = [cell for cell in nb.cells if cell.cell_type == "code"]
    match = PRINTED_TIME.search(output_text(code[-1])) if code else None
    return float(match.group(1)) if match else None


def run_time_problems(nb: nbformat.NotebookNode) -> list[str]:
    """Why cell 0's stated run time is not the printed one within 20% (empty when it is)."""
    stated, printed = stated_seconds(nb), printed_seconds(nb)
    if stated is None:
        return ["cell 0 states no full-mode run time (write 'full mode ... about N minutes')"]
    if printed is None:
        return ["the last code cell does not print 'this notebook ran in N s (full mode)'"]
    if abs(stated - printed) > TIME_TOLERANCE * printed:
        return [f"cell 0 states about {stated:.0f} s, the last cell printed {printed:.0f} s "
                f"(more than {TIME_TOLERANCE:.0%} apart)"]
    return []


# Lines that every training loop has; a lecture may show them without giving an answer away.
GENERIC_LINES = frozenset({
    "optimizer.zero_grad()", "loss.backward()", "optimizer.step()", "returnloss",
    "withtorch.no_grad():", "else:", "returnreturns", "returnadvantages",
})
MIN_KEY_LINE_CHARS = 24


def normalised(line: str) -> str:
    """A line of code with all whitespace removed and its comment dropped."""
    code = line
    if "#" in line and not line.strip().startswith(("'", '"')):
        code = line.split("#", 1)[0]
    return "".join(code.split())


def solution_key_lines(solution: Path) -> dict[str, str]:
    """The key lines of a solutions notebook's answers: normalised line -> the line as written."""
    nb = nbformat.read(solution, as_version=4)
    keys: dict[str, str] = {}
    for cell in nb.cells:
        inside = False
        for line in cell.source.splitlines():
            if line.strip() == BEGIN:
                inside = True
            elif line.strip() == END:
                inside = False
            elif inside:
                key = normalised(line)
                if len(key) >= MIN_KEY_LINE_CHARS and key not in GENERIC_LINES:
                    keys[key] = line.strip()
    return keys


def shown_answers(nb: nbformat.NotebookNode, keys: dict[str, str]) -> list[str]:
    """Key lines of solutions that appear in a lecture's code or its outputs."""
    found = []
    for index, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        text = cell.source + "\n" + output_text(cell)
        for line in text.splitlines():
            key = normalised(line)
            if key in keys:
                found.append(f"cell {index}: {keys[key]}")
    return found


def audit(path: Path, solutions: Path | None = None) -> list[str]:
    """Every problem the five checks find in one lecture, one line each."""
    nb = nbformat.read(path, as_version=4)
    problems = (execution_order_problems(nb) + run_time_problems(nb) + quick_time_problems(nb)
                + cited_figures_problems(nb))
    problems += [f"unproduced number: {number}" for number in unproduced_numbers(nb)]
    if solutions is not None:
        keys: dict[str, str] = {}
        for solution in sorted(solutions.glob("*.ipynb")):
            keys.update(solution_key_lines(solution))
        problems += [f"solution line shown: {line}" for line in shown_answers(nb, keys)]
    return problems


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point: print each lecture's problems; exit 1 if there are any."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("notebooks", nargs="+", type=Path)
    parser.add_argument("--solutions", type=Path, default=Path("solutions"),
                        help="the solutions folder whose answers must not be shown")
    args = parser.parse_args(argv)
    total = 0
    for path in args.notebooks:
        problems = audit(path, args.solutions if args.solutions.is_dir() else None)
        total += len(problems)
        print(f"{path}: {len(problems)} problem(s)")
        for problem in problems:
            print(f"  {problem}")
    return 1 if total else 0


if __name__ == "__main__":
    raise SystemExit(main())
