"""The scoring rule (``rlcourse.grading.scoring.exercise_score``) on synthetic verdicts, and
the pieces of ``spec`` lesson authors use to feed it: ``Case.group``, ``Diagnosis`` and
``logged_share``."""

from __future__ import annotations

import math

import pytest

from rlcourse.exercises.check import run_case
from rlcourse.exercises.spec import LOGGED, Case, Diagnosis, Exercise, diagnosis_parts
from rlcourse.grading.grade import RELEASE_SEED, release_seed
from rlcourse.grading.scoring import RULE, CaseVerdict, exercise_score
from rlcourse.grading.summary import normalise_diagnosis


def verdicts(*spec: tuple[str, str, str] | tuple[str, str, str, str]) -> list[CaseVerdict]:
    """``(case, group, status[, part])`` each."""
    out = []
    for item in spec:
        name, group, status = item[:3]
        part = item[3] if len(item) > 3 else "computed"
        out.append(CaseVerdict(Case(name, {}, group=group), status,
                               "" if status == "passed" else f"{name} is wrong by 0.5", part))
    return out


ALL_PASS = verdicts(("a", "", "passed"), ("b", "", "passed"), ("c", "g", "passed"),
                    ("d", "g", "passed"))


def test_all_pass_gets_full_points() -> None:
    score = exercise_score(4.0, ALL_PASS)
    assert (score.earned, score.status) == (4.0, "passed")
    assert "all 3 groups" in score.explanation  # a, b and the group g of c and d


@pytest.mark.parametrize("failing", ["a", "c", "d"])
def test_a_computed_failure_keeps_at_most_a_quarter(failing: str) -> None:
    cases = [CaseVerdict(v.case, "failed" if v.case.name == failing else v.status, "wrong")
             for v in ALL_PASS]
    score = exercise_score(4.0, cases, logged_share=1 / 3)
    assert score.status == "partial"
    assert score.earned == pytest.approx(4.0 * 0.25 * 2 / 3)  # 2 of 3 groups right
    assert score.earned <= 4.0 / 4
    assert "at most 1/4" in score.explanation and "1/4 x 2/3" in score.explanation


def test_a_failure_in_every_group_gets_nothing() -> None:
    score = exercise_score(2.0, verdicts(("a", "", "failed"), ("b", "g", "passed"),
                                         ("c", "g", "error")))
    assert (score.earned, score.status) == (0.0, "failed")
    errors = exercise_score(2.0, verdicts(("a", "", "error"), ("b", "", "not_implemented")))
    assert (errors.earned, errors.status) == (0.0, "not_implemented")
    assert exercise_score(2.0, verdicts(("a", "", "error"))).status == "error"


def test_only_logged_failures_keep_the_computed_part() -> None:
    logged = verdicts(("a", "", "failed", LOGGED), ("b", "", "passed"), ("c", "", "passed"))
    score = exercise_score(3.0, logged, logged_share=1 / 3)
    assert score.status == "partial"
    assert score.earned == pytest.approx(3.0 * (1 - 1 / 3 * 1 / 3))
    assert score.earned >= 3.0 * (1 - 1 / 3)
    every = [CaseVerdict(v.case, "failed", "metric", LOGGED) for v in logged]
    worst = exercise_score(3.0, every, logged_share=1 / 3)
    assert worst.earned == pytest.approx(2.0) and "what it logs is wrong in 3" in worst.explanation
    # Without a logged part, a logged-only diagnosis is a wrong computation.
    assert exercise_score(3.0, logged, logged_share=0.0).earned <= 3.0 / 4
    # A logged failure beside a computed one: the computed one caps it.
    mixed = logged[:1] + verdicts(("b", "", "failed"), ("c", "", "passed"))
    assert exercise_score(3.0, mixed, logged_share=1 / 3).earned <= 3.0 / 4


@pytest.mark.parametrize("status", ["timeout", "crashed", "output_limit", "memory_limit"])
def test_a_run_that_ended_gets_nothing(status: str) -> None:
    cases = verdicts(("a", "", "passed"), ("b", "", "passed"), ("c", "", status))
    score = exercise_score(5.0, cases, logged_share=1 / 3)
    assert (score.earned, score.status) == (0.0, status)
    assert "no points" in score.explanation


def test_the_rule_refuses_a_logged_share_above_a_third() -> None:
    with pytest.raises(ValueError):
        exercise_score(1.0, ALL_PASS, logged_share=0.5)
    with pytest.raises(ValueError):
        Exercise("x", "00_x", abs, lambda f, i: 0, lambda c, e, g: None, list, lambda r: [],
                 logged_share=0.4)
    assert "at most 1/4" in RULE and "1/3" in RULE


def test_diagnosis_and_plain_strings() -> None:
    assert diagnosis_parts(None) == (None, "computed")
    assert diagnosis_parts("G_0 should be 1") == ("G_0 should be 1", "computed")
    assert diagnosis_parts(Diagnosis("metrics['loss'] off", part=LOGGED)) == (
        "metrics['loss'] off", LOGGED)
    with pytest.raises(ValueError):
        Diagnosis("x", part="other")
    # The visible check shows a Diagnosis's message like any other.
    exercise = Exercise("double", "00_x", lambda x: 2 * x, lambda f, i: f(i["x"]),
                        lambda c, e, g: None if math.isclose(e, g) else Diagnosis(
                            f"the metric should be {e}", part=LOGGED),
                        lambda: [Case("one", {"x": 1.0})], lambda r: [], logged_share=1 / 3)
    result = run_case(exercise, lambda x: 3 * x, exercise.cases()[0])
    assert (result.status, result.message) == ("failed", "the metric should be 2.0")
    assert Case("a", {}).group_key == "a" and Case("a", {}, group="g").group_key == "g"


def test_release_seed_is_fixed_per_version() -> None:
    assert RELEASE_SEED == release_seed() == release_seed()
    assert release_seed("0.1.0") != release_seed("0.2.0")


def test_diagnoses_are_normalised_for_counting() -> None:
    a = normalise_diagnosis("G_2 should be 2.71, you returned 3.0: are you discounting from t=0?")
    b = normalise_diagnosis("G_0 should be -1.5e-3, you returned 7: are you discounting from t=0?"
                            "\n  hint:   look at t")
    assert a == b == "G_# should be #, you returned #: are you discounting from t=#?"
    assert normalise_diagnosis("dtype float32 expected") == "dtype float32 expected"


def test_the_grader_keeps_a_logged_diagnosis_only_for_a_result_of_the_right_layout() -> None:
    from rlcourse.grading import grade, sandbox

    exercise = Exercise("update", "00_x", abs, lambda f, i: 0,
                        lambda c, e, g: Diagnosis("metrics['loss'] is off", part=LOGGED),
                        lambda: [], lambda r: [], logged_share=1 / 3)
    case, ok = Case("one", {}), sandbox.SandboxOutcome(sandbox.OK)
    right_layout = grade._judge_case(exercise, case, {"loss": 1.0}, ("output", {"loss": 2.0}), ok)
    assert (right_layout.status, right_layout.part) == ("failed", LOGGED)
    forged = grade._judge_case(exercise, case, {"loss": 1.0}, ("output", {"x": 2.0}), ok)
    assert (forged.status, forged.part) == ("failed", "computed")
    assert forged.message == "metrics['loss'] is off"
