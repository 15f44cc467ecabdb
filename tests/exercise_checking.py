"""What every lesson's exercise tests share: a check's report, and the grader's verdicts on a
function, judged by the grader's own code on plain data as ``rlcourse grade`` does after the
sandbox has run the student's cells."""

import contextlib
import functools
import json

import numpy as np

from rlcourse.exercises import get_exercise, run_check
from rlcourse.exercises.check import NOT_IMPLEMENTED, PASSED, format_report
from rlcourse.exercises.spec import WrongOutput
from rlcourse.grading import grade
from rlcourse.grading.scoring import exercise_score


def report(name, fn):
    """The visible check's report on ``fn``."""
    exercise = get_exercise(name)
    return format_report(exercise, run_check(exercise, fn))


@functools.cache
def _expected(name, inputs_json):
    """The reference's output for one case (computed once: many mistakes share the cases)."""
    exercise = get_exercise(name)
    return exercise.call(exercise.reference, json.loads(inputs_json))


@contextlib.contextmanager
def reference_building_blocks(exercise, fn):
    """Bind the reference of each building block ``exercise`` is ``graded_with`` to its name
    in ``fn``'s globals while it is graded, as the sandbox does in the student's notebook."""
    namespace = getattr(fn, "__globals__", {})
    saved = {name: namespace[name] for name in exercise.graded_with if name in namespace}
    try:
        for name in exercise.graded_with:
            namespace[name] = get_exercise(name).reference
        yield
    finally:
        for name in exercise.graded_with:
            if name in saved:
                namespace[name] = saved[name]
            else:
                namespace.pop(name, None)


def grader_case_verdicts(name, fn, seed=None):
    """The grader's ``CaseVerdict`` on each of its cases, fixed then random (drawn with the
    release seed unless ``seed`` is given), judged by the grader's own code."""
    exercise = get_exercise(name)
    seed = grade.release_seed() if seed is None else seed
    cases = [grade._plain_case(c) for c in
             exercise.cases() + exercise.random_cases(np.random.default_rng(seed))]
    verdicts = []
    with reference_building_blocks(exercise, fn):
        for case in cases:
            expected = _expected(name, json.dumps(case.inputs, sort_keys=True))
            try:
                reported = ("output", json.loads(json.dumps(exercise.call(fn, case.inputs))))
            except WrongOutput as error:
                reported = ("wrong_output", str(error))
            except Exception as error:  # noqa: BLE001  (as the sandbox reports it)
                reported = ("error", f"{type(error).__name__}: {error}")
            verdicts.append(grade._judge_case(exercise, case, expected, reported, None))
    return verdicts


def grader_verdicts(name, fn, seed=None):
    """The grader's verdict (passed or not) on each of its cases, fixed then random."""
    return [v.status == grade.PASSED for v in grader_case_verdicts(name, fn, seed)]


def grader_score(name, fn, seed=None):
    """The share of the exercise's points ``fn`` earns under the grader's scoring rule
    (``rlcourse.grading.scoring.exercise_score``)."""
    exercise = get_exercise(name)
    verdicts = grader_case_verdicts(name, fn, seed)
    return exercise_score(1.0, verdicts, exercise.logged_share).earned


def loses_points(name, fn):
    """True as soon as the grader fails one case of ``fn`` (less than full marks)."""
    return not all(grader_verdicts(name, fn))


def assert_diagnosed(name, fn, *phrases, hint=None):
    """``fn`` fails the visible check, its report names the mistake, and it loses points."""
    text = report(name, fn)
    assert text.startswith("✗"), f"{name}: a wrong implementation passed:\n{text}"
    for phrase in phrases:
        assert phrase in text, f"{phrase!r} not in:\n{text}"
    if hint is not None:
        assert ("hint:" in text) == hint, text
    assert text.count("hint:") <= 1, f"the hint is printed twice:\n{text}"
    share = grader_score(name, fn)
    assert share <= 0.25 + 1e-9, f"{name}: a wrong computation keeps {share:.2f} of the points"
    return text


def assert_logged_mistake(name, fn, *phrases):
    """An update that computes right but logs a wrong metric fails the visible check, says
    what is wrong, and keeps all but the exercise's logged share of the points."""
    text = report(name, fn)
    assert text.startswith("✗"), f"{name}: a wrong metric passed:\n{text}"
    for phrase in phrases:
        assert phrase in text, f"{phrase!r} not in:\n{text}"
    exercise = get_exercise(name)
    share = grader_score(name, fn)
    assert 1 - exercise.logged_share - 1e-9 <= share < 1, share
    return text


def assert_reference_passes(name, seeds=(0,)):
    """The reference solution passes every fixed case and the random cases drawn with each
    seed."""
    exercise = get_exercise(name)
    cases = exercise.cases()
    for seed in seeds:
        cases += exercise.random_cases(np.random.default_rng(seed))
    results = run_check(exercise, exercise.reference, cases)
    assert [r.message for r in results if r.status != PASSED] == []


def assert_full_marks(name, fn):
    """A correct solution written independently of the reference passes the visible check and
    gets every point from the grader."""
    assert report(name, fn).startswith("✓")
    assert grader_score(name, fn, seed=1) == 1.0 and grader_score(name, fn) == 1.0


def assert_each_wrong_answer_explained(name, answers):
    """Each typical wrong answer to a question fails with an explanation of its own and no
    points."""
    texts = set()
    for answer in answers:
        text = report(name, lambda answer=answer: answer)
        assert text.startswith("✗") and "is not right" in text, text
        texts.add(text.split("\n")[-1])
        assert grader_score(name, lambda answer=answer: answer) == 0.0
    assert len(texts) == len(answers)


def assert_blank_says_not_implemented(name):
    """The released blank (``raise NotImplementedError()``) gets "not implemented yet"."""
    def blank(*args):
        raise NotImplementedError()

    exercise = get_exercise(name)
    results = run_check(exercise, blank)
    assert [r.status for r in results] == [NOT_IMPLEMENTED]
    assert "not implemented yet" in format_report(exercise, results)
