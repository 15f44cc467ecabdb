"""Lesson 04's exercise: the reference passes, typical mistakes get precise messages."""

import numpy as np
import torch

from rlcourse.exercises import check, exercises_for_lesson, get_exercise, run_check
from rlcourse.exercises.check import ERROR, FAILED, NOT_IMPLEMENTED, PASSED, format_report


def discounted_sum(rewards, gamma, first_power=0):
    powers = torch.arange(rewards.shape[-1], dtype=rewards.dtype) + first_power
    return (rewards * gamma**powers).sum(-1)


def first_failure(fn):
    results = run_check(get_exercise("n_step_return"), fn)
    return next(r for r in results if r.status != PASSED)


def test_reference_passes_fixed_and_random_cases():
    exercise = get_exercise("n_step_return")
    assert [e.name for e in exercises_for_lesson("04_n_step_td")] == ["n_step_return"]
    cases = exercise.cases() + exercise.random_cases(np.random.default_rng(0))
    assert len(cases) >= 14
    assert all(r.status == PASSED for r in run_check(exercise, exercise.reference, cases))


def test_bootstrapping_after_termination_is_diagnosed(capsys):
    def always_bootstraps(rewards, next_value, gamma, terminated):
        return discounted_sum(rewards, gamma) + gamma ** rewards.shape[-1] * next_value

    assert not check("n_step_return", always_bootstraps)
    out = capsys.readouterr().out
    assert "case 'termination inside the window' failed" in out
    assert "G should be 1.9, you returned 10" in out
    assert "a terminal state is worth 0" in out and "hint:" in out


def test_treating_truncation_as_termination_is_diagnosed():
    def never_bootstraps(rewards, next_value, gamma, terminated):
        return discounted_sum(rewards, gamma) + 0.0 * next_value

    failure = first_failure(never_bootstraps)
    assert failure.case.name == "n = 1 is the TD(0) target"
    assert "G should be 2.3, you returned 0.5" in failure.message
    assert "a truncated window still bootstraps" in failure.message


def test_wrong_discount_powers_are_diagnosed():
    def bootstrap_one_power_short(rewards, next_value, gamma, terminated):
        bootstrap = gamma ** (rewards.shape[-1] - 1) * next_value
        return discounted_sum(rewards, gamma) + torch.where(terminated, 0.0, bootstrap)

    failure = first_failure(bootstrap_one_power_short)
    assert "discounted by gamma^(n-1)" in failure.message

    def first_reward_discounted(rewards, next_value, gamma, terminated):
        bootstrap = gamma ** rewards.shape[-1] * next_value
        return discounted_sum(rewards, gamma, 1) + torch.where(terminated, 0.0, bootstrap)

    failure = first_failure(first_reward_discounted)
    assert failure.case.name == "n = 1 is the TD(0) target"
    assert "the first reward is discounted" in failure.message


def test_a_scalar_only_solution_fails_on_the_batch_with_a_clear_message():
    def sums_everything(rewards, next_value, gamma, terminated):
        bootstrap = gamma ** rewards.shape[-1] * next_value
        return (discounted_sum(rewards, gamma) + torch.where(terminated, 0.0, bootstrap)).sum()

    failure = first_failure(sums_everything)
    assert failure.case.name == "a batch of two windows"
    assert failure.status == FAILED and "shape should be (2,)" in failure.message


def test_not_implemented_wrong_type_and_exception_get_their_own_messages():
    exercise = get_exercise("n_step_return")

    def blank(rewards, next_value, gamma, terminated):
        raise NotImplementedError()

    results = run_check(exercise, blank)
    assert [r.status for r in results] == [NOT_IMPLEMENTED]
    assert "n_step_return is not implemented yet" in format_report(exercise, results)

    results = run_check(exercise, lambda rewards, next_value, gamma, terminated: 2.3)
    assert results[0].status == FAILED and "should be a torch.Tensor" in results[0].message

    results = run_check(exercise, lambda rewards, next_value, gamma, terminated: rewards[5])
    assert results[0].status == ERROR and "IndexError" in results[0].message
