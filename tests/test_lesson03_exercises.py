"""Lesson 03's exercises: the references pass; for every function exercise at least five
typical mistakes (three for a question) each fail the visible check with their own diagnosis
and lose points with the grader; the solved update step run by the real trainer is the
package's run, and a target function plugged into the trainer changes nothing when it is the
package's."""

from pathlib import Path

import numpy as np
import pytest
import torch
from exercise_checking import (
    assert_diagnosed,
    assert_full_marks,
    assert_logged_mistake,
    assert_reference_passes,
    grader_score,
    loses_points,
    report,
)

from rlcourse.algos.dqn import DQNConfig, bootstrapped_target, dqn_update, train
from rlcourse.exercises import check, get_exercise, run_check
from rlcourse.exercises.check import FAILED, NOT_IMPLEMENTED, PASSED, format_report

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("dqn_target", "double_dqn_target", "epsilon_greedy_actions", "sample_minibatch",
         "dueling_q_values", "dqn_loss", "dqn_update", "q_unbiased_q_target",
         "q_time_limit_target", "q_double_dqn_bias", "q_deadly_triad")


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
    assert_reference_passes(name, seeds=range(3))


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
    assert "never came up" in newest.message and "only from the newest" in newest.message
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


# --- every exercise: at least three typical mistakes, each caught by name and losing points ----

def _gather(q, actions):
    return q.gather(1, actions.unsqueeze(1)).squeeze(1)


def student_update(slip=None):
    """A student's ``dqn_update`` written from the exercise's text, with one slip (or, for
    ``lerp``, ``manual_norm`` and ``mean_q_apart``, a correct alternative)."""
    def update(replay, q_net, target_net, optimizer, config):
        batch = replay.sample(config.batch_size)
        if slip == "samples_twice":
            batch = replay.sample(config.batch_size)
        terminated = batch.terminated
        if slip == "truncation":
            terminated = torch.maximum(batch.terminated, batch.truncated)
        elif slip == "through_termination":
            terminated = torch.zeros_like(terminated)
        discount = config.gamma ** (torch.ones_like(batch.n_steps) if slip == "gamma"
                                    else batch.n_steps)
        context = torch.enable_grad() if slip == "no_detach" else torch.no_grad()
        with context:
            next_target = target_net(batch.next_obs)
            if config.double and slip != "ignores_double":
                best = q_net(batch.next_obs).argmax(dim=1, keepdim=True)
                value = next_target.gather(1, best).squeeze(1)
            else:
                value = next_target.max(dim=1).values
            targets = batch.rewards + discount * (1.0 - terminated) * value
        q_values = q_net(batch.obs)
        q_taken = q_values.max(dim=1).values if slip == "max" else _gather(q_values,
                                                                             batch.actions)
        loss_fn = (torch.nn.functional.smooth_l1_loss if config.loss == "huber"
                   else torch.nn.functional.mse_loss)
        loss = loss_fn(q_taken, targets)
        if slip != "no_zero_grad":
            optimizer.zero_grad()
        loss.backward()
        grad_norm = float("nan")
        if config.max_grad_norm > 0 and slip == "manual_norm":  # the norm by hand, then clip
            grad_norm = float(torch.linalg.vector_norm(torch.cat(
                [p.grad.reshape(-1) for p in q_net.parameters() if p.grad is not None])))
            torch.nn.utils.clip_grad_norm_(q_net.parameters(), config.max_grad_norm)
        elif config.max_grad_norm > 0 and slip != "no_clip":
            grad_norm = float(torch.nn.utils.clip_grad_norm_(q_net.parameters(),
                                                             config.max_grad_norm))
            if slip == "norm_after_clip":
                grad_norm = float(torch.linalg.vector_norm(torch.cat(
                    [p.grad.reshape(-1) for p in q_net.parameters()])))
        mean_q = q_taken.detach().mean().item()
        if slip == "mean_q_apart":  # a separate forward pass, before the step: the same
            with torch.no_grad():
                mean_q = _gather(q_net(batch.obs), batch.actions).mean().item()
        optimizer.step()
        if slip == "mean_q_after":  # read after the step: the Q-values have moved
            with torch.no_grad():
                mean_q = _gather(q_net(batch.obs), batch.actions).mean().item()
        if config.tau < 1.0 and slip != "no_soft_update":
            with torch.no_grad():
                for target_param, param in zip(target_net.parameters(), q_net.parameters(),
                                               strict=True):
                    if slip == "lerp":
                        target_param.lerp_(param, config.tau)
                    else:
                        target_param.mul_(1.0 - config.tau).add_(param, alpha=config.tau)
        return {"loss": loss.item(), "mean_q": mean_q, "grad_norm": grad_norm}
    return update


