"""Lesson 00's exercises: the reference and an independent solution pass, and typical wrong
implementations and answers fail the visible check with their own diagnosis and lose points
with the grader's own judging code."""

import numpy as np
import pytest
from exercise_checking import (
    assert_diagnosed,
    assert_each_wrong_answer_explained,
    assert_full_marks,
    assert_reference_passes,
)

from rlcourse.exercises import exercises_for_lesson, get_exercise, run_check
from rlcourse.exercises.check import PASSED

NAMES = [e.name for e in exercises_for_lesson("00_rl_loop")]


def make_player(stop_at_truncation=True, seed_per_episode=True, count_last_reward=True,
                ending_from="terminated", returns_from="rewards", reset_seed="seed + i",
                observe="latest", extra_reset=False):
    """A student's play_episodes; each flag plants one typical mistake."""

    def play_episodes(env, policy, episodes, seed):
        returns, endings = [], []
        if extra_reset:
            env.reset(seed=seed)  # a reset before the loop, never stepped: harmless
        for i in range(episodes):
            if not seed_per_episode:
                obs, _ = env.reset(seed=seed)
            elif reset_seed == "none":
                obs, _ = env.reset()
            elif reset_seed == "seed + i + 1":
                obs, _ = env.reset(seed=seed + i + 1)
            else:
                obs, _ = env.reset(seed=seed + i)
            first_obs = obs
            total, steps, discount = 0.0, 0, 1.0
            while True:
                action = policy(obs if observe == "latest" else first_obs)
                obs, reward, terminated, truncated, _ = env.step(action)
                done = terminated or truncated if stop_at_truncation else terminated
                if done and not count_last_reward:
                    break
                steps += 1
                total += discount * reward
                if returns_from == "discounted":
                    discount *= 0.99
                if done:
                    break
            returns.append(steps if returns_from == "steps" else total)
            if ending_from == "either":
                ended_by_task = terminated or truncated
            elif ending_from == "not truncated":
                ended_by_task = not truncated
            else:
                ended_by_task = terminated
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
    assert_reference_passes(name, seeds=(0, 1))


@pytest.mark.parametrize("fn", [make_player(), make_player(extra_reset=True)],
                         ids=["independent", "an extra reset before the loop"])
def test_independent_solutions_get_full_marks(fn):
    assert_full_marks("play_episodes", fn)


def test_cases_hold_both_endings_both_flags_and_rewards_other_than_1():
    exercise = get_exercise("play_episodes")
    outputs = [exercise.call(exercise.reference, case.inputs) for case in exercise.cases()]
    endings = [e for out in outputs for e in out["endings"]]
    assert "terminated" in endings and "truncated" in endings
    trace = [t for out in outputs for t in out["trace"]]
    assert any(t["terminated"] and t["truncated"] for t in trace)
    assert any(r != t["steps"] for out in outputs
               for r, t in zip(out["returns"], out["trace"], strict=True))


def test_every_case_has_a_group():
    exercise = get_exercise("play_episodes")
    cases = exercise.cases() + exercise.random_cases(np.random.default_rng(0))
    assert all(case.group for case in cases)
    assert {"terminated and truncated together", "rewards other than 1",
            "random cases"} <= {case.group for case in cases}


def test_stepping_past_the_time_limit_is_diagnosed():
    assert_diagnosed("play_episodes", make_player(stop_at_truncation=False),
                     "a time limit of 30", "truncated by the time limit at step 30",
                     "terminated OR truncated", hint=False)


PLAYER_MISTAKES = {
    "truncation called termination": (dict(ending_from="either"),
                                      ["cut by the time limit of 30 steps",
                                       "only the clock ran out"]),
    "truncated wins when both flags are set": (dict(ending_from="not truncated"),
                                               ["terminated and truncated both True",
                                                "terminated takes precedence"]),
    "the same seed for every episode": (dict(seed_per_episode=False),
                                        ["not from the same seed"]),
    "episodes not seeded": (dict(reset_seed="none"), ["without a seed",
                                                      "reset with the seed seed + i"]),
    "seeds off by one": (dict(reset_seed="seed + i + 1"),
                         ["env.reset(seed=1): start episode i from env.reset(seed=seed + i)"]),
    "the last reward left out": (dict(count_last_reward=False),
                                 ["count the reward of the last step too"]),
    "the length instead of the return": (dict(returns_from="steps"),
                                         ["that is the number of steps",
                                          "which here are not all 1"]),
    "a discounted return": (dict(returns_from="discounted"),
                            ["discounted with gamma = 0.99", "undiscounted return"]),
    "the policy called on the first observation": (dict(observe="first"),
                                                   ["called on an older observation"]),
}


@pytest.mark.parametrize("mistake", PLAYER_MISTAKES)
def test_play_episodes_mistakes_are_diagnosed(mistake):
    flags, phrases = PLAYER_MISTAKES[mistake]
    text = assert_diagnosed("play_episodes", make_player(**flags), *phrases)
    others = [p for m, (_, ps) in PLAYER_MISTAKES.items() if m != mistake for p in ps]
    assert not any(p in text for p in others if p not in phrases), text


QUESTION_MISTAKES = {
    "q_truncated_target": ["a", "c", "d"],
    "q_stochastic_policy": ["a", "c", "d"],
    "q_discounted_return": [1.0, 0.5, 0.125],
    "q_return_bound": [99.0, 500.0, 1.0],
}


@pytest.mark.parametrize("name", sorted(QUESTION_MISTAKES))
def test_every_typical_wrong_answer_gets_its_own_explanation(name):
    assert_each_wrong_answer_explained(name, QUESTION_MISTAKES[name])
