"""Lesson 05's exercises: the references and independent solutions pass, and for every exercise
at least three typical wrong implementations fail the visible check with their own diagnosis
and lose points with the grader's own judging code."""

import pytest
import torch
from exercise_checking import (
    assert_blank_says_not_implemented,
    assert_diagnosed,
    assert_each_wrong_answer_explained,
    assert_full_marks,
    assert_reference_passes,
    report,
)

from rlcourse.algos import a2c
from rlcourse.exercises import exercises_for_lesson, get_exercise

LESSON = "05_actor_critic"
NAMES = [e.name for e in exercises_for_lesson(LESSON)]


# --- independent solutions, as a student would write them, with flags for the usual slips ----

def make_td_errors(no_bootstrap="terminated", swap=False, subtract=True, discount=True):
    def td_errors(rewards, values, terminated, truncated, gamma):
        ends = {"terminated": terminated, "ended": terminated | truncated,
                "never": torch.zeros_like(terminated)}[no_bootstrap]
        current, following = (values[1:], values[:-1]) if swap else (values[:-1], values[1:])
        target = rewards + (gamma if discount else 1.0) * (~ends).float() * following
        return target - current if subtract else target
    return td_errors


def make_gae(stop="ended", factor="gamma*lambda", bootstrap="terminated", add_values=False,
             forward=False):
    def generalized_advantages(rewards, values, terminated, truncated, gamma, gae_lambda):
        steps = rewards.shape[0]
        no_bootstrap = terminated if bootstrap == "terminated" else terminated | truncated
        cut = {"ended": terminated | truncated, "terminated": terminated,
               "never": torch.zeros_like(terminated)}[stop]
        k = {"gamma*lambda": gamma * gae_lambda, "gamma": gamma}[factor]
        advantages = torch.zeros_like(rewards)
        running = torch.zeros_like(rewards[0])
        order = range(steps) if forward else reversed(range(steps))
        for t in order:
            delta = rewards[t] + gamma * (~no_bootstrap[t]).float() * values[t + 1] - values[t]
            running = delta + k * (~cut[t]).float() * running
            advantages[t] = running
        return advantages + values[:-1] if add_values else advantages
    return generalized_advantages


def make_loss(detach_advantages=True, entropy_sign=-1.0, reduce="mean", value_scale=1.0,
              detach_returns=True):
    def actor_critic_loss(log_probs, advantages, values, returns, entropy, vf_coef, ent_coef):
        a = advantages.detach() if detach_advantages else advantages
        r = returns.detach() if detach_returns else returns
        total = getattr(torch, reduce)
        return (-total(log_probs * a) + value_scale * vf_coef * total((values - r) ** 2)
                + entropy_sign * ent_coef * total(entropy))
    return actor_critic_loss


def make_update(truncation_is_terminal=False, clip=True, zero_grad=True, use_valid=True,
                bootstrap_last=True, detach_advantages=True):
    """A student's A2C update (about 30 lines); each flag plants one typical mistake."""

    def a2c_update(model, optimizer, rollout, config):
        steps, envs = rollout.rewards.shape
        obs = rollout.obs.reshape((steps + 1) * envs, -1)
        distribution, values = model(obs[: steps * envs])
        with torch.no_grad():
            last = model.value(obs[steps * envs:])
        if not bootstrap_last:
            last = torch.zeros_like(last)
        v = torch.cat([values if not detach_advantages else values.detach(), last])
        v = v.reshape(steps + 1, envs)
        terminal = rollout.terminated | (rollout.truncated if truncation_is_terminal else False)
        ended = rollout.terminated | rollout.truncated
        valid = rollout.valid if use_valid else torch.ones_like(rollout.valid)
        advantages = []
        running = torch.zeros(envs)
        for t in reversed(range(steps)):
            delta = rollout.rewards[t] + config.gamma * (~terminal[t]).float() * v[t + 1] - v[t]
            running = delta + config.gamma * config.gae_lambda * (~ended[t]).float() * running
            running = running * valid[t].float()
            advantages.insert(0, running)
        advantages = torch.stack(advantages)
        returns = (advantages + v[:-1]).detach().reshape(-1)
        mask = valid.reshape(-1)
        a = advantages.reshape(-1)[mask]
        if config.normalize_advantage and len(a) > 1:
            a = (a - a.mean()) / (a.std() + 1e-8)
        log_probs = distribution.log_prob(rollout.actions.reshape(steps * envs))[mask]
        loss = (-(log_probs * a).mean()
                + config.vf_coef * ((values[mask] - returns[mask]) ** 2).mean()
                - config.ent_coef * distribution.entropy()[mask].mean())
        if zero_grad:
            optimizer.zero_grad()
        loss.backward()
        if clip and config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
        optimizer.step()
        return {"loss": loss.item()}

    return a2c_update


