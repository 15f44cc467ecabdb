"""Lesson 06's exercises: the references and independent solutions pass, and for every exercise
at least three typical wrong implementations fail the visible check with their own diagnosis
and lose points with the grader's own judging code."""

import numpy as np
import pytest
import torch
from exercise_checking import (
    assert_blank_says_not_implemented,
    assert_diagnosed,
    assert_each_wrong_answer_explained,
    assert_full_marks,
    assert_logged_mistake,
    assert_reference_passes,
    report,
)

from rlcourse.algos import a3c
from rlcourse.exercises import exercises_for_lesson, get_exercise
from rlcourse.exercises.lesson06 import _attached_advantage_update, _call_a3c_update

LESSON = "06_a3c"
NAMES = [e.name for e in exercises_for_lesson(LESSON)]


# --- independent solutions, as a student would write them, with flags for the usual slips ----

def make_share(create=True, share_stats=True, share_step=True, names_from=None, shape="like",
               step_kind="tensor", first_only=False, start=0.0, returns=True,
               first_group_only=False, one_step=False, step_factory=None):
    """A student's ``share_optimizer_state``; each flag plants one typical mistake."""

    def share_optimizer_state(optimizer, names):
        if not create:  # "the parameters are shared already"
            for group in optimizer.param_groups:
                for parameter in group["params"]:
                    parameter.share_memory_()
            return optimizer
        common = torch.zeros(()).share_memory_()
        groups = optimizer.param_groups[:1] if first_group_only else optimizer.param_groups
        for group in groups:
            for index, parameter in enumerate(group["params"]):
                if first_only and index > 0:
                    break
                state = optimizer.state[parameter]
                if one_step:
                    state["step"] = common
                elif step_factory is not None:
                    state["step"] = step_factory().share_memory_()
                elif step_kind == "tensor":
                    step = torch.zeros(())
                    state["step"] = step.share_memory_() if share_step else step
                else:
                    state["step"] = 0
                for name in names_from or names:
                    statistic = (torch.full_like(parameter, start) if shape == "like"
                                 else torch.zeros(()))
                    state[name] = statistic.share_memory_() if share_stats else statistic
        return optimizer if returns else None

    return share_optimizer_state


def make_update(hand_over=True, bootstrap_terminal=False, bootstrap_truncated=True,
                bootstrap_last=True, detach_advantage=True, entropy_sign=-1.0, step_local=False,
                zero_grad=True, clip=True, use_valid=True, use_lambda=True, global_forward=False,
                log="before"):
    """A student's A3C update (about 30 lines, the paper's backward loop for the returns);
    each flag plants one typical mistake."""

    def a3c_update(local_model, global_model, optimizer, rollout, config):
        steps = rollout.rewards.shape[0]
        obs = rollout.obs.reshape(steps + 1, -1)
        model = global_model if global_forward else local_model
        distribution, values = model(obs[:steps])
        with torch.no_grad():
            bootstrap = local_model.value(obs[steps:])[0]
        terminated, truncated = rollout.terminated[-1, 0], rollout.truncated[-1, 0]
        if terminated:
            end = bootstrap if bootstrap_terminal else 0.0
        elif truncated:
            end = bootstrap if bootstrap_truncated else 0.0
        else:
            end = bootstrap if bootstrap_last else 0.0
        lam = config.gae_lambda if use_lambda else 1.0
        v = values.detach()
        returns = torch.zeros(steps)
        big_r, next_value = end, end
        for t in reversed(range(steps)):
            big_r = rollout.rewards[t, 0] + config.gamma * ((1 - lam) * next_value
                                                             + lam * big_r)
            returns[t] = big_r
            next_value = v[t]
        valid = rollout.valid[:, 0] if use_valid else torch.ones(steps, dtype=torch.bool)
        advantages = returns - (v if detach_advantage else values)
        log_probs = distribution.log_prob(rollout.actions[:, 0])
        loss = (-(log_probs[valid] * advantages[valid]).mean()
                + config.vf_coef * ((values[valid] - returns[valid]) ** 2).mean()
                + entropy_sign * config.ent_coef * distribution.entropy()[valid].mean())
        if zero_grad:
            model.zero_grad()
        loss.backward()
        if clip and config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
        if step_local:
            with torch.no_grad():
                for parameter in local_model.parameters():
                    parameter -= config.learning_rate * parameter.grad
            return {"loss": loss.item()}
        if hand_over and not global_forward:
            for local, shared in zip(local_model.parameters(), global_model.parameters(),
                                     strict=True):
                shared.grad = local.grad
        optimizer.step()
        if log == "policy":
            return {"loss": -(log_probs[valid] * advantages[valid]).mean().item()}
        if log == "none":
            return {}
        if log == "tensor":
            return {"loss": loss.detach()}
        return {"loss": loss.item()}

    return a3c_update


