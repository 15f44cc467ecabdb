"""Lesson 04's exercise: the reference passes, typical mistakes get precise messages."""

import numpy as np
import pytest
import torch
from exercise_checking import assert_diagnosed, assert_full_marks, grader_score, report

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
    assert "n_step_return" in [e.name for e in exercises_for_lesson("04_n_step_td")]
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


# --- every exercise: typical wrong implementations fail with their own diagnosis and lose points

def assert_caught(name, fn, diagnosis, case_name=None):
    """``fn`` fails the visible check with ``diagnosis`` (first on ``case_name``, when given)
    and keeps at most a quarter of the points under the grader's scoring rule."""
    text = assert_diagnosed(name, fn, diagnosis)
    if case_name is not None:
        assert f"case '{case_name}' failed" in text, text


@pytest.mark.parametrize("name", ["n_step_return", "n_step_td_prediction"])
def test_every_case_has_a_group(name):
    exercise = get_exercise(name)
    cases = exercise.cases() + exercise.random_cases(np.random.default_rng(0))
    assert all(case.group for case in cases)
    assert {"n = 1", "n larger than the episode", "gamma 0 and 1",
            "termination inside the window", "truncation", "random cases"} <= {
        case.group for case in cases}


def test_n_step_return_cases_include_the_edge_cases():
    cases = get_exercise("n_step_return").cases()
    assert {0.0, 1.0} <= {case.inputs["gamma"] for case in cases}
    assert any(np.shape(case.inputs["rewards"])[-1] == 1 for case in cases)
    assert any(case.inputs["terminated"] is True for case in cases)
    assert any(np.ndim(case.inputs["rewards"]) == 2 for case in cases)


def test_the_window_length_from_the_batch_axis_is_diagnosed():
    def window_from_len(rewards, next_value, gamma, terminated):
        h = len(rewards)  # the number of windows in a batch, not the window length
        bootstrap = gamma**h * next_value
        return discounted_sum(rewards, gamma) + torch.where(terminated, 0.0, bootstrap)

    assert_caught("n_step_return", window_from_len, "len() counts the windows of a batch",
                  "a batch of four discounted windows of two rewards")


N_STEP_RETURN_MISTAKES = {
    "always bootstraps": (
        lambda r, v, g, d: discounted_sum(r, g) + g ** r.shape[-1] * v,
        "a terminal state is worth 0"),
    "never bootstraps": (
        lambda r, v, g, d: discounted_sum(r, g) + 0.0 * v,
        "a truncated window still bootstraps"),
    "bootstrap one power short": (
        lambda r, v, g, d: discounted_sum(r, g)
        + torch.where(d, 0.0, g ** (r.shape[-1] - 1) * v),
        "discounted by gamma^(n-1)"),
    "first reward discounted": (
        lambda r, v, g, d: discounted_sum(r, g, 1) + torch.where(d, 0.0, g ** r.shape[-1] * v),
        "the first reward is discounted"),
    "sums the whole batch": (
        lambda r, v, g, d: (discounted_sum(r, g)
                            + torch.where(d, 0.0, g ** r.shape[-1] * v)).sum(),
        "you added up the windows too"),
    "bootstrap one power too many": (
        lambda r, v, g, d: discounted_sum(r, g)
        + torch.where(d, 0.0, g ** (r.shape[-1] + 1) * v),
        "discounted by gamma^(n+1)"),
    "bootstrap discounted by gamma only": (
        lambda r, v, g, d: discounted_sum(r, g) + torch.where(d, 0.0, g * v),
        "discounted by gamma only"),
    "rewards not discounted": (
        lambda r, v, g, d: r.sum(-1) + torch.where(d, 0.0, g ** r.shape[-1] * v),
        "the rewards are not discounted"),
    "terminated flag reversed": (
        lambda r, v, g, d: discounted_sum(r, g) + torch.where(d, g ** r.shape[-1] * v, 0.0),
        "the terminated flag is the wrong way round"),
    "discounts backwards": (
        lambda r, v, g, d: (r * g ** torch.arange(r.shape[-1] - 1, -1, -1, dtype=r.dtype)
                            ).sum(-1) + torch.where(d, 0.0, g ** r.shape[-1] * v),
        "the discounts run backwards"),
}


