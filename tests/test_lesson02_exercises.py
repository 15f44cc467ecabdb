"""Lesson 02's exercises: the references and independent solutions pass, and for every exercise
at least five typical wrong implementations fail the visible check with their own diagnosis
and lose points with the grader's own judging code."""

import textwrap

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
    grader_score,
    report,
)

from rlcourse.algos.reinforce import DEFAULTS, ReinforceConfig, train
from rlcourse.exercises import check, exercises_for_lesson, get_exercise, run_check
from rlcourse.exercises.check import ERROR, FAILED, PASSED

LESSON = "02_reinforce"
NAMES = [e.name for e in exercises_for_lesson(LESSON)]


# --- independent solutions, as a student would write them ------------------------------------

def student_discounted_returns(rewards, gamma):
    returns = torch.zeros_like(rewards)
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns


def student_stream_returns(rewards, terminated, truncated, gamma):
    returns = torch.zeros_like(rewards)
    running = 0.0
    for t in reversed(range(len(rewards))):
        if terminated[t] or truncated[t]:
            running = 0.0
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns


def student_loss(log_probs, advantages, num_episodes):
    return -(log_probs * advantages.detach()).sum() / num_episodes


def make_iteration(ignore_truncation=False, sign=1.0, mean_over_steps=False, zero_grad=True,
                   mask_rewards=True, subtract_baseline=True, standardise=True,
                   value_target="returns", reset_seed=True, value_zero_grad=True,
                   mask_after_update=False, std_correction=1, log_discounted=False,
                   returns_fn=None, loss_fn=None):
    """A student's REINFORCE iteration; each flag plants one typical mistake (or, for
    ``std_correction=0``, standardises with the population std, which is right too).
    ``returns_fn`` and ``loss_fn`` are the building blocks it calls (the student's own)."""

    def reinforce_iteration(envs, policy, policy_optimizer, value, value_optimizer, config,
                            seed):
        obs, _ = envs.reset(seed=seed) if reset_seed else envs.reset()
        running = np.ones(envs.num_envs, dtype=bool)
        observations, actions, rewards, masks = [], [], [], []
        while running.any():
            obs_tensor = torch.as_tensor(obs, dtype=torch.float32)
            with torch.no_grad():
                action = policy.act(obs_tensor)
            obs, reward, terminated, truncated, _ = envs.step(action.numpy())
            observations.append(obs_tensor)
            actions.append(action)
            kept = np.where(running, reward, 0.0) if mask_rewards else reward
            rewards.append(torch.as_tensor(kept, dtype=torch.float32))
            if not mask_after_update:
                masks.append(torch.as_tensor(running.copy()))
            running &= ~terminated if ignore_truncation else ~(terminated | truncated)
            if mask_after_update:  # the mask of the next step: each episode's last is lost
                masks.append(torch.as_tensor(running.copy()))
        mask, rewards = torch.stack(masks), torch.stack(rewards)
        discount = returns_fn or student_discounted_returns
        returns = torch.stack([discount(rewards[:, n], config.gamma)
                               for n in range(envs.num_envs)], dim=1)
        first_returns = returns[0]
        steps = torch.arange(len(mask), dtype=torch.float32).unsqueeze(1).expand_as(rewards)
        obs_batch, action_batch = torch.stack(observations)[mask], torch.stack(actions)[mask]
        returns, steps = returns[mask], steps[mask]
        weights = returns * config.gamma ** steps if config.discount_weighting else returns
        if value is not None and subtract_baseline:
            with torch.no_grad():
                weights = weights - value(obs_batch)
        if config.normalize_advantages and standardise and len(weights) > 1:
            weights = ((weights - weights.mean())
                       / (weights.std(correction=std_correction) + 1e-8))
        log_probs = policy.distribution(obs_batch).log_prob(action_batch)
        if mean_over_steps:
            loss = -(log_probs * weights).mean()
        else:
            loss = sign * (loss_fn or student_loss)(log_probs, weights, envs.num_envs)
        if zero_grad:
            policy_optimizer.zero_grad()
        loss.backward()
        if config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
        policy_optimizer.step()
        if value is not None:
            target = returns if value_target == "returns" else weights
            value_loss = ((value(obs_batch) - target) ** 2).mean()
            if value_zero_grad:
                value_optimizer.zero_grad()
            value_loss.backward()
            value_optimizer.step()
        if log_discounted:  # G_0 logged as the episode's return
            return first_returns, mask.sum(0)
        return (rewards * mask).sum(0), mask.sum(0)

    return reinforce_iteration