# --- every exercise --------------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_references_pass_fixed_and_random_cases(name):
    assert_reference_passes(name)


def test_lesson_has_the_issue_s_exercises():
    assert {"td_errors", "generalized_advantages", "actor_critic_loss", "a2c_update"} <= set(NAMES)
    assert sum(name.startswith("q_") for name in NAMES) >= 3


@pytest.mark.parametrize("name, fn", [
    ("td_errors", make_td_errors()),
    ("generalized_advantages", make_gae()),
    ("actor_critic_loss", make_loss()),
    ("a2c_update", make_update()),
])
def test_independent_solutions_pass_with_full_marks(name, fn):
    assert_full_marks(name, fn)


@pytest.mark.parametrize("name", NAMES)
def test_blank_says_not_implemented(name):
    assert_blank_says_not_implemented(name)


# --- td_errors -------------------------------------------------------------------------------

def test_td_cases_hold_terminated_truncated_gamma_0_and_1_and_length_1():
    cases = get_exercise("td_errors").cases()
    assert any(any(any(row) for row in c.inputs["truncated"]) for c in cases)
    assert any(any(any(row) for row in c.inputs["terminated"]) for c in cases)
    assert {0.0, 1.0} <= {c.inputs["gamma"] for c in cases}
    assert any(len(c.inputs["rewards"]) == 1 for c in cases)
    assert any(len(c.inputs["rewards"][0]) > 1 for c in cases)


@pytest.mark.parametrize("fn, phrases", [
    (make_td_errors(no_bootstrap="ended"), ["dropped the bootstrap at the truncated step",
                                            "t=1, env=0"]),
    (make_td_errors(no_bootstrap="never"), ["bootstrapped at the terminated step"]),
    (make_td_errors(swap=True), ["swapped"]),
    (make_td_errors(subtract=False), ["that is the TD target"]),
    (make_td_errors(discount=False), ["did not discount"]),
])
def test_td_error_slips_are_diagnosed(fn, phrases):
    assert_diagnosed("td_errors", fn, *phrases)


def test_td_error_of_the_wrong_shape_is_told_so():
    text = assert_diagnosed("td_errors", lambda r, v, te, tr, g: (r - v[:-1]).reshape(-1),
                            "the shape should be")
    assert "hint" not in text


# --- generalized_advantages --------------------------------------------------------------------

@pytest.mark.parametrize("fn, phrases", [
    (make_gae(stop="terminated"), ["ran on past the truncation"]),
    (make_gae(stop="never"), ["never stops"]),
    (make_gae(bootstrap="ended"), ["dropped gamma V(s_(t+1))", "final observation"]),
    (make_gae(factor="gamma"), ["gamma alone"]),
    (make_gae(add_values=True), ["the value target G^lambda_t"]),
    (make_gae(forward=True), ["forwards"]),
])
def test_gae_slips_are_diagnosed(fn, phrases):
    assert_diagnosed("generalized_advantages", fn, *phrases)


def test_gae_cases_hold_both_ends_lambda_0_and_1_gamma_0_and_1_and_length_1():
    cases = get_exercise("generalized_advantages").cases()
    both = [c for c in cases if any(any(r) for r in c.inputs["terminated"])
            and any(any(r) for r in c.inputs["truncated"])]
    assert both and any(len(c.inputs["rewards"][0]) > 1 for c in both)
    assert {0.0, 1.0} <= {c.inputs["gae_lambda"] for c in cases}
    assert {0.0, 1.0} <= {c.inputs["gamma"] for c in cases}
    assert any(len(c.inputs["rewards"]) == 1 for c in cases)


