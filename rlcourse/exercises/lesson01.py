"""Exercises of lesson 01 (the score-function estimator): the Bernoulli score, the Monte-Carlo
estimate with a baseline and its standard error, and the reparameterised Gaussian sample."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcourse.exercises.spec import (
    Case,
    Exercise,
    WrongOutput,
    compare_tensors,
    tensor_to_plain,
)
from rlcourse.score_function import (
    bernoulli_score,
    reparameterized_sample,
    score_function_estimate,
)

LESSON = "01_score_function"


# --- bernoulli_score(x, theta) -> d/dtheta log p(x | theta) --------------------------------------

def _call_bernoulli_score(fn: Callable[..., Any], inputs: dict) -> dict:
    x = torch.tensor(inputs["x"], dtype=torch.float32)
    return tensor_to_plain(fn(x, inputs["theta"]), "bernoulli_score(x, theta)")


def _compare_bernoulli_score(case: Case, expected: dict, got: dict) -> str | None:
    return compare_tensors(expected, got, label=lambda i: f"the score of sample {i}")


def _bernoulli_score_cases() -> list[Case]:
    return [
        Case("a single success", {"x": [1.0], "theta": 0.25},
             "log p(1 | theta) = log theta, whose derivative is 1 / theta"),
        Case("a single failure", {"x": [0.0], "theta": 0.25},
             "log p(0 | theta) = log(1 - theta), whose derivative is -1 / (1 - theta): "
             "mind the minus sign"),
        Case("mixed samples, theta = 0.5", {"x": [0.0, 1.0, 1.0, 0.0], "theta": 0.5},
             "x / theta - (1 - x) / (1 - theta): +2 for a success and -2 for a failure here"),
        Case("theta near 0", {"x": [1.0, 0.0], "theta": 0.01},
             "a rare success has a large score (1 / theta = 100), a failure a small one"),
        Case("theta near 1", {"x": [1.0, 0.0], "theta": 0.99},
             "a rare failure has a large negative score: -1 / (1 - theta) = -100"),
        Case("a 2-D batch of samples", {"x": [[1.0, 0.0, 1.0], [0.0, 0.0, 1.0]], "theta": 0.3},
             "work elementwise: the result has the shape and dtype (float32) of x"),
    ]


def _bernoulli_score_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        size = int(rng.integers(1, 30))
        theta = float(np.round(rng.uniform(0.02, 0.98), 3))
        cases.append(Case(f"random batch of {size} samples, theta = {theta}",
                          {"x": rng.integers(0, 2, size=size).astype(float).tolist(),
                           "theta": theta}))
    return cases


# --- score_function_estimate(f_values, scores, baseline) -> (estimate, standard_error) ----------

def _call_score_function_estimate(fn: Callable[..., Any], inputs: dict) -> dict:
    f_values = torch.tensor(inputs["f_values"], dtype=torch.float32)
    scores = torch.tensor(inputs["scores"], dtype=torch.float32)
    result = fn(f_values, scores, inputs["baseline"])
    if not isinstance(result, tuple) or len(result) != 2:
        raise WrongOutput("score_function_estimate should return a pair "
                          f"(estimate, standard_error), got {type(result).__name__}"
                          + (f" of length {len(result)}" if isinstance(result, tuple) else ""))
    estimate, standard_error = result
    return {"estimate": tensor_to_plain(estimate, "the estimate"),
            "standard_error": tensor_to_plain(standard_error, "the standard error")}


def _compare_score_function_estimate(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected["estimate"], got["estimate"],
                              label=lambda i: f"the estimate of gradient entry {i}")
    if message is not None:
        return message
    message = compare_tensors(expected["standard_error"], got["standard_error"],
                              label=lambda i: f"the standard error of gradient entry {i}")
    if message is None:
        return None
    # The classic slip: the population std (N in the denominator) instead of the sample std.
    n = len(case.inputs["f_values"])
    want = np.asarray(expected["standard_error"]["values"], dtype=float).reshape(-1)
    have = np.asarray(got["standard_error"]["values"], dtype=float).reshape(-1)
    if have.shape == want.shape and np.allclose(have, want * math.sqrt((n - 1) / n), atol=1e-5):
        message += (" (that is the std with N in the denominator: use the sample std, "
                    "torch.std's default, which divides by N - 1)")
    return message


def _estimate_case(name: str, f_values: list, scores: list, baseline: float, hint: str) -> Case:
    return Case(name, {"f_values": f_values, "scores": scores, "baseline": baseline}, hint)


def _score_function_estimate_cases() -> list[Case]:
    return [
        _estimate_case("four samples, no baseline", [1.0, 2.0, 3.0, 4.0], [1.0, -1.0, 1.0, -1.0],
                       0.0, "estimate = mean of f(x_i) * s(x_i) = (1 - 2 + 3 - 4) / 4 = -0.5; "
                       "standard error = std of those products / sqrt(N)"),
        _estimate_case("four samples, baseline 2.5", [1.0, 2.0, 3.0, 4.0],
                       [1.0, -1.0, 2.0, 0.5], 2.5,
                       "subtract the baseline from f before multiplying: (f(x_i) - b) * s(x_i)"),
        _estimate_case("two samples", [0.5, -1.5], [2.0, 0.5], 0.0,
                       "with N = 2 the sample std divides by N - 1 = 1"),
        _estimate_case("two parameters", [1.0, 0.0, 2.0], [[1.0, 0.5], [-1.0, 2.0], [0.5, -1.0]],
                       0.0, "scores has shape (N, P): average over the samples (dim 0) only, "
                       "returning one estimate and one standard error per parameter, shape (P,)"),
        _estimate_case("constant f with a perfect baseline", [3.0, 3.0, 3.0], [1.0, -2.0, 0.5],
                       3.0, "f - b is zero for every sample, so estimate and standard error are 0"),
    ]


def _score_function_estimate_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        n = int(rng.integers(2, 40))
        shape = (n,) if rng.random() < 0.5 else (n, int(rng.integers(1, 4)))
        cases.append(_estimate_case(
            f"random batch of {n} samples, scores of shape {shape}",
            np.round(rng.normal(loc=1.0, scale=2.0, size=n), 3).tolist(),
            np.round(rng.normal(size=shape), 3).tolist(),
            float(np.round(rng.normal(), 3)), ""))
    return cases


# --- reparameterized_sample(mu, log_std, eps) -> x ----------------------------------------------

def _call_reparameterized_sample(fn: Callable[..., Any], inputs: dict) -> dict:
    mu = torch.tensor(inputs["mu"], dtype=torch.float32, requires_grad=True)
    log_std = torch.tensor(inputs["log_std"], dtype=torch.float32, requires_grad=True)
    eps = torch.tensor(inputs["eps"], dtype=torch.float32)
    x = fn(mu, log_std, eps)
    result = {"x": tensor_to_plain(x, "reparameterized_sample(mu, log_std, eps)"),
              "mu_grad": None, "log_std_grad": None}
    if x.requires_grad:
        # A nonlinear f, so a wrong chain rule shows up in the gradients.
        (x**2).sum().backward()
        for name, parameter in (("mu_grad", mu), ("log_std_grad", log_std)):
            if parameter.grad is not None:
                result[name] = tensor_to_plain(parameter.grad)
    return result


def _compare_reparameterized_sample(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected["x"], got["x"], label=lambda i: f"sample {i}")
    if message is not None:
        return message
    for key, name in (("mu_grad", "mu"), ("log_std_grad", "log_std")):
        if got[key] is None:
            return (f"no gradient reaches {name}: build x from mu and log_std with torch "
                    "operations (no .detach(), .item() or torch.tensor(...) on them)")
        message = compare_tensors(expected[key], got[key],
                                  label=lambda i, name=name: f"d sum(x^2) / d {name}[{i}]")
        if message is not None:
            return message
    return None


def _sample_case(name: str, mu: Any, log_std: Any, eps: list, hint: str) -> Case:
    return Case(name, {"mu": mu, "log_std": log_std, "eps": eps}, hint)


def _reparameterized_sample_cases() -> list[Case]:
    return [
        _sample_case("standard normal", 0.0, 0.0, [-1.0, 0.0, 2.0],
                     "with mu = 0 and log_std = 0 (sigma = 1), x is eps itself"),
        _sample_case("shifted mean", 2.0, 0.0, [-1.0, 0.0, 2.0],
                     "x = mu + sigma * eps: add the mean"),
        _sample_case("sigma = e^0.5", 1.0, 0.5, [-1.0, 0.5, 1.5],
                     "the spread is sigma = exp(log_std), not log_std itself"),
        _sample_case("negative log-std", -1.0, -2.0, [0.3, -0.7],
                     "a negative log_std means sigma = exp(log_std) < 1, never a negative sigma"),
        _sample_case("two coordinates", [0.0, 1.0], [0.0, -1.0], [[1.0, -1.0], [0.5, 2.0]],
                     "mu and log_std have shape (P,) and eps (N, P): let broadcasting pair "
                     "column j of eps with mu[j] and log_std[j]"),
    ]


def _reparameterized_sample_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        n = int(rng.integers(1, 30))
        if rng.random() < 0.5:
            mu, log_std = float(np.round(rng.normal(), 3)), float(np.round(rng.uniform(-2, 1), 3))
            eps = np.round(rng.normal(size=n), 3).tolist()
        else:
            p = int(rng.integers(1, 4))
            mu = np.round(rng.normal(size=p), 3).tolist()
            log_std = np.round(rng.uniform(-2, 1, size=p), 3).tolist()
            eps = np.round(rng.normal(size=(n, p)), 3).tolist()
        cases.append(_sample_case(f"random noise of {n} samples", mu, log_std, eps, ""))
    return cases


EXERCISES = [
    Exercise("bernoulli_score", LESSON, bernoulli_score, _call_bernoulli_score,
             _compare_bernoulli_score, _bernoulli_score_cases, _bernoulli_score_random),
    Exercise("score_function_estimate", LESSON, score_function_estimate,
             _call_score_function_estimate, _compare_score_function_estimate,
             _score_function_estimate_cases, _score_function_estimate_random),
    Exercise("reparameterized_sample", LESSON, reparameterized_sample,
             _call_reparameterized_sample, _compare_reparameterized_sample,
             _reparameterized_sample_cases, _reparameterized_sample_random),
]