@pytest.mark.parametrize("name", NAMES)
def test_references_pass_fixed_and_random_cases(name):
    assert_reference_passes(name)


def test_lesson_has_the_issue_s_exercises():
    assert {"discounted_returns", "reinforce_loss", "stream_returns",
            "reinforce_iteration"} <= set(NAMES)
    assert sum(name.startswith("q_") for name in NAMES) >= 3


@pytest.mark.parametrize("name, fn", [
    ("discounted_returns", student_discounted_returns),
    ("stream_returns", student_stream_returns),
    ("reinforce_loss", student_loss),
    ("reinforce_iteration", make_iteration()),
])
def test_independent_solutions_pass_with_full_marks(name, fn):
    assert_full_marks(name, fn)


@pytest.mark.parametrize("name", NAMES)
def test_blank_says_not_implemented(name):
    assert_blank_says_not_implemented(name)


# --- discounted_returns ----------------------------------------------------------------------

def test_undiscounted_sum_is_diagnosed(capsys):
    def no_discount(rewards, gamma):
        return torch.flip(torch.cumsum(torch.flip(rewards, [0]), 0), [0])

    assert not check("discounted_returns", no_discount)
    out = capsys.readouterr().out
    assert "G_0 should be 2.71, you returned 3: you did not discount" in out
    assert grader_score("discounted_returns", no_discount) < 1.0


def test_absolute_powers_of_gamma_are_diagnosed():
    def absolute(rewards, gamma):
        powers = gamma ** torch.arange(len(rewards), dtype=rewards.dtype)
        return torch.flip(torch.cumsum(torch.flip(powers * rewards, [0]), 0), [0])

    assert_diagnosed("discounted_returns", absolute, "G_1 should be 1.9", "gamma^k",
                     "gamma^(k-t)")


def test_forward_recursion_is_diagnosed():
    def forward(rewards, gamma):
        returns, running = torch.zeros_like(rewards), 0.0
        for t in range(len(rewards)):
            running = rewards[t] + gamma * running
            returns[t] = running
        return returns

    assert_diagnosed("discounted_returns", forward, "G_0 should be 2.71, you returned 1",
                     "forwards")


def test_leaving_out_the_present_reward_is_diagnosed():
    def later_only(rewards, gamma):
        returns = student_discounted_returns(rewards, gamma)
        return returns - rewards

    assert_diagnosed("discounted_returns", later_only, "you left out r_t itself")


def test_more_discounted_returns_slips_get_their_own_diagnosis():
    def no_discount(rewards, gamma):
        return torch.flip(torch.cumsum(torch.flip(rewards, [0]), 0), [0])

    assert_diagnosed("discounted_returns", no_discount, "you did not discount")

    def every_step_g0(rewards, gamma):
        return torch.full_like(rewards, float(student_discounted_returns(rewards, gamma)[0]))

    assert_diagnosed("discounted_returns", every_step_g0, "every step got G_0")

    def stored_before_adding(rewards, gamma):  # returns[t] written before r_t is added
        returns, running = torch.zeros_like(rewards), 0.0
        for t in reversed(range(len(rewards))):
            returns[t] = running
            running = rewards[t] + gamma * running
        return returns

    assert_diagnosed("discounted_returns", stored_before_adding,
                     "you left out r_t and shifted the discount")