# --- every exercise --------------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_references_pass_fixed_and_random_cases(name):
    assert_reference_passes(name)


def test_lesson_has_the_issue_s_exercises():
    assert {"share_optimizer_state", "a3c_update"} <= set(NAMES)
    assert sum(name.startswith("q_") for name in NAMES) >= 3


@pytest.mark.parametrize("name, fn", [
    ("share_optimizer_state", make_share()),
    ("a3c_update", make_update()),
])
def test_independent_solutions_pass_with_full_marks(name, fn):
    assert_full_marks(name, fn)


@pytest.mark.parametrize("name", NAMES)
def test_blank_says_not_implemented(name):
    assert_blank_says_not_implemented(name)


# --- share_optimizer_state ---------------------------------------------------------------------

def test_share_cases_hold_both_optimisers_and_extra_statistics():
    cases = get_exercise("share_optimizer_state").cases()
    assert {c.inputs["optimizer"] for c in cases} == {"adam", "rmsprop"}
    assert any(len(c.inputs["names"]) > 2 for c in cases)
    assert {c.inputs["worker_steps"] for c in cases} >= {1, 2, 3}


@pytest.mark.parametrize("fn, phrases", [
    (make_share(create=False), ["no state before its first step", "lazily"]),
    (make_share(share_stats=False), ["is not in shared memory", "share_memory_()"]),
    (make_share(share_step=False), ["the step counter 'step' is not in shared memory"]),
    (make_share(names_from=("exp_avg", "exp_avg_sq")), ["you were given names=('square_avg',)"]),
    (make_share(shape="scalar"), ["has the parameter's shape"]),
    (make_share(step_kind="int"), ["'step' is a int, not a tensor"]),
    (make_share(first_only=True), ["parameter 1", "has no state"]),
    (make_share(start=1.0), ["does not start at zero"]),
    (make_share(returns=False), ["should return the optimizer"]),
    (make_share(first_group_only=True), ["param_groups[1] have no state",
                                         "not only param_groups[0]"]),
    (make_share(one_step=True), ["share one 'step' tensor", "its own step counter"]),
])
def test_share_slips_are_diagnosed(fn, phrases):
    assert_diagnosed("share_optimizer_state", fn, *phrases)


@pytest.mark.parametrize("fn", [make_share(step_factory=lambda: torch.tensor(0.0)),
                                make_share(step_factory=lambda: torch.zeros((),
                                                                           dtype=torch.float32))],
                         ids=["torch.tensor(0.0)", "zeros with a dtype"])
def test_correct_alternatives_of_the_shared_state_get_full_marks(fn):
    assert_full_marks("share_optimizer_state", fn)


def test_every_case_is_in_a_group():
    for name in ("share_optimizer_state", "a3c_update"):
        exercise = get_exercise(name)
        cases = exercise.cases() + exercise.random_cases(np.random.default_rng(0))
        assert all(c.group for c in cases), name
        assert len({c.group for c in cases}) >= 4, name
    share = get_exercise("share_optimizer_state").cases()
    assert any(c.inputs["groups"] == 2 for c in share)
    updates = get_exercise("a3c_update").cases()
    assert sum(c.inputs["config"].get("gae_lambda", 1.0) < 1 for c in updates) >= 4


def test_the_check_steps_the_optimiser_in_a_real_forked_worker():
    exercise = get_exercise("share_optimizer_state")
    case = exercise.cases()[0]
    shared = exercise.call(exercise.reference, case.inputs)
    assert shared["worker"] == "ok"
    assert all(v == case.inputs["worker_steps"] for v in shared["seen"]["state"]["step"])
    # Unshared statistics: the worker's step moves the (shared) parameters, not the statistics
    # the main process sees.
    private = exercise.call(make_share(share_stats=False), case.inputs)
    assert private["seen"]["parameters"] == pytest.approx(shared["seen"]["parameters"])
    assert not any(private["seen"]["state"]["exp_avg"])


# --- a3c_update --------------------------------------------------------------------------------

def test_update_cases_hold_terminations_truncations_reset_rows_and_t_max_1():
    exercise = get_exercise("a3c_update")
    cases = exercise.cases()
    runs = [exercise.call(exercise.reference, c.inputs)["updates"] for c in cases]
    assert any(u["terminated"] for run in runs for u in run)
    assert any(u["truncated"] for run in runs for u in run)
    assert any(u["reset_row"] for run in runs for u in run)
    assert any(c.inputs["config"]["t_max"] == 1 for c in cases)
    assert {0.0, 1.0} <= {c.inputs["config"].get("gamma", 0.99) for c in cases}
    assert {"adam", "rmsprop"} == {c.inputs["config"]["optimizer"] for c in cases}