@pytest.mark.parametrize("mistake", N_STEP_RETURN_MISTAKES)
def test_n_step_return_mistakes_are_caught_and_lose_points(mistake):
    fn, diagnosis = N_STEP_RETURN_MISTAKES[mistake]
    assert_caught("n_step_return", fn, diagnosis)


def book_td(values, episodes, n, alpha, gamma, *, bootstrap_if=None, tail=True, stale=False,
            full_power=False, reward_shift=0):
    """A student's n-step TD prediction, with one of the typical slips switched on."""
    for states, rewards, terminated, truncated in episodes:
        big_t = len(rewards)
        start = values.clone()
        last_tau = big_t - 1 if tail else big_t - n
        for tau in range(last_tau + 1):
            h = min(tau + n, big_t)
            first = tau + reward_shift
            g = sum(gamma ** (k - first) * rewards[k] for k in range(first, min(h + reward_shift,
                                                                                big_t)))
            bootstrap = (h < big_t or not terminated) if bootstrap_if is None \
                else bootstrap_if(h < big_t, terminated, truncated)
            if bootstrap:
                table = start if stale else values
                g = g + gamma ** (n if full_power else h - tau) * table[states[h]]
            values[states[tau]] += alpha * (g - values[states[tau]])
    return values


def backward_return(rewards, next_value, gamma, terminated):
    """The n-step return accumulated backwards, G = r + gamma G, a student's alternative."""
    g = torch.where(terminated, torch.zeros_like(next_value), next_value).to(rewards.dtype)
    for k in range(rewards.shape[-1] - 1, -1, -1):
        g = rewards[..., k] + gamma * g
    return g


@pytest.mark.parametrize("name, fn", [("n_step_return", backward_return),
                                      ("n_step_td_prediction", book_td)])
def test_correct_alternatives_get_full_marks(name, fn):
    assert_full_marks(name, fn)


NOTEBOOK = """
import torch

def n_step_return(rewards, next_value, gamma, terminated):  # always bootstraps: wrong
    h = rewards.shape[-1]
    return (rewards * gamma ** torch.arange(h, dtype=rewards.dtype)).sum(-1) + gamma**h * next_value

def n_step_td_prediction(values, episodes, n, alpha, gamma):  # right, on top of n_step_return
    for states, rewards, terminated, truncated in episodes:
        big_t = len(rewards)
        for u in range(big_t):
            h = min(u + n, big_t)
            g = n_step_return(torch.tensor(rewards[u:h], dtype=torch.float64), values[states[h]],
                              gamma, torch.tensor(h == big_t and terminated))
            values[states[u]] += alpha * (g - values[states[u]])
    return values
"""


def test_a_wrong_n_step_return_is_charged_once_on_its_own_exercise():
    namespace = {}
    exec(compile(NOTEBOOK, "notebook", "exec"), namespace)  # noqa: S102  (a student's cells)
    learner = namespace["n_step_td_prediction"]
    assert get_exercise("n_step_td_prediction").graded_with == ("n_step_return",)
    assert report("n_step_td_prediction", learner).startswith("✗")  # the visible check
    assert grader_score("n_step_td_prediction", learner) == 1.0
    assert grader_score("n_step_return", namespace["n_step_return"]) <= 0.25
    assert namespace["n_step_return"] is not get_exercise("n_step_return").reference


