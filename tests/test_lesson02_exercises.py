"""Lesson 02's exercises: the references and independent solutions pass, and for every exercise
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
                   value_target="returns", reset_seed=True):
    """A student's REINFORCE iteration; each flag plants one typical mistake."""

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
            masks.append(torch.as_tensor(running.copy()))
            running &= ~terminated if ignore_truncation else ~(terminated | truncated)
        mask, rewards = torch.stack(masks), torch.stack(rewards)
        returns = torch.stack([student_discounted_returns(rewards[:, n], config.gamma)
                               for n in range(envs.num_envs)], dim=1)
        steps = torch.arange(len(mask), dtype=torch.float32).unsqueeze(1).expand_as(rewards)
        obs_batch, action_batch = torch.stack(observations)[mask], torch.stack(actions)[mask]
        returns, steps = returns[mask], steps[mask]
        weights = returns * config.gamma ** steps if config.discount_weighting else returns
        if value is not None and subtract_baseline:
            with torch.no_grad():
                weights = weights - value(obs_batch)
        if config.normalize_advantages and standardise and len(weights) > 1:
            weights = (weights - weights.mean()) / (weights.std() + 1e-8)
        log_probs = policy.distribution(obs_batch).log_prob(action_batch)
        if mean_over_steps:
            loss = -(log_probs * weights).mean()
        else:
            loss = sign * student_loss(log_probs, weights, envs.num_envs)
        if zero_grad:
            policy_optimizer.zero_grad()
        loss.backward()
        if config.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
        policy_optimizer.step()
        if value is not None:
            target = returns if value_target == "returns" else weights
            value_loss = ((value(obs_batch) - target) ** 2).mean()
            value_optimizer.zero_grad()
            value_loss.backward()
            value_optimizer.step()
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