def test_the_attached_advantage_variant_differs_only_in_the_critic():
    case = get_exercise("a3c_update").cases()[0]
    want = _call_a3c_update(a3c.a3c_update, {**case.inputs, "updates": 1})
    slip = _call_a3c_update(_attached_advantage_update, {**case.inputs, "updates": 1})
    assert slip["updates"][0]["grad"] != pytest.approx(want["updates"][0]["grad"])


@pytest.mark.parametrize("fn, phrases", [
    (make_update(hand_over=False), ["no gradient on the shared parameters",
                                    "global_param.grad = local_param.grad"]),
    (make_update(bootstrap_terminal=True), ["you bootstrapped at a termination"]),
    (make_update(bootstrap_truncated=False), ["you did not bootstrap at a truncation"]),
    (make_update(bootstrap_last=False), ["the rollout's end was not bootstrapped"]),
    (make_update(detach_advantage=False), ["the advantage was not detached"]),
    (make_update(entropy_sign=1.0), ["the entropy term has the wrong sign"]),
    (make_update(step_local=True), ["changed the local network's parameters",
                                    "never stepped"]),
    (make_update(zero_grad=False), ["local_model.zero_grad()"]),
    (make_update(clip=False), ["the gradient was not clipped"]),
    (make_update(use_valid=False), ["reset-only row"]),
    (make_update(use_lambda=False), ["config.gae_lambda was ignored"]),
    (make_update(global_forward=True), ["you ran the global network"]),
])
def test_update_slips_are_diagnosed(fn, phrases):
    assert_diagnosed("a3c_update", fn, *phrases)


@pytest.mark.parametrize("fn, phrases", [
    (make_update(log="policy"), ["the policy term alone"]),
    (make_update(log="none"), ["the metrics should hold 'loss'"]),
])
def test_an_update_that_logs_a_wrong_loss_loses_only_the_logged_part(fn, phrases):
    assert_logged_mistake("a3c_update", fn, *phrases)


def test_a_loss_logged_as_a_one_element_tensor_gets_full_marks():
    assert_full_marks("a3c_update", make_update(log="tensor"))


def test_an_update_that_steps_twice_or_returns_nothing_is_told_so():
    def twice(local_model, global_model, optimizer, rollout, config):
        make_update()(local_model, global_model, optimizer, rollout, config)
        optimizer.step()
        return {}

    def nothing(local_model, global_model, optimizer, rollout, config):
        make_update()(local_model, global_model, optimizer, rollout, config)

    assert_diagnosed("a3c_update", twice, "called 2 times")
    assert_diagnosed("a3c_update", nothing, "should return a dict")


def test_a_student_update_drives_the_real_trainer_with_one_worker():
    settings = {**a3c.DEFAULTS["CartPole-v1"], "total_steps": 1_500, "seed": 3, "workers": 1,
                "eval_interval": 0, "hidden_sizes": [16], "value_hidden_sizes": [16]}
    ours = a3c.train(a3c.A3CConfig(**settings), update_fn=make_update(), progress=False)
    reference = a3c.train(a3c.A3CConfig(**settings), progress=False)
    assert ours.log.returns == pytest.approx(reference.log.returns)
    for mine, theirs in zip(ours.model.parameters(), reference.model.parameters(), strict=True):
        assert torch.allclose(mine, theirs, atol=1e-4)


# --- questions ---------------------------------------------------------------------------------

QUESTION_MISTAKES = {
    "q_hogwild_sparsity": ["a", "c", "d"],
    "q_n_step_return": [2.71, 5.0, 4.33, 1.458],
    "q_two_core_speedup": ["a", "c", "d"],
    "q_shared_statistics": ["a", "b", "d"],
}


@pytest.mark.parametrize("name", sorted(QUESTION_MISTAKES))
def test_every_typical_wrong_answer_gets_its_own_explanation(name):
    assert_each_wrong_answer_explained(name, QUESTION_MISTAKES[name])


def test_the_n_step_question_has_the_number_the_package_gives():
    from rlcourse.advantages import generalized_advantages

    values = torch.tensor([[0.0], [0.0], [0.0], [2.0]])  # only V(s_3), the bootstrap, matters
    truncated = torch.tensor([[False], [False], [True]])
    advantages = generalized_advantages(torch.ones(3, 1), values, torch.zeros_like(truncated),
                                        truncated, 0.9, 1.0)
    assert (advantages[0, 0] + values[0, 0]).item() == pytest.approx(4.168)
    assert report("q_n_step_return", lambda: 4.168).startswith("✓")
