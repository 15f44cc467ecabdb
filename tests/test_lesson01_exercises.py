"""The lesson-01 exercises: the reference passes every case, typical mistakes get the right
diagnosis, and a blank function reads "not implemented yet"."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rlcourse.exercises import check, exercises_for_lesson, get_exercise, run_check
from rlcourse.exercises.check import FAILED, PASSED, format_report

EXERCISE_NAMES = ["bernoulli_score", "score_function_estimate", "reparameterized_sample"]


def test_lesson_lists_its_exercises():
    assert [e.name for e in exercises_for_lesson("01_score_function")] == EXERCISE_NAMES


@pytest.mark.parametrize("name", EXERCISE_NAMES)
def test_reference_passes_fixed_and_random_cases(name):
    exercise = get_exercise(name)
    cases = exercise.cases() + exercise.random_cases(np.random.default_rng(0))
    results = run_check(exercise, exercise.reference, cases)
    assert [r.status for r in results] == [PASSED] * len(cases), [r.message for r in results]


@pytest.mark.parametrize("name", EXERCISE_NAMES)
def test_cases_are_plain_data(name):
    import json

    exercise = get_exercise(name)
    for case in exercise.cases() + exercise.random_cases(np.random.default_rng(1)):
        assert json.loads(json.dumps(case.inputs)) == case.inputs
        json.dumps(exercise.call(exercise.reference, case.inputs))


@pytest.mark.parametrize("name", EXERCISE_NAMES)
def test_blank_function_is_not_implemented(name, capsys):
    def blank(*args):
        raise NotImplementedError()

    assert not check(name, blank)
    assert "not implemented yet" in capsys.readouterr().out


def _first_failure(name, fn):
    exercise = get_exercise(name)
    results = run_check(exercise, fn)
    failures = [r for r in results if r.status != PASSED]
    assert failures, "the wrong implementation passed every case"
    return failures[0], format_report(exercise, results)


def test_bernoulli_score_sign_error_is_caught_on_a_failure():
    def wrong(x, theta):
        return x / theta + (1 - x) / (1 - theta)

    failure, report = _first_failure("bernoulli_score", wrong)
    assert failure.status == FAILED and failure.case.name == "a single failure"
    assert "should be -1.333, you returned 1.333" in failure.message
    assert "mind the minus sign" in report


def test_bernoulli_score_wrong_dtype_is_caught():
    def wrong(x, theta):
        return (x / theta - (1 - x) / (1 - theta)).double()

    failure, _ = _first_failure("bernoulli_score", wrong)
    assert "dtype should be float32" in failure.message


def _products(f_values, scores, baseline):
    weights = f_values - baseline
    return weights * scores if scores.dim() == 1 else weights[:, None] * scores


def test_score_function_estimate_population_std_gets_its_hint():
    def wrong(f_values, scores, baseline=0.0):
        terms = _products(f_values, scores, baseline)
        return terms.mean(0), terms.std(0, unbiased=False) / len(terms) ** 0.5

    failure, _ = _first_failure("score_function_estimate", wrong)
    assert failure.case.name == "four samples, no baseline"
    assert "standard error" in failure.message and "N - 1" in failure.message


def test_score_function_estimate_ignoring_the_baseline_is_caught():
    def wrong(f_values, scores, baseline=0.0):
        terms = _products(f_values, scores, 0.0)
        return terms.mean(0), terms.std(0) / len(terms) ** 0.5

    failure, report = _first_failure("score_function_estimate", wrong)
    assert failure.case.name == "four samples, baseline 2.5"
    assert "the estimate of gradient entry 0" in failure.message
    assert "subtract the baseline" in report


def test_score_function_estimate_returning_only_the_estimate_is_caught():
    def wrong(f_values, scores, baseline=0.0):
        return _products(f_values, scores, baseline).mean(0)

    failure, _ = _first_failure("score_function_estimate", wrong)
    assert "should return a pair (estimate, standard_error)" in failure.message


def test_reparameterized_sample_using_log_std_as_sigma_is_caught():
    def wrong(mu, log_std, eps):
        return mu + log_std * eps

    failure, report = _first_failure("reparameterized_sample", wrong)
    assert failure.case.name == "standard normal"
    assert "sigma = 1" in report


def test_reparameterized_sample_without_gradient_is_caught():
    def wrong(mu, log_std, eps):
        return (mu + torch.exp(log_std) * eps).detach()

    failure, _ = _first_failure("reparameterized_sample", wrong)
    assert "no gradient reaches mu" in failure.message


def test_reparameterized_sample_crash_is_reported(capsys):
    def crashing(mu, log_std, eps):
        return mu + torch.exp(log_std) @ eps

    assert not check("reparameterized_sample", crashing)
    assert "raised RuntimeError" in capsys.readouterr().out