def test_dtype_and_type_errors_get_no_unrelated_hint():
    text = assert_diagnosed("discounted_returns",
                            lambda rewards, gamma: student_discounted_returns(
                                rewards.double(), gamma),
                            "the dtype should be float32, you returned float64", hint=False)
    assert "discount" not in text.split("\n", 2)[-1]
    assert_diagnosed("discounted_returns",
                     lambda rewards, gamma: student_discounted_returns(rewards, gamma).tolist(),
                     "should be a torch.Tensor", hint=False)
    results = run_check(get_exercise("discounted_returns"), lambda r, g: r.unsqueeze(1))
    assert results[0].status == FAILED and "shape should be (3,)" in results[0].message
    results = run_check(get_exercise("discounted_returns"), lambda r, g: r[10])
    assert results[0].status == ERROR and "IndexError" in results[0].message


def test_a_value_mistake_without_a_known_cause_gets_the_hint():
    text = report("discounted_returns", lambda r, g: student_discounted_returns(r, g) * 2)
    assert "hint:" in text and "discount the future" in text


# --- stream_returns (find the bug) -----------------------------------------------------------

def stream_variant(reset_on):
    def stream(rewards, terminated, truncated, gamma):
        ends = reset_on(terminated, truncated)
        returns, running = torch.zeros_like(rewards), 0.0
        for t in reversed(range(len(rewards))):
            running = rewards[t] + gamma * running * (1.0 - ends[t].float())
            returns[t] = running
        return returns
    return stream


def test_the_planted_bug_resetting_only_at_termination_is_diagnosed():
    buggy = stream_variant(lambda terminated, truncated: terminated)
    assert_diagnosed("stream_returns", buggy, "ran on past the time limit at step 4",
                     "truncated as well as terminated")


def test_other_stream_slips_get_their_own_diagnosis():
    never = stream_variant(lambda terminated, truncated: torch.zeros_like(terminated))
    assert_diagnosed("stream_returns", never, "the returns never restart")
    only_truncated = stream_variant(lambda terminated, truncated: truncated)
    assert_diagnosed("stream_returns", only_truncated, "restarted at truncations only")

    def one_step_late(rewards, terminated, truncated, gamma):
        ends = terminated | truncated
        returns, running = torch.zeros_like(rewards), 0.0
        for t in reversed(range(len(rewards))):
            if t + 1 < len(rewards) and ends[t + 1]:
                running = 0.0
            running = rewards[t] + gamma * running
            returns[t] = running
        return returns

    assert_diagnosed("stream_returns", one_step_late, "one step late")

    def undiscounted(rewards, terminated, truncated, gamma):
        return student_stream_returns(rewards, terminated, truncated, 1.0)

    assert_diagnosed("stream_returns", undiscounted, "restart in the right places",
                     "you did not discount")

    def forwards(rewards, terminated, truncated, gamma):
        returns, running = torch.zeros_like(rewards), 0.0
        for t in range(len(rewards)):
            if t > 0 and (terminated[t - 1] or truncated[t - 1]):
                running = 0.0
            running = rewards[t] + gamma * running
            returns[t] = running
        return returns

    assert_diagnosed("stream_returns", forwards, "forwards in time")


def test_stream_cases_include_truncated_steps():
    exercise = get_exercise("stream_returns")
    cases = exercise.cases() + exercise.random_cases(np.random.default_rng(3))
    assert all(any(c.inputs["truncated"]) for c in cases[1:])


# --- reinforce_loss --------------------------------------------------------------------------

def test_reinforce_loss_mistakes():
    assert_diagnosed("reinforce_loss", lambda lp, adv, n: (lp * adv.detach()).sum() / n,
                     "the sign is flipped")
    assert_diagnosed("reinforce_loss", lambda lp, adv, n: -(lp * adv).sum() / n,
                     "use advantages.detach()")
    averaged = lambda lp, adv, n: -(lp * adv.detach()).mean()  # noqa: E731
    assert run_check(get_exercise("reinforce_loss"), averaged)[0].status == PASSED
    assert_diagnosed("reinforce_loss", averaged, "you averaged over the 3 steps")
    assert_diagnosed("reinforce_loss", lambda lp, adv, n: -(lp * adv.detach()).sum(),
                     "did not divide by the number of episodes")
    assert_diagnosed("reinforce_loss", lambda lp, adv, n: -(lp.exp() * adv.detach()).sum() / n,
                     "weighted the probabilities")


