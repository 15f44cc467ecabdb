"""The scoring rule: an exercise's points from the verdicts of its cases, in one function.

``exercise_score(points, verdicts, logged_share)`` is the only place where verdicts become
points (``rlcourse.grading.grade`` calls it for every exercise). The rule, stated as in the
README and in each exercise's feedback (``RULE``):

- Cases are counted by group (``Case.group``; a case without one is its own group). A group
  is right when every one of its cases passed.
- A run that ended early on any case (timeout, output limit, memory limit, crash): 0.
- Every group right: full points.
- What the function computes is right in every group, but what it logs (an update's returned
  metrics: ``Diagnosis(part="logged")``) is wrong in ``k`` of ``n`` groups:
  ``points * (1 - logged_share * k / n)``; ``logged_share`` is at most 1/3, so at least
  two thirds stay.
- What it computes is wrong in any group (a plain diagnosis, an exception, not implemented):
  ``points * 1/4 * c / n`` where ``c`` of the ``n`` groups are right in what they compute: a
  wrong computation keeps less than a quarter of the points.
"""

from __future__ import annotations

from dataclasses import dataclass

from rlcourse.exercises.spec import COMPUTED, LOGGED, MAX_LOGGED_SHARE, Case

PASSED, PARTIAL, FAILED = "passed", "partial", "failed"
NOT_IMPLEMENTED, ERROR = "not_implemented", "error"
# Run-level endings (``rlcourse.grading.sandbox``): the exercise gets nothing.
TIMEOUT, OUTPUT_LIMIT, MEMORY_LIMIT, CRASHED = "timeout", "output_limit", "memory_limit", "crashed"
RUN_ENDED = (TIMEOUT, OUTPUT_LIMIT, MEMORY_LIMIT, CRASHED)
COMPUTED_CAP = 0.25
RULE_VERSION = 1  # part of the resume key: results scored by another rule are graded again

RULE = ("How points are given: cases are counted by group (what they test); every group "
        "right: full points; a wrong computation in any group: at most 1/4 of the points "
        "(1/4 x the share of groups right); right computations with only what an update logs "
        "(its returned metrics) wrong: the logged part, at most 1/3 of the points, is lost in "
        "proportion to the groups it is wrong in; a timeout, crash or limit hit: 0.")


@dataclass(frozen=True)
class CaseVerdict:
    """How one case went: its status (``passed``, ``failed``, ``error``...), the message and,
    for a failed comparison, the part it concerns (``computed`` or ``logged``)."""

    case: Case
    status: str
    message: str
    part: str = COMPUTED


@dataclass(frozen=True)
class Score:
    """An exercise's score: the points earned, its status and one line saying why."""

    earned: float
    status: str
    explanation: str


def _fmt(value: float) -> str:
    return f"{round(value, 3):g}"


def exercise_score(points: float, verdicts: list[CaseVerdict],
                   logged_share: float = 0.0) -> Score:
    """The points an exercise earns from the verdicts of its cases (the module's rule).

    Args:
        points: the exercise's points.
        verdicts: one per case, in the order of the cases.
        logged_share: the share of the points its logged part is worth (``Exercise``), at most
            1/3; with 0, a logged-only failure counts as a wrong computation.
    """
    if not 0 <= logged_share <= MAX_LOGGED_SHARE + 1e-12:
        raise ValueError(f"logged_share must lie in [0, 1/3], got {logged_share}")
    if not verdicts:
        return Score(0.0, FAILED, "no case was graded: no points")
    for status in RUN_ENDED:
        if any(v.status == status for v in verdicts):
            return Score(0.0, status, f"the run ended early ({status.replace('_', ' ')}): "
                         "no points")
    groups: dict[str, list[CaseVerdict]] = {}
    for verdict in verdicts:
        groups.setdefault(verdict.case.group_key, []).append(verdict)
    n = len(groups)

    def computed_right(v: CaseVerdict) -> bool:
        return v.status == PASSED or (v.status == FAILED and v.part == LOGGED
                                      and logged_share > 0)

    right = sum(all(v.status == PASSED for v in g) for g in groups.values())
    computed = sum(all(computed_right(v) for v in g) for g in groups.values())
    of = f"of {_fmt(points)}"
    if right == n:
        return Score(float(points), PASSED, f"all {n} groups of cases right "
                     f"({len(verdicts)} cases): {_fmt(points)} {of}")
    if computed == n:
        wrong = n - right
        earned = points * (1 - logged_share * wrong / n)
        return Score(earned, PARTIAL, (
            f"what it computes is right in all {n} groups, what it logs is wrong in {wrong}: "
            f"the logged part ({_fmt(logged_share * 100)}% of the points) x {wrong}/{n} is "
            f"lost: {_fmt(earned)} {of}"))
    earned = points * COMPUTED_CAP * computed / n
    explanation = (f"what it computes is wrong in {n - computed} of {n} groups of cases: a "
                   f"wrong computation keeps at most 1/4 of the points, 1/4 x {computed}/{n}: "
                   f"{_fmt(earned)} {of}")
    if earned > 0:
        return Score(earned, PARTIAL, explanation)
    statuses = {v.status for v in verdicts}
    for status in (NOT_IMPLEMENTED, ERROR):
        if status in statuses and not any(v.status == PASSED for v in verdicts):
            return Score(0.0, status, explanation)
    return Score(0.0, FAILED, explanation)