# --- actor_critic_loss -------------------------------------------------------------------------

@pytest.mark.parametrize("fn, phrases", [
    (make_loss(detach_advantages=False), ["gradient flows into the advantages", "detach"]),
    (make_loss(detach_returns=False), ["gradient flows into the returns"]),
    (make_loss(entropy_sign=1.0), ["entropy term has the wrong sign"]),
    (make_loss(reduce="sum"), ["you summed over the 3 transitions"]),
    (make_loss(value_scale=0.5), ["halved the value loss"]),
])
def test_loss_slips_are_diagnosed(fn, phrases):
    assert_diagnosed("actor_critic_loss", fn, *phrases)


def test_a_loss_that_returns_a_tuple_is_told_so():
    def both(*args):
        return a2c.a2c_loss(*args)

    assert_diagnosed("actor_critic_loss", both, "return only the loss tensor")


# --- a2c_update --------------------------------------------------------------------------------

def test_update_cases_hold_truncations_and_terminations():
    exercise = get_exercise("a2c_update")
    counts = [exercise.call(exercise.reference, c.inputs)["updates"] for c in exercise.cases()]
    assert any(any(u["truncated"] > 0 for u in case) for case in counts)
    assert any(any(u["ended"] > u["truncated"] for u in case) for case in counts)


@pytest.mark.parametrize("fn, phrases", [
    (make_update(truncation_is_terminal=True), ["truncated steps were treated as terminal"]),
    (make_update(clip=False), ["the gradient was not clipped"]),
    (make_update(zero_grad=False), ["call optimizer.zero_grad()"]),
    (make_update(use_valid=False), ["reset-only rows"]),
    (make_update(bootstrap_last=False), ["last step was not bootstrapped"]),
])
def test_update_slips_are_diagnosed(fn, phrases):
    assert_diagnosed("a2c_update", fn, *phrases)


def test_an_update_that_steps_twice_or_returns_nothing_is_told_so():
    def twice(model, optimizer, rollout, config):
        make_update()(model, optimizer, rollout, config)
        optimizer.step()
        return {}

    def nothing(model, optimizer, rollout, config):
        make_update()(model, optimizer, rollout, config)

    assert_diagnosed("a2c_update", twice, "called 2 times")
    assert_diagnosed("a2c_update", nothing, "should return a dict")


def test_a_student_update_drives_the_real_trainer():
    settings = {**a2c.DEFAULTS["CartPole-v1"], "total_steps": 2_000, "seed": 3,
                "eval_interval": 0}
    ours = a2c.train(a2c.A2CConfig(**settings), update_fn=make_update(), progress=False)
    reference = a2c.train(a2c.A2CConfig(**settings), progress=False)
    assert ours.log.returns == pytest.approx(reference.log.returns)
    for mine, theirs in zip(ours.model.parameters(), reference.model.parameters(), strict=True):
        assert torch.allclose(mine, theirs, atol=1e-5)


# --- questions ---------------------------------------------------------------------------------

QUESTION_MISTAKES = {
    "q_wrong_critic_bias": ["a", "b", "d"],
    "q_gae_value": [1.805, 0.95, 1.9, 1.425, 1.8775],
    "q_truncated_bootstrap": ["a", "c", "d"],
    "q_lambda_trade_off": ["b", "c", "d"],
}


@pytest.mark.parametrize("name", sorted(QUESTION_MISTAKES))
def test_every_typical_wrong_answer_gets_its_own_explanation(name):
    assert_each_wrong_answer_explained(name, QUESTION_MISTAKES[name])


def test_the_gae_question_has_the_number_the_recursion_gives():
    from rlcourse.advantages import generalized_advantages

    no = torch.zeros(2, 1, dtype=torch.bool)
    value = generalized_advantages(torch.ones(2, 1), torch.full((3, 1), 0.5), no, no, 0.9, 0.5)
    assert value[0, 0].item() == pytest.approx(1.3775)
    assert report("q_gae_value", lambda: 1.3775).startswith("✓")
