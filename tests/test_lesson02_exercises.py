"""Lesson 02's exercises: the reference passes, typical mistakes get precise messages."""

import numpy as np
import torch

from rlcourse.exercises import check, get_exercise, run_check
from rlcourse.exercises.check import ERROR, FAILED, NOT_IMPLEMENTED, PASSED, format_report


def test_references_pass_fixed_and_random_cases():
    for name in ("discounted_returns", "reinforce_loss"):
        exercise = get_exercise(name)
        cases = exercise.cases() + exercise.random_cases(np.random.default_rng(0))
        assert all(r.status == PASSED for r in run_check(exercise, exercise.reference, cases))


def test_undiscounted_sum_is_diagnosed(capsys):
    def no_discount(rewards, gamma):
        return torch.flip(torch.cumsum(torch.flip(rewards, [0]), 0), [0])

    assert not check("discounted_returns", no_discount)
    out = capsys.readouterr().out
    assert "G_0 should be 2.71, you returned 3" in out
    assert "hint:" in out and "gamma = 0.9" in out


def test_not_implemented_wrong_shape_and_exception_get_their_own_messages():
    exercise = get_exercise("discounted_returns")

    def blank(rewards, gamma):
        raise NotImplementedError()

    results = run_check(exercise, blank)
    assert [r.status for r in results] == [NOT_IMPLEMENTED]
    assert "not implemented yet" in format_report(exercise, results)

    results = run_check(exercise, lambda rewards, gamma: rewards.unsqueeze(1))
    assert results[0].status == FAILED and "shape should be (3,)" in results[0].message

    results = run_check(exercise, lambda rewards, gamma: rewards[10])
    assert results[0].status == ERROR and "IndexError" in results[0].message

    results = run_check(exercise, lambda rewards, gamma: rewards.tolist())
    assert "should be a torch.Tensor" in results[0].message


def test_reinforce_loss_mistakes():
    exercise = get_exercise("reinforce_loss")
    flipped = run_check(exercise, lambda lp, adv, n: (lp * adv.detach()).sum() / n)
    assert "the sign is flipped" in flipped[0].message
    leaking = run_check(exercise, lambda lp, adv, n: -(lp * adv).sum() / n)
    assert "use advantages.detach()" in leaking[0].message
    averaged = run_check(exercise, lambda lp, adv, n: -(lp * adv.detach()).mean())
    assert averaged[0].status == PASSED  # one step, one episode: the same
    assert any(r.status == FAILED for r in averaged)