TD_MISTAKES = {
    "done = terminated or truncated": (
        dict(bootstrap_if=lambda inside, term, trunc: inside or not (term or trunc)),
        "an episode that was truncated (stopped by a time limit) did not reach a terminal state",
        "a truncated episode bootstraps from the state it stopped in"),
    "truncated overrides terminated": (
        dict(bootstrap_if=lambda inside, term, trunc: inside or trunc or not term),
        "terminated wins and nothing is bootstrapped", "terminated and truncated both set"),
    "no updates after the episode ends": (
        dict(tail=False), "the last n - 1 states of the episode were never updated",
        "n = 2: the states near the end are updated after it"),
    "bootstraps from the terminal state's entry": (
        dict(bootstrap_if=lambda inside, term, trunc: True),
        "you bootstrapped from a terminal state's table entry",
        "a terminal state's entry is never read"),
    "targets from the values at the episode's start": (
        dict(stale=True), "the algorithm is online",
        "a later target reads a value updated earlier"),
    "gamma^n on a window cut short": (
        dict(full_power=True), "its bootstrap is discounted by gamma^(T - u), not gamma^n",
        "a truncated episode bootstraps from the state it stopped in"),
    "rewards[k] taken as the reward of step k - 1": (
        dict(reward_shift=1), "rewards[k] is r_k, the reward of step k", None),
}


@pytest.mark.parametrize("mistake", TD_MISTAKES)
def test_n_step_td_prediction_mistakes_are_caught_and_lose_points(mistake):
    flags, diagnosis, case_name = TD_MISTAKES[mistake]

    def wrong(values, episodes, n, alpha, gamma):
        return book_td(values, episodes, n, alpha, gamma, **flags)

    assert_caught("n_step_td_prediction", wrong, diagnosis, case_name)


def test_n_step_td_prediction_cases_include_truncation_and_the_edge_cases():
    exercise = get_exercise("n_step_td_prediction")
    fixed = exercise.cases()
    random = exercise.random_cases(np.random.default_rng(0))
    episodes = [e for case in fixed + random for e in case.inputs["episodes"]]
    assert any(e["truncated"] and not e["terminated"] for e in episodes)
    assert any(e["truncated"] and e["terminated"] for e in episodes)
    assert any(len(e["rewards"]) == 1 for e in episodes)
    assert {0.0, 1.0} <= {case.inputs["gamma"] for case in fixed}
    assert any(case.inputs["n"] > len(case.inputs["episodes"][0]["rewards"]) for case in fixed)
    assert any(e["truncated"] and not e["terminated"] for case in random
               for e in case.inputs["episodes"])


def test_n_step_td_prediction_returning_nothing_gets_its_own_message():
    def in_place_only(values, episodes, n, alpha, gamma):
        book_td(values, episodes, n, alpha, gamma)

    failure = run_check(get_exercise("n_step_td_prediction"), in_place_only)[0]
    assert failure.status == FAILED and "returned None" in failure.message


QUESTIONS = ["q_unbiased_target", "q_truncated_window", "q_error_reduction",
             "q_best_n_large_alpha"]


@pytest.mark.parametrize("name", QUESTIONS)
def test_questions_explain_every_wrong_letter_and_grade_it_zero(name):
    exercise = get_exercise(name)
    right = exercise.reference()
    wrong_letters = [letter for letter in "abcd" if letter != right]
    explanations = set()
    for letter in wrong_letters:
        results = run_check(exercise, lambda letter=letter: letter)
        assert results[0].status == FAILED
        assert results[0].message.startswith(f"({letter}) is not right: ")
        explanations.add(results[0].message.split(": ", 1)[1])
        assert grader_score(name, lambda letter=letter: letter) == 0.0
    assert len(explanations) == len(wrong_letters) >= 3  # each wrong choice its own reason
    assert run_check(exercise, lambda: f" {right.upper()} ")[0].status == PASSED
    assert "should return one of the letters" in run_check(exercise, lambda: "e")[0].message


def test_lesson_04_has_a_whole_algorithm_exercise_and_three_questions():
    names = [e.name for e in exercises_for_lesson("04_n_step_td")]
    assert names == ["n_step_return", "n_step_td_prediction", *QUESTIONS]
