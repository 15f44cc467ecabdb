"""Exercises of lesson 02 (REINFORCE): the reward-to-go and the REINFORCE loss."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcourse.algos.reinforce import reinforce_loss
from rlcourse.exercises.spec import (
    Case,
    Exercise,
    WrongOutput,
    compare_scalars,
    compare_tensors,
    tensor_to_plain,
)
from rlcourse.returns import discounted_returns

LESSON = "02_reinforce"


# --- discounted_returns(rewards, gamma) -> G ------------------------------------------------

def _call_discounted_returns(fn: Callable[..., Any], inputs: dict) -> dict:
    rewards = torch.tensor(inputs["rewards"], dtype=torch.float32)
    return tensor_to_plain(fn(rewards, inputs["gamma"]), "discounted_returns(rewards, gamma)")


def _compare_discounted_returns(case: Case, expected: dict, got: dict) -> str | None:
    return compare_tensors(expected, got, label=lambda i: f"G_{i}")


def _discounted_returns_cases() -> list[Case]:
    return [
        Case("three rewards, gamma = 0.9", {"rewards": [1.0, 1.0, 1.0], "gamma": 0.9},
             "G_t = r_t + gamma * G_(t+1): discount the future, not the present reward"),
        Case("gamma = 0", {"rewards": [1.0, 2.0, 3.0], "gamma": 0.0},
             "with gamma = 0 each G_t is just r_t"),
        Case("gamma = 1", {"rewards": [1.0, 2.0, 3.0], "gamma": 1.0},
             "with gamma = 1, G_t is the plain sum of the rewards from t to the end"),
        Case("an episode of length 1", {"rewards": [5.0], "gamma": 0.9},
             "a single reward: G_0 = r_0"),
        Case("reward only at the end", {"rewards": [0.0, 0.0, 0.0, 1.0], "gamma": 0.5},
             "G_0 = gamma^3 r_3: every earlier step sees the final reward discounted"),
        Case("negative rewards", {"rewards": [-1.0, -1.0, -1.0, -1.0], "gamma": 1.0},
             "the short corridor's rewards: G_0 = -4"),
    ]


def _discounted_returns_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        length = int(rng.integers(1, 40))
        cases.append(Case(f"random episode of length {length}",
                          {"rewards": np.round(rng.normal(size=length), 3).tolist(),
                           "gamma": float(rng.choice([0.0, 0.5, 0.9, 0.99, 1.0]))}))
    return cases


# --- reinforce_loss(log_probs, advantages, num_episodes) -> loss ---------------------------

def _call_reinforce_loss(fn: Callable[..., Any], inputs: dict) -> dict:
    # log_probs come from logits, as in the trainer, so the gradient is the real one.
    logits = torch.tensor(inputs["logits"], dtype=torch.float32, requires_grad=True)
    log_probs = torch.log_softmax(logits, dim=-1)[torch.arange(len(logits)),
                                                   torch.tensor(inputs["actions"])]
    advantages = torch.tensor(inputs["advantages"], dtype=torch.float32, requires_grad=True)
    loss = fn(log_probs, advantages, inputs["num_episodes"])
    if not isinstance(loss, torch.Tensor):
        raise WrongOutput(f"the loss should be a torch.Tensor, got {type(loss).__name__}")
    if loss.dim() != 0:
        raise WrongOutput(f"the loss should be a scalar (shape ()), you returned shape "
                          f"{tuple(loss.shape)}: reduce over the batch")
    if not loss.requires_grad:
        raise WrongOutput("the loss has no gradient: it must be computed from log_probs")
    loss.backward()
    leaked = advantages.grad is not None and bool(advantages.grad.abs().sum() > 0)
    return {"loss": float(loss.detach()), "logits_grad": tensor_to_plain(logits.grad),
            "advantages_get_gradient": leaked}


def _compare_reinforce_loss(case: Case, expected: dict, got: dict) -> str | None:
    if got["advantages_get_gradient"]:
        return ("gradient flows into the advantages: they are constants in the estimator, "
                "so use advantages.detach()")
    message = compare_scalars("the loss", expected["loss"], got["loss"])
    if message is not None:
        if abs(expected["loss"] + got["loss"]) < 1e-4 * max(1.0, abs(expected["loss"])):
            message += " (the sign is flipped: the optimiser minimises, so negate the objective)"
        return message
    return compare_tensors(expected["logits_grad"], got["logits_grad"],
                           label=lambda i: f"d loss / d logits[{i}]")


def _loss_case(name: str, logits: list, actions: list, advantages: list, num_episodes: int,
               hint: str) -> Case:
    return Case(name, {"logits": logits, "actions": actions, "advantages": advantages,
                       "num_episodes": num_episodes}, hint)


def _reinforce_loss_cases() -> list[Case]:
    return [
        _loss_case("one step, advantage 2", [[0.0, 0.0]], [1], [2.0], 1,
                   "loss = -(1/N) sum_t advantage_t * log_prob_t; here -(2 * log 0.5)"),
        _loss_case("three steps of one episode", [[0.1, 0.3], [0.0, -0.2], [0.5, 0.5]],
                   [0, 1, 1], [1.0, -0.5, 2.0], 1,
                   "sum over steps (the estimator sums over t); do not average over steps"),
        _loss_case("two episodes", [[0.2, -0.1], [0.0, 0.4], [1.0, 0.0], [0.3, 0.3]],
                   [1, 0, 0, 1], [3.0, 1.0, -2.0, 0.5], 2,
                   "divide by the number of episodes N, not the number of steps"),
        _loss_case("zero advantages", [[0.4, -0.4], [0.0, 0.0]], [0, 1], [0.0, 0.0], 1,
                   "with zero weights the loss and its gradient are zero"),
    ]


def _reinforce_loss_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(5):
        steps, actions_n = int(rng.integers(1, 30)), int(rng.integers(2, 5))
        cases.append(_loss_case(
            f"random batch of {steps} steps", np.round(rng.normal(size=(steps, actions_n)),
                                                       3).tolist(),
            rng.integers(0, actions_n, size=steps).tolist(),
            np.round(rng.normal(scale=3.0, size=steps), 3).tolist(),
            int(rng.integers(1, 5)), ""))
    return cases


EXERCISES = [
    Exercise("discounted_returns", LESSON, discounted_returns, _call_discounted_returns,
             _compare_discounted_returns, _discounted_returns_cases, _discounted_returns_random),
    Exercise("reinforce_loss", LESSON, reinforce_loss, _call_reinforce_loss,
             _compare_reinforce_loss, _reinforce_loss_cases, _reinforce_loss_random),
]
