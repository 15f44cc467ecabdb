"""``summary.md``: what an instructor sees at the end of a batch.

Per exercise: how many notebooks were graded, the mean score, its spread (standard deviation
and min-max), and the most frequent diagnoses with how many students got each. A diagnosis is
normalised before counting (its numbers become ``#``), so the same mistake made on different
inputs counts once per student.
"""

from __future__ import annotations

import re
import statistics
from collections import Counter
from typing import Any

_NUMBER = re.compile(r"(?<![A-Za-z0-9.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
TOP_DIAGNOSES = 3


def normalise_diagnosis(message: str) -> str:
    """``message`` with every number replaced by ``#`` (``G_2 should be 2.71`` ->
    ``G_# should be #``), a trailing hint dropped, on one line, bounded."""
    message = message.split("\n  hint:", 1)[0]
    text = _NUMBER.sub("#", message)
    text = re.sub(r"\s+", " ", text).strip()
    return text if len(text) <= 160 else text[:157] + "..."


def _fmt(value: float) -> str:
    return f"{round(value, 2):g}"


def exercise_statistics(results: list[Any]) -> dict[tuple[str, str], dict[str, Any]]:
    """Per ``(lesson, exercise)``: ``scores`` (one per notebook), ``max_points`` and
    ``diagnoses`` (a ``Counter`` of students per normalised diagnosis)."""
    table: dict[tuple[str, str], dict[str, Any]] = {}
    for result in results:
        for row in result.rows:
            if not row.exercise:
                continue
            entry = table.setdefault((row.lesson, row.exercise), {
                "scores": [], "max_points": row.max_points, "diagnoses": Counter()})
            entry["scores"].append(row.points)
            verdicts = result.verdicts.get(row.exercise, [])
            found = {normalise_diagnosis(v.message or v.status.replace("_", " "))
                     for v in verdicts if v.status != "passed"}
            if not verdicts and row.status != "passed":
                found = {normalise_diagnosis(row.message or row.status)}
            entry["diagnoses"].update(found)
    return table


def summary_markdown(results: list[Any], seed: int) -> str:
    """The batch's ``summary.md`` from the kept results (one per student and lesson)."""
    table = exercise_statistics(results)
    students = len({r.student for r in results})
    lines = ["# Grading summary", "",
             f"{students} students, {len(results)} notebooks graded, seed {seed}.", "",
             "| lesson | exercise | graded | mean | std | min-max | max points |",
             "|---|---|---|---|---|---|---|"]
    for (lesson, exercise), entry in sorted(table.items()):
        scores = entry["scores"]
        std = statistics.pstdev(scores) if len(scores) > 1 else 0.0
        lines.append(f"| {lesson} | {exercise} | {len(scores)} | "
                     f"{_fmt(statistics.fmean(scores))} | {_fmt(std)} | "
                     f"{_fmt(min(scores))}-{_fmt(max(scores))} | {_fmt(entry['max_points'])} |")
    lines += ["", "## Most frequent diagnoses", ""]
    any_diagnosis = False
    for (_, exercise), entry in sorted(table.items()):
        total = len(entry["scores"])
        ranked = sorted(entry["diagnoses"].items(), key=lambda item: (-item[1], item[0]))
        for diagnosis, count in ranked[:TOP_DIAGNOSES]:
            text = diagnosis.replace("|", "/")
            lines.append(f"- {exercise}: {text}, {count} of {total}")
            any_diagnosis = True
    if not any_diagnosis:
        lines.append("None: every graded exercise passed.")
    return "\n".join(lines) + "\n"
