"""Exercises of lesson 04 (n-step TD): the n-step return."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcourse.exercises.spec import Case, Exercise, compare_tensors, tensor_to_plain
from rlcourse.td import n_step_return

LESSON = "04_n_step_td"


# --- n_step_return(rewards, next_value, gamma, terminated) -> G ----------------------------------

def _call_n_step_return(fn: Callable[..., Any], inputs: dict) -> dict:
    rewards = torch.tensor(inputs["rewards"], dtype=torch.float32)
    next_value = torch.tensor(inputs["next_value"], dtype=torch.float32)
    terminated = torch.tensor(inputs["terminated"], dtype=torch.bool)
    return tensor_to_plain(fn(rewards, next_value, inputs["gamma"], terminated),
                           "n_step_return(rewards, next_value, gamma, terminated)")


def _typical_mistakes(inputs: dict) -> list[tuple[np.ndarray, str]]:
    """What a few common slips would return for these inputs, each with its explanation."""
    rewards = np.asarray(inputs["rewards"], dtype=float)
    next_value = np.asarray(inputs["next_value"], dtype=float)
    terminated = np.asarray(inputs["terminated"], dtype=bool)
    gamma, window = float(inputs["gamma"]), rewards.shape[-1]
    powers = np.arange(window)

    def total(first_power: int, bootstrap_power: float, bootstrap_where: np.ndarray) -> np.ndarray:
        summed = (rewards * gamma ** (powers + first_power)).sum(-1)
        return summed + np.where(bootstrap_where, gamma**bootstrap_power * next_value, 0.0)

    alive = ~terminated
    return [
        (total(0, window, np.ones_like(terminated)),
         "you bootstrapped although the episode terminated inside the window: a terminal "
         "state is worth 0, so drop gamma^n * next_value where terminated"),
        (total(0, window, np.zeros_like(terminated)),
         "you did not bootstrap although the episode did not terminate: add "
         "gamma^n * next_value (a truncated window still bootstraps)"),
        (total(0, window - 1, alive),
         "the bootstrap term is discounted by gamma^(n-1): after n rewards it is gamma^n"),
        (total(0, 1, alive),
         "the bootstrap term is discounted by gamma only: after n rewards it is gamma^n"),
        (total(1, window, alive),
         "the first reward is discounted: R_{t+1} counts fully, R_{t+k+1} gets gamma^k"),
        (total(0, window + 1, alive),
         "the bootstrap term is discounted by gamma^(n+1): after n rewards it is gamma^n"),
        (rewards.sum(-1) + np.where(alive, gamma**window * next_value, 0.0),
         "the rewards are not discounted: R_{t+k+1} gets gamma^k"),
    ]


def _compare_n_step_return(case: Case, expected: dict, got: dict) -> str | None:
    def label(i: int) -> str:
        return "G" if not expected["shape"] else f"G of window {i}"

    message = compare_tensors(expected, got, label=label)
    if message is None or got["shape"] != expected["shape"]:
        return message
    want = np.asarray(expected["values"], dtype=float)
    have = np.asarray(got["values"], dtype=float)
    for wrong, explanation in _typical_mistakes(case.inputs):
        # Only a diagnosis when the slip changes the answer here and explains it completely.
        if not np.allclose(wrong, want, atol=1e-4) and np.allclose(wrong, have, atol=1e-4):
            return f"{message} ({explanation})"
    return message


def _case(name: str, rewards: list, next_value: Any, gamma: float, terminated: Any,
          hint: str) -> Case:
    return Case(name, {"rewards": rewards, "next_value": next_value, "gamma": gamma,
                       "terminated": terminated}, hint)


def _n_step_return_cases() -> list[Case]:
    return [
        _case("n = 1 is the TD(0) target", [0.5], 2.0, 0.9, False,
              "one reward and the discounted next value: R_{t+1} + gamma V(S_{t+1})"),
        _case("three rewards, then bootstrap", [1.0, 0.0, 2.0], 4.0, 0.5, False,
              "1 + 0.5 * 0 + 0.25 * 2 + 0.125 * 4: the bootstrap gets gamma^n with n = 3"),
        _case("termination inside the window", [1.0, 1.0], 10.0, 0.9, True,
              "the episode ended: the next state is terminal and worth 0, so G = 1 + 0.9"),
        _case("truncation still bootstraps", [1.0, 1.0], 10.0, 0.9, False,
              "a time limit is not a terminal state: G = 1 + 0.9 + 0.81 * 10"),
        _case("n >= T is the Monte-Carlo return", [0.0, 0.0, 0.0, 1.0], 0.7, 0.9, True,
              "the window holds the whole rest of the episode: G = 0.9^3 * 1, no bootstrap"),
        _case("gamma = 0", [3.0, 5.0], 7.0, 0.0, False,
              "with gamma = 0 only the first reward counts (gamma^0 = 1)"),
        _case("gamma = 1", [1.0, 2.0, 3.0], 4.0, 1.0, False,
              "with gamma = 1 the return is the plain sum of the rewards plus the next value"),
        _case("a batch of two windows", [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], [0.5, 0.3], 1.0,
              [False, True],
              "one return per row: sum along the last axis, terminated is one flag per row"),
    ]


def _n_step_return_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        window, batch = int(rng.integers(1, 9)), int(rng.integers(1, 6))
        cases.append(_case(
            f"random batch of {batch} windows of {window} rewards",
            np.round(rng.normal(size=(batch, window)), 3).tolist(),
            np.round(rng.normal(scale=2.0, size=batch), 3).tolist(),
            float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0])),
            (rng.random(batch) < 0.5).tolist(), ""))
    return cases


EXERCISES = [
    Exercise("n_step_return", LESSON, n_step_return, _call_n_step_return,
             _compare_n_step_return, _n_step_return_cases, _n_step_return_random),
]