def test_reinforce_loss_hint_is_printed_once():
    text = assert_diagnosed("reinforce_loss",
                            lambda lp, adv, n: -3 * (lp * adv.detach()).sum() / n,
                            "the loss should be 1.386", "-(2 * log 0.5)", hint=True)
    assert text.count("-(2 * log 0.5)") == 1
    # A result of the wrong kind gets its own message and no hint about the formula.
    assert_diagnosed("reinforce_loss", lambda lp, adv, n: -(lp * adv.detach()) / n,
                     "should be a scalar", hint=False)


# --- reinforce_iteration ---------------------------------------------------------------------

def test_iteration_cases_hold_truncated_episodes():
    exercise = get_exercise("reinforce_iteration")
    case = exercise.cases()[1]
    lengths = exercise.call(exercise.reference, case.inputs)["iterations"][0]["episode_lengths"]
    assert case.inputs["time_limit"] in lengths  # truncated by the time limit
    assert min(lengths) < case.inputs["time_limit"]  # and some terminated


def test_ignoring_truncation_is_diagnosed():
    assert_diagnosed("reinforce_iteration", make_iteration(ignore_truncation=True),
                     "a time limit of 15 steps", "ran past the time limit of 15 steps",
                     "terminated OR truncated")


def test_sign_scale_and_accumulation_slips_are_diagnosed():
    assert_diagnosed("reinforce_iteration", make_iteration(sign=-1.0), "opposite sign")
    assert_diagnosed("reinforce_iteration", make_iteration(mean_over_steps=True),
                     "N/M =", "not the number of steps M")
    assert_diagnosed("reinforce_iteration", make_iteration(zero_grad=False),
                     "iteration 2", "policy_optimizer.zero_grad()")


def test_collection_slips_are_diagnosed():
    assert_diagnosed("reinforce_iteration", make_iteration(reset_seed=False),
                     "reset with envs.reset(seed=seed)")
    # Rewards after an episode's end leak into its G_t (the episode returns are still right).
    assert_diagnosed("reinforce_iteration", make_iteration(mask_rewards=False),
                     "the returns run on past the end of each episode")


def test_weighting_slips_are_diagnosed():
    assert_diagnosed("reinforce_iteration", make_iteration(subtract_baseline=False),
                     "a learned baseline", "baseline V_w(s_t) was not subtracted")
    assert_diagnosed("reinforce_iteration", make_iteration(standardise=False),
                     "advantages were not standardised")
    assert_diagnosed("reinforce_iteration", make_iteration(value_target="weights"),
                     "the baseline's gradient differs")


def test_a_value_optimiser_without_zero_grad_gets_its_own_diagnosis():
    text = assert_diagnosed("reinforce_iteration", make_iteration(value_zero_grad=False),
                            "a learned baseline", "iteration 2",
                            "gradients accumulate across iterations",
                            "value_optimizer.zero_grad()")
    assert "loss is the mean" not in text


def test_a_mask_off_by_one_is_diagnosed_as_such():
    text = assert_diagnosed("reinforce_iteration", make_iteration(mask_after_update=True),
                            "one step short", "mask is off by one")
    assert "reset with" not in text


def test_population_or_sample_std_both_get_full_marks():
    assert_full_marks("reinforce_iteration", make_iteration(std_correction=0))


def test_logging_the_discounted_return_is_a_logged_mistake():
    assert_logged_mistake("reinforce_iteration", make_iteration(log_discounted=True),
                          "the steps and parameters are right", "undiscounted return")