def student_loss(truncation_bug=False, detach=True, n_step=True, double=True, huber=True,
                 through_termination=False):
    """A student's ``dqn_loss`` with the chosen bugs."""
    def loss_fn(batch, q_net, target_net, gamma):
        q_taken = _gather(q_net(batch.obs), batch.actions)
        with torch.no_grad() if detach else torch.enable_grad():
            next_target = target_net(batch.next_obs)
            if double:
                value = next_target.gather(1, q_net(batch.next_obs).argmax(1, keepdim=True))[:, 0]
            else:
                value = next_target.max(dim=1).values
            ended = (torch.maximum(batch.terminated, batch.truncated) if truncation_bug
                     else batch.terminated)
            if through_termination:
                ended = torch.zeros_like(ended)
            discount = gamma ** batch.n_steps if n_step else gamma
            targets = batch.rewards + discount * (1.0 - ended) * value
        loss = torch.nn.functional.smooth_l1_loss if huber else torch.nn.functional.mse_loss
        return loss(q_taken, targets)
    return loss_fn


def _sample_with(index_fn):
    def sample(memory, size, batch_size, rng):
        index = index_fn(size, batch_size, rng)
        return {name: values[index] for name, values in memory.items()}
    return sample


def _whole_capacity(memory, size, batch_size, rng):
    index = rng.integers(0, len(memory["rewards"]), size=batch_size)
    return {name: values[index] for name, values in memory.items()}


def _one_draw(q, e, u, a):
    return a.clone() if u[0] < e else q.argmax(dim=1)


def _detached_value(features, value_layer, advantage_layer):
    advantage = advantage_layer(features)
    return value_layer(features).detach() + advantage - advantage.mean(dim=1, keepdim=True)


def _answer(value):
    return lambda: value


