"""Lesson 03's exercises: the references pass, typical mistakes get precise messages, and a
target function plugged into the real DQN trainer changes nothing when it is the package's."""

import numpy as np
import pytest
import torch

from rlcourse.algos.dqn import DQNConfig, bootstrapped_target, train
from rlcourse.exercises import check, get_exercise, run_check
from rlcourse.exercises.check import FAILED, NOT_IMPLEMENTED, PASSED, format_report

NAMES = ("dqn_target", "double_dqn_target", "epsilon_greedy_actions", "sample_minibatch")


def first_failure(name, fn):
    results = run_check(get_exercise(name), fn)
    failures = [r for r in results if r.status != PASSED]
    assert failures, f"{name}: the mistake passed every case"
    return failures[0]


def failing_check_output(name, fn, capsys):
    """What ``check`` prints for ``fn``, after asserting that the check fails."""
    assert not check(name, fn)
    return capsys.readouterr().out


@pytest.mark.parametrize("name", NAMES)
def test_references_pass_fixed_and_random_cases(name):
    exercise = get_exercise(name)
    cases = exercise.cases()
    for seed in range(3):
        cases += exercise.random_cases(np.random.default_rng(seed))
    results = run_check(exercise, exercise.reference, cases)
    assert [r.message for r in results if r.status != PASSED] == []


@pytest.mark.parametrize("name", NAMES)
def test_blank_says_not_implemented(name):
    def blank(*args):
        raise NotImplementedError()

    exercise = get_exercise(name)
    results = run_check(exercise, blank)
    assert [r.status for r in results] == [NOT_IMPLEMENTED]
    assert "not implemented yet" in format_report(exercise, results)


# --- dqn_target ------------------------------------------------------------------------------

def test_bootstrapping_through_termination_is_diagnosed(capsys):
    def through_termination(rewards, next_q_values, terminated, gamma):
        return rewards + gamma * next_q_values.max(dim=1).values

    out = failing_check_output("dqn_target", through_termination, capsys)
    assert "case 'termination stops the bootstrap'" in out
    assert "y_1 should be -1, you returned 2.6 (you bootstrapped through termination" in out
    assert "hint:" in out


def test_not_bootstrapping_through_truncation_is_diagnosed():
    exercise = get_exercise("dqn_target")
    truncated_case = next(c for c in exercise.cases() if "truncation" in c.name)
    [result] = run_check(exercise, lambda rewards, q, terminated, gamma: rewards.clone(),
                         [truncated_case])
    assert result.status == FAILED
    assert result.message.startswith("y_0 should be 3.47, you returned 0.5")
    assert "a time limit is not a terminal state" in result.message


def test_other_dqn_target_slips_are_named():
    mean = first_failure("dqn_target", lambda r, q, d, g: r + g * (~d) * q.mean(dim=1))
    assert "averaged the next Q-values over the actions" in mean.message
    undiscounted = first_failure("dqn_target", lambda r, q, d, g: r + (~d) * q.max(dim=1).values)
    assert "not discounted: multiply it by gamma" in undiscounted.message
    # gamma as a float only: fails on the per-transition discount with a clear shape message.
    scalar_only = first_failure(
        "dqn_target", lambda r, q, d, g: r + float(g) * (~d) * q.max(dim=1).values)
    assert "n-step" in scalar_only.case.name


# --- double_dqn_target -------------------------------------------------------------------------

def test_max_of_target_in_double_dqn_is_diagnosed(capsys):
    def max_of_target(rewards, next_q_online, next_q_target, terminated, gamma):
        return rewards + gamma * (~terminated) * next_q_target.max(dim=1).values

    out = failing_check_output("double_dqn_target", max_of_target, capsys)
    assert "y_0 should be 2.8, you returned 6.4 (you took max_a Q_target(s', a), the plain DQN" \
           " target" in out


def test_double_dqn_other_slips_are_named():
    online_value = first_failure(
        "double_dqn_target", lambda r, qo, qt, d, g: r + g * (~d) * qo.max(dim=1).values)
    assert "rated a* with the online network" in online_value.message
    swapped = first_failure(
        "double_dqn_target",
        lambda r, qo, qt, d, g: r + g * (~d) * qo.gather(1, qt.argmax(1, keepdim=True))[:, 0])
    assert "the networks are swapped" in swapped.message

    def through_termination(r, qo, qt, d, g):
        return r + g * qt.gather(1, qo.argmax(1, keepdim=True))[:, 0]

    assert "bootstrapped through termination" in first_failure(
        "double_dqn_target", through_termination).message


# --- epsilon_greedy_actions --------------------------------------------------------------------

