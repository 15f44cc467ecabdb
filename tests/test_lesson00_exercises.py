"""Lesson 00's exercises: the reference and an independent solution pass, and typical wrong
implementations and answers fail the visible check with their own diagnosis and lose points
with the grader's own judging code."""

import pytest
from exercise_checking import (
    assert_diagnosed,
    assert_each_wrong_answer_explained,
    grader_score,
    report,
)

from rlcourse.exercises import exercises_for_lesson, get_exercise, run_check
from rlcourse.exercises.check import PASSED

NAMES = [e.name for e in exercises_for_lesson("00_rl_loop")]


def make_player(stop_at_truncation=True, seed_per_episode=True, count_last_reward=True,
                ending_from="terminated"):
    """A student's play_episodes; each flag plants one typical mistake."""

    def play_episodes(env, policy, episodes, seed):
        returns, endings = [], []
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i if seed_per_episode else seed)
            total = 0.0
            while True:
                obs, reward, terminated, truncated, _ = env.step(policy(obs))
                done = terminated or truncated if stop_at_truncation else terminated
                if done and not count_last_reward:
                    break
                total += reward
                if done:
                    break
            returns.append(total)
            ended_by_task = terminated if ending_from == "terminated" else (terminated or truncated)
            endings.append("terminated" if ended_by_task else "truncated")
        return returns, endings

    return play_episodes


def test_lesson_has_an_exercise_and_three_questions():
    assert "play_episodes" in NAMES
    assert sum(name.startswith("q_") for name in NAMES) >= 3


@pytest.mark.parametrize("name", NAMES)
def test_references_pass(name):
    exercise = get_exercise(name)
    assert all(r.status == PASSED for r in run_check(exercise, exercise.reference))


def test_an_independent_solution_gets_full_marks():
    assert report("play_episodes", make_player()).startswith("✓")
    assert grader_score("play_episodes", make_player(), seed=2) == 1.0


def test_cases_hold_both_endings():
    exercise = get_exercise("play_episodes")
    endings = [e for case in exercise.cases()
               for e in exercise.call(exercise.reference, case.inputs)["endings"]]
    assert "terminated" in endings and "truncated" in endings


def test_stepping_past_the_time_limit_is_diagnosed():
    assert_diagnosed("play_episodes", make_player(stop_at_truncation=False),
                     "a time limit of 30", "truncated by the time limit at step 30",
                     "terminated OR truncated", hint=False)


def test_calling_truncation_termination_is_diagnosed():
    assert_diagnosed("play_episodes", make_player(ending_from="either"),
                     "cut by the time limit of 30 steps", "only the clock ran out")


def test_seeding_and_counting_slips_are_diagnosed():
    assert_diagnosed("play_episodes", make_player(seed_per_episode=False),
                     "every episode got the same return")
    assert_diagnosed("play_episodes", make_player(count_last_reward=False),
                     "count the reward of the last step too")


QUESTION_MISTAKES = {
    "q_truncated_target": ["a", "c", "d"],
    "q_stochastic_policy": ["a", "c", "d"],
    "q_discounted_return": [1.0, 0.5, 0.125],
    "q_return_bound": [99.0, 500.0, 1.0],
}


@pytest.mark.parametrize("name", sorted(QUESTION_MISTAKES))
def test_every_typical_wrong_answer_gets_its_own_explanation(name):
    assert_each_wrong_answer_explained(name, QUESTION_MISTAKES[name])