MISTAKES = {
    "dqn_target": [
        ("through termination", lambda r, q, d, g: r + g * q.max(dim=1).values,
         "bootstrapped through termination"),
        ("no bootstrap at all", lambda r, q, d, g: r.clone(), "you did not bootstrap"),
        ("mean over actions", lambda r, q, d, g: r + g * (~d) * q.mean(dim=1),
         "averaged the next Q-values"),
        ("not discounted", lambda r, q, d, g: r + (~d) * q.max(dim=1).values, "not discounted"),
        ("min over actions", lambda r, q, d, g: r + g * (~d) * q.min(dim=1).values,
         "smallest next Q-value"),
    ],
    "double_dqn_target": [
        ("plain DQN target", lambda r, qo, qt, d, g: r + g * (~d) * qt.max(dim=1).values,
         "the plain DQN target"),
        ("online network rates", lambda r, qo, qt, d, g: r + g * (~d) * qo.max(dim=1).values,
         "rated a* with the online network"),
        ("networks swapped",
         lambda r, qo, qt, d, g: r + g * (~d) * qo.gather(1, qt.argmax(1, keepdim=True))[:, 0],
         "the networks are swapped"),
        ("through termination",
         lambda r, qo, qt, d, g: r + g * qt.gather(1, qo.argmax(1, keepdim=True))[:, 0],
         "bootstrapped through termination"),
        ("not discounted",
         lambda r, qo, qt, d, g: r + (~d) * qt.gather(1, qo.argmax(1, keepdim=True))[:, 0],
         "not discounted"),
        ("no bootstrap at all", lambda r, qo, qt, d, g: r.clone(), "you did not bootstrap"),
    ],
    "epsilon_greedy_actions": [
        ("explores when uniform >= epsilon",
         lambda q, e, u, a: torch.where(u >= e, a, q.argmax(dim=1)), "explored where uniform >="),
        ("one draw for the whole batch", _one_draw, "every state followed the first draw"),
        ("argmin", lambda q, e, u, a: torch.where(u < e, a, q.argmin(dim=1)), "smallest Q-value"),
        ("explores at uniform == epsilon",
         lambda q, e, u, a: torch.where(u <= e, a, q.argmax(dim=1)), "at uniform == epsilon"),
        ("never explores", lambda q, e, u, a: q.argmax(dim=1), "you never explored"),
        ("always explores", lambda q, e, u, a: a.clone(), "you always explored"),
    ],
    "sample_minibatch": [
        ("no randomness", _sample_with(lambda size, b, rng: np.arange(b) % size),
         "do not depend on rng"),
        ("the global generator",
         _sample_with(lambda size, b, rng: np.random.randint(0, size, size=b)),  # noqa: NPY002
         "the same seed gave a different batch"),
        ("a run of consecutive slots",
         _sample_with(lambda size, b, rng: (rng.integers(size) + np.arange(b)) % size),
         "neighbouring slots"),
        ("the whole capacity", _whole_capacity, "only slots 0.."),
        ("without replacement",
         _sample_with(lambda size, b, rng: rng.choice(size, b, replace=False)),
         "sampling is with replacement"),
        ("one random start, then a fixed stride",
         _sample_with(lambda size, b, rng: (rng.integers(size) + 3 * np.arange(b)) % size),
         "j -> j + 3 (mod size)"),
        ("the oldest slot left out",
         _sample_with(lambda size, b, rng: rng.integers(1, size, size=b) if size > 1
                      else np.zeros(b, dtype=int)),
         "slot 0 never came up"),
        ("only the newest half",
         _sample_with(lambda size, b, rng: rng.integers(size // 2, size, size=b)),
         "only from the newest transitions"),
        ("each index used twice",
         _sample_with(lambda size, b, rng: np.repeat(rng.integers(0, size, (b + 1) // 2),
                                                     2)[:b]),
         "repeat the index just before"),
    ],
    "dueling_q_values": [
        ("no mean subtracted", lambda f, v, a: v(f) + a(f), "without subtracting the mean"),
        ("max subtracted", lambda f, v, a: v(f) + a(f) - a(f).max(dim=1, keepdim=True).values,
         "subtracted the largest advantage"),
        ("mean over the batch", lambda f, v, a: v(f) + a(f) - a(f).mean(dim=0, keepdim=True),
         "over the batch (dim 0)"),
        ("V missing", lambda f, v, a: a(f) - a(f).mean(dim=1, keepdim=True), "V(s) is missing"),
        ("value detached", _detached_value, "no gradient reaches the value layer"),
    ],
    "dqn_loss": [
        ("the colleague's buggy loss", student_loss(truncation_bug=True, detach=False),
         "reaches the target network"),
        ("detached, but truncation still terminates", student_loss(truncation_bug=True),
         "treated truncation as termination"),
        ("through termination", student_loss(through_termination=True),
         "bootstrapped through termination"),
        ("gamma instead of gamma^n", student_loss(n_step=False), "gamma ** batch.n_steps"),
        ("the plain DQN target", student_loss(double=False), "plain DQN target"),
        ("squared error", student_loss(huber=False), "squared error"),
    ],
    "dqn_update": [
        ("truncation as termination", student_update("truncation"),
         "treated truncation as termination"),
        ("through termination", student_update("through_termination"),
         "bootstrapped through termination"),
        ("target with gradients", student_update("no_detach"), "reached the target network"),
        ("no soft update", student_update("no_soft_update"), "the target network never moved"),
        ("max instead of gather", student_update("max"), "the Q-value of the action taken"),
        ("gamma instead of gamma^n", student_update("gamma"), "gamma ** batch.n_steps"),
        ("config.double ignored", student_update("ignores_double"), "ignores config.double"),
        ("no zero_grad", student_update("no_zero_grad"), "optimizer.zero_grad()"),
        ("no clipping", student_update("no_clip"), "is NaN: with config.max_grad_norm > 0"),
        ("two minibatches", student_update("samples_twice"), "called 2 times"),
    ],
    "q_unbiased_q_target": [
        ("a", _answer("a"), "max of noisy estimates"), ("b", _answer("b"), "bootstraps"),
        ("d", _answer("d"), "reduces the max's upward bias"),
    ],
    "q_time_limit_target": [
        ("treated as terminal", _answer(1.0), "time limit as termination"),
        ("undiscounted", _answer(81.0), "discounted"),
        ("the other Q-value", _answer(75.25), "max over the actions"),
        ("reward left out", _answer(79.2), "add the reward"),
    ],
    "q_double_dqn_bias": [
        ("a", _answer("a"), "correlated"), ("c", _answer("c"), "does reduce the bias"),
        ("d", _answer("d"), "not a mirror image"),
    ],
    "q_deadly_triad": [
        ("b", _answer("b"), "remedies"), ("c", _answer("c"), "Monte-Carlo returns"),
        ("d", _answer("d"), "tuning choices"),
    ],
}
MISTAKE_CASES = [(name, label, fn, diagnosis) for name, mistakes in MISTAKES.items()
                 for label, fn, diagnosis in mistakes]


def test_every_lesson03_exercise_has_five_mistakes_with_their_own_diagnosis():
    from rlcourse.exercises import exercises_for_lesson

    assert {e.name for e in exercises_for_lesson("03_dqn")} == set(MISTAKES)
    for name, mistakes in MISTAKES.items():
        assert len(mistakes) >= (3 if name.startswith("q_") else 5), name
        diagnoses = [diagnosis for _, _, diagnosis in mistakes]
        assert len(set(diagnoses)) == len(diagnoses), name


@pytest.mark.parametrize(("name", "label", "fn", "diagnosis"), MISTAKE_CASES,
                         ids=[f"{n}-{label}" for n, label, _, _ in MISTAKE_CASES])
def test_mistake_fails_the_check_by_name_and_loses_points(name, label, fn, diagnosis):
    if name.startswith("q_"):
        failure = first_failure(name, fn)
        assert diagnosis in failure.message, (failure.case.name, failure.message)
        assert loses_points(name, fn)
        return
    # Its own diagnosis, the hint at most once, at most 1/4 of the points from the grader.
    text = assert_diagnosed(name, fn, diagnosis)
    others = [d for _, other, d in MISTAKES[name] if other != label and d not in diagnosis]
    assert not any(d in text for d in others), text


@pytest.mark.parametrize(("slip", "diagnosis"), [
    ("mean_q_after", "before optimizer.step()"),
    ("norm_after_clip", "the norm before clipping"),
])
def test_a_wrong_metric_of_a_right_update_loses_only_the_logged_part(slip, diagnosis):
    assert_logged_mistake("dqn_update", student_update(slip), diagnosis)


@pytest.mark.parametrize("alternative", ["lerp", "manual_norm", "mean_q_apart"])
def test_correct_alternatives_of_the_update_get_full_marks(alternative):
    assert_full_marks("dqn_update", student_update(alternative))


def test_correct_samplers_get_full_marks():
    assert_full_marks("sample_minibatch", _sample_with(lambda size, b, rng: rng.choice(size, b)))
    assert_full_marks("sample_minibatch", _sample_with(
        lambda size, b, rng: np.floor(rng.random(b) * size).astype(int)))


def test_a_target_mistake_is_charged_on_the_target_exercise_only():
    """The grader runs the update with the reference targets bound to their names; the
    visible check runs the student's own."""
    namespace = _solution_namespace()

    def dqn_target(rewards, next_q_values, terminated, gamma):  # through termination
        return rewards + gamma * next_q_values.max(dim=1).values

    def double_dqn_target(rewards, next_q_online, next_q_target, terminated, gamma):
        return rewards + gamma * next_q_target.max(dim=1).values  # the plain DQN target

    namespace.update(dqn_target=dqn_target, double_dqn_target=double_dqn_target)
    update = namespace["dqn_update"]
    assert report("dqn_update", update).startswith("✗")
    assert grader_score("dqn_update", update) == 1.0
    assert grader_score("dqn_target", dqn_target) <= 0.25
    assert grader_score("double_dqn_target", double_dqn_target) <= 0.25


def test_cases_are_grouped_and_the_update_has_its_edge_cases():
    from rlcourse.exercises import exercises_for_lesson

    for exercise in exercises_for_lesson("03_dqn"):
        if exercise.name.startswith("q_"):
            continue
        assert all(c.group for c in exercise.cases()), exercise.name
        assert {c.group for c in exercise.random_cases(np.random.default_rng(0))} == {
            "random cases"}, exercise.name
    update = get_exercise("dqn_update")
    assert update.logged_share == pytest.approx(1 / 3)
    assert set(update.graded_with) == {"dqn_target", "double_dqn_target", "dqn_loss"}
    gammas = {c.inputs["config"]["gamma"] for c in update.cases()}
    assert {0.0, 1.0} <= gammas


def test_the_solution_update_step_matches_the_package_and_its_slips_are_not_the_reference():
    """The hand-written update of the tests passes; the grader's slip variants each differ
    from the package's update (so they can only name a mistake, never excuse one)."""
    from rlcourse.exercises import lesson03

    assert all(r.status == PASSED for r in run_check(get_exercise("dqn_update"),
                                                     student_update()))
    case = next(c for c in get_exercise("dqn_update").cases()
                if c.name.startswith("the course's CartPole recipe"))  # Double, 3-step, soft
    expected = lesson03._call_dqn_update(dqn_update, case.inputs)
    assert lesson03._same_run(lesson03._call_dqn_update(lesson03._slipped_update("none"),
                                                        case.inputs), expected)
    for slip in lesson03.UPDATE_SLIPS:
        if slip in ("no_clip", "loss_kind", "through_termination"):
            continue  # these need settings other than this case's to matter
        variant = lesson03._call_dqn_update(lesson03._slipped_update(slip), case.inputs)
        assert not lesson03._same_run(variant, expected), slip


def test_update_cases_hold_terminated_and_truncated_transitions():
    from rlcourse.exercises import lesson03

    for case in get_exercise("dqn_update").cases():
        memory = case.inputs["memory"]
        transitions = lesson03._random_transitions(np.random.default_rng(case.inputs["seed"]),
                                                   memory["size"], memory["obs_dim"],
                                                   memory["num_actions"], memory["max_n"])
        assert transitions.terminated.any() and transitions.truncated.any()
        assert not (transitions.terminated.astype(bool) & transitions.truncated.astype(bool)).any()


def _solution_namespace():
    """The namespace of every solved function of solutions/03_dqn.ipynb (as in a notebook)."""
    import nbformat

    notebook = nbformat.read(ROOT / "solutions" / "03_dqn.ipynb", as_version=4)
    namespace = {}
    for cell in notebook.cells:
        if cell.cell_type == "code" and cell.metadata.get("nbgrader", {}).get("solution"):
            source = "\n".join(line for line in cell.source.splitlines()
                               if "### " not in line)
            exec("import numpy as np\nimport torch\nfrom rlcourse.algos.dqn import DQNConfig\n"
                 "from rlcourse.replay import ReplaySample\n" + source, namespace)
    return namespace


def _solution_function(name):
    """The solved function of exercise ``name`` from solutions/03_dqn.ipynb."""
    return _solution_namespace()[name]


def test_the_solved_update_step_in_the_real_trainer_is_the_package_run():
    update = _solution_function("dqn_update")
    config = {"env_id": "CartPole-v1", "total_steps": 1_500, "num_envs": 2,
              "learning_starts": 200, "batch_size": 16, "buffer_size": 1_000,
              "hidden_sizes": [16], "seed": 4, "n_step": 3, "double": True, "tau": 0.05,
              "anneal_lr": True}
    plain = train(DQNConfig(**config), progress=False)
    student = train(DQNConfig(**config), progress=False, update_fn=update)
    assert student.log.returns == plain.log.returns
    for name, tensor in plain.q_net.state_dict().items():
        torch.testing.assert_close(student.q_net.state_dict()[name], tensor, rtol=0, atol=0)