def test_exploring_when_uniform_at_least_epsilon_is_diagnosed(capsys):
    def backwards(q_values, epsilon, uniform, random_actions):
        return torch.where(uniform >= epsilon, random_actions, q_values.argmax(dim=1))

    out = failing_check_output("epsilon_greedy_actions", backwards, capsys)
    assert "the action of state 0 should be 1, you returned 2 (you explored where uniform >= " \
           "epsilon" in out


def test_epsilon_greedy_boundary_ties_and_argmin():
    at_boundary = first_failure(
        "epsilon_greedy_actions", lambda q, e, u, a: torch.where(u <= e, a, q.argmax(dim=1)))
    assert "at uniform == epsilon you explored" in at_boundary.message
    argmin = first_failure(
        "epsilon_greedy_actions", lambda q, e, u, a: torch.where(u < e, a, q.argmin(dim=1)))
    assert "smallest Q-value" in argmin.message

    def last_of_ties(q, e, u, a):
        last = q.shape[1] - 1 - q.flip(dims=[1]).argmax(dim=1)
        return torch.where(u < e, a, last)

    ties = first_failure("epsilon_greedy_actions", last_of_ties)
    assert ties.case.name == "ties take the first maximal action"
    assert "first maximal action" in ties.message


# --- sample_minibatch ----------------------------------------------------------------------------

def test_sampling_from_the_unfilled_part_is_diagnosed(capsys):
    def whole_capacity(memory, size, batch_size, rng):
        index = rng.integers(0, len(memory["rewards"]), size=batch_size)
        return {name: values[index] for name, values in memory.items()}

    out = failing_check_output("sample_minibatch", whole_capacity, capsys)
    assert "case 'partly filled: 3 of 8 slots hold transitions'" in out
    assert "only slots 0..2 hold transitions (size = 3" in out
    assert "draw indices from [0, size)" in out


def test_minibatch_mixups_and_bias_are_named():
    separate = first_failure(
        "sample_minibatch",
        lambda m, size, b, rng: {k: v[rng.integers(0, size, b)] for k, v in m.items()})
    assert "mixes transitions" in separate.message
    newest = first_failure(
        "sample_minibatch",
        lambda m, size, b, rng: {k: v[np.full(b, size - 1)] for k, v in m.items()})
    assert "came up 0 times" in newest.message and "same probability" in newest.message
    without_replacement = first_failure(
        "sample_minibatch",
        lambda m, size, b, rng: {k: v[rng.choice(size, b, replace=False)] for k, v in m.items()})
    assert "sampling is with replacement" in without_replacement.message
    missing_key = first_failure(
        "sample_minibatch", lambda m, size, b, rng: {"obs": m["obs"][:b]})
    assert "with the memory's keys" in missing_key.message


# --- the trainer's hook --------------------------------------------------------------------------

def test_target_fn_hook_with_the_default_changes_nothing():
    def config(**changes):
        return DQNConfig(**{"env_id": "CartPole-v1", "total_steps": 1_200, "num_envs": 2,
                            "learning_starts": 200, "batch_size": 16, "buffer_size": 1_000,
                            "hidden_sizes": [16], "target_update_interval": 100, "seed": 3,
                            "n_step": 2, **changes})

    for double in (False, True):
        plain = train(config(double=double), progress=False)
        hooked = train(config(double=double), progress=False, target_fn=bootstrapped_target)
        assert hooked.log.returns == plain.log.returns and hooked.log.steps == plain.log.steps
        for name, tensor in plain.q_net.state_dict().items():
            torch.testing.assert_close(hooked.q_net.state_dict()[name], tensor, rtol=0, atol=0)


def test_target_fn_hook_gets_the_documented_arguments_and_rejects_bad_shapes():
    seen = {}

    def spy(rewards, next_q_target, next_q_online, terminated, n_steps, gamma):
        seen.update(rewards=rewards.shape, next_q_target=next_q_target.shape,
                    online=None if next_q_online is None else next_q_online.shape,
                    terminated=terminated.dtype, n_steps=n_steps.shape, gamma=gamma)
        return bootstrapped_target(rewards, next_q_target, next_q_online, terminated, n_steps,
                                   gamma)

    config = DQNConfig(total_steps=300, learning_starts=100, batch_size=8, buffer_size=500,
                       hidden_sizes=[8], double=True, gamma=0.9)
    train(config, progress=False, target_fn=spy)
    assert seen == {"rewards": (8,), "next_q_target": (8, 2), "online": (8, 2),
                    "terminated": torch.bool, "n_steps": (8,), "gamma": 0.9}
    with pytest.raises(ValueError, match=r"target_fn must return a tensor of shape \(8,\)"):
        train(config, progress=False,
              target_fn=lambda r, qt, qo, d, n, g: qt.max(dim=1, keepdim=True).values)