def test_a_building_block_mistake_is_charged_on_the_building_block_only():
    """The grader runs the iteration with the reference ``discounted_returns`` and
    ``reinforce_loss`` bound to their names; the visible check runs the student's own."""
    namespace = {"torch": torch, "make_iteration": make_iteration}
    exec(textwrap.dedent("""
        def discounted_returns(rewards, gamma):  # the student's undiscounted building block
            return torch.flip(torch.cumsum(torch.flip(rewards, [0]), 0), [0])

        def reinforce_loss(log_probs, advantages, num_episodes):  # and a sign slip
            return (log_probs * advantages.detach()).sum() / num_episodes

        def reinforce_iteration(*args):
            return make_iteration(
                returns_fn=lambda r, g: discounted_returns(r, g),
                loss_fn=lambda lp, adv, n: reinforce_loss(lp, adv, n))(*args)
    """), namespace)
    assert report("reinforce_iteration", namespace["reinforce_iteration"]).startswith("✗")
    assert grader_score("reinforce_iteration", namespace["reinforce_iteration"]) == 1.0
    assert grader_score("discounted_returns", namespace["discounted_returns"]) <= 0.25
    assert grader_score("reinforce_loss", namespace["reinforce_loss"]) <= 0.25


def test_cases_are_grouped_by_what_they_test():
    for name in ("discounted_returns", "stream_returns", "reinforce_loss",
                 "reinforce_iteration"):
        exercise = get_exercise(name)
        fixed = exercise.cases()
        randoms = exercise.random_cases(np.random.default_rng(0))
        assert all(c.group for c in fixed), name
        assert {c.group for c in randoms} == {"random cases"}, name
    assert get_exercise("reinforce_iteration").logged_share == pytest.approx(1 / 3)
    assert set(get_exercise("reinforce_iteration").graded_with) >= {"discounted_returns",
                                                                    "reinforce_loss"}


def test_an_iteration_that_returns_the_wrong_kind_is_told_so():
    def returns_nothing(*args):
        make_iteration()(*args)

    assert_diagnosed("reinforce_iteration", returns_nothing,
                     "should return (episode_returns, episode_lengths)", hint=False)


def test_a_student_iteration_drives_the_real_trainer():
    settings = {**DEFAULTS["CartPole-v1"], "total_steps": 3_000, "seed": 3}
    ours = train(ReinforceConfig(**settings), iteration_fn=make_iteration(), progress=False)
    reference = train(ReinforceConfig(**settings), progress=False)
    assert ours.log.lengths[:16] == reference.log.lengths[:16]
    assert sum(ours.log.lengths) == ours.log.steps[-1]


# --- questions -------------------------------------------------------------------------------

QUESTION_MISTAKES = {
    "q_dynamics_drop_out": ["a", "c", "d"],
    "q_biased_baseline": ["a", "b", "d"],
    "q_surrogate_loss": ["a", "c", "d"],
    "q_discounted_gradient": ["a", "c", "d"],
    "q_corridor_value": [12.0, -4.0, -11.657, -3.0],
}


@pytest.mark.parametrize("name", sorted(QUESTION_MISTAKES))
def test_every_typical_wrong_answer_gets_its_own_explanation(name):
    assert_each_wrong_answer_explained(name, QUESTION_MISTAKES[name])


def test_questions_reject_answers_of_the_wrong_kind():
    assert "one of the letters" in report("q_dynamics_drop_out", lambda: 2)
    assert "should return a number" in report("q_corridor_value", lambda: "-12")


@pytest.mark.learning
def test_a_student_iteration_solves_cartpole():
    """The solution notebook's claim: the course's settings with a student's iteration reach a
    greedy mean of 475 or more over 100 test episodes, in full mode."""
    import gymnasium as gym

    from rlcourse.evaluation import evaluate, policy_act_fn

    config = ReinforceConfig(**{**DEFAULTS["CartPole-v1"], "seed": 0})
    result = train(config, iteration_fn=make_iteration(), progress=False)
    env = gym.make("CartPole-v1")
    act = policy_act_fn(result.policy, env.observation_space, env.action_space)
    assert evaluate(act, "CartPole-v1", episodes=100, seed=10_000).mean >= 475
