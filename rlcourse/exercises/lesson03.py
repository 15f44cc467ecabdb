"""Exercises of lesson 03 (DQN): the DQN and Double DQN targets, epsilon-greedy on given random
draws, a minibatch from the filled part of a replay memory, the dueling head's forward pass, a
"find the bug" (a Double DQN loss that treats time limits as terminal and lets gradients into
its target), the whole DQN update step, and four conceptual questions.

Every reference is the package's own code, the one the trainer runs: ``dqn_target``,
``double_dqn_target``, ``epsilon_greedy_actions`` and ``dqn_update`` from
``rlcourse.algos.dqn``, ``sample_minibatch`` from ``rlcourse.replay``, and, composed here from
the package's pieces, ``dueling_q_values`` (``rlcourse.networks.DuelingHead``) and ``dqn_loss``
(``td_target`` and ``q_loss``). The whole-update exercise runs a few updates from fixed seeds on
a small memory with terminated and truncated transitions and compares every update's loss and
the resulting parameters with ``dqn_update``'s; no training happens at grading time.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcourse.algos.dqn import (
    DQNConfig,
    double_dqn_target,
    dqn_target,
    dqn_update,
    epsilon_greedy_actions,
    q_loss,
    td_loss,
    td_target,
)
from rlcourse.exercises.harness import (
    SeededReplay,
    StepRecorder,
    check_in_order,
    close,
    first_slip,
    flat,
    flat_grads,
    step_count,
    update_case,
)
from rlcourse.exercises.questions import multiple_choice, numeric_answer
from rlcourse.exercises.spec import (
    LOGGED,
    Case,
    Diagnosis,
    Exercise,
    WrongOutput,
    compare_scalars,
    compare_tensors,
    tensor_to_plain,
)
from rlcourse.networks import DuelingHead, QNetwork
from rlcourse.replay import ReplaySample, Transitions, sample_minibatch
from rlcourse.threads import torch_threads
from rlcourse.training import soft_update

LESSON = "03_dqn"
GAMMAS = [0.0, 0.5, 0.9, 0.99, 1.0]
RANDOM = "random cases"
"""The group of every generated case (``Case.group``): the grader counts groups, not cases."""


def _diagnose(message: str | None, expected: dict, got: dict,
              mistakes: list[tuple[np.ndarray, str]]) -> str | None:
    """Add the explanation of the first typical mistake that reproduces ``got`` exactly (and
    that would change the answer for these inputs) to ``message``."""
    if message is None or got["shape"] != expected["shape"]:
        return message
    want = np.asarray(expected["values"], dtype=float)
    have = np.asarray(got["values"], dtype=float)
    for wrong, explanation in mistakes:
        wrong = np.asarray(wrong, dtype=float)
        if wrong.shape != want.shape:
            continue
        if not np.allclose(wrong, want, atol=1e-4) and np.allclose(wrong, have, atol=1e-4):
            return f"{message} ({explanation})"
    return message


def _discount(inputs: dict) -> float | torch.Tensor:
    """``gamma`` as the trainer passes it: a float, or ``(B,)`` (``gamma^n`` per transition)."""
    gamma = inputs["gamma"]
    return torch.tensor(gamma, dtype=torch.float32) if isinstance(gamma, list) else float(gamma)


def _target_parts(inputs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """rewards (B,), the discount (B,), terminated (B,) bool, truncated (B,) bool as arrays."""
    rewards = np.asarray(inputs["rewards"], dtype=float)
    discount = np.broadcast_to(np.asarray(inputs["gamma"], dtype=float), rewards.shape)
    terminated = np.asarray(inputs["terminated"], dtype=bool)
    truncated = np.asarray(inputs.get("truncated", [False] * len(rewards)), dtype=bool)
    return rewards, discount, terminated, truncated


def _bootstrap_mistakes(rewards: np.ndarray, discount: np.ndarray, terminated: np.ndarray,
                        truncated: np.ndarray, next_value: np.ndarray) -> list[tuple]:
    """The slips in the bootstrap term shared by both targets, for a given ``next_value``."""
    alive = ~terminated
    no_bootstrap = ("you did not bootstrap: y = r + gamma * (1 - terminated) * (value of s'); "
                    "only termination drops the second term")
    if truncated.any():
        no_bootstrap = ("you did not bootstrap, not even where the episode was only truncated: "
                        "a time limit is not a terminal state, so a truncated transition keeps "
                        "gamma * (value of s'); only terminated stops the bootstrap")
    return [
        (rewards + discount * next_value,
         "you bootstrapped through termination: a terminal s' is worth 0, so y = r where "
         "terminated (multiply the bootstrap term by 1 - terminated)"),
        (rewards, no_bootstrap),
        (rewards + discount * terminated * next_value,
         "you bootstrapped only where terminated: the factor is (1 - terminated), not "
         "terminated"),
        (rewards + alive * next_value,
         "the bootstrap term is not discounted: multiply it by gamma"),
    ]


# --- dqn_target(rewards, next_q_values, terminated, gamma) -> y -------------------------------

def _call_dqn_target(fn: Callable[..., Any], inputs: dict) -> dict:
    # ``truncated`` is in some cases' inputs for the reader, but never passed: it must not matter.
    rewards = torch.tensor(inputs["rewards"], dtype=torch.float32)
    next_q_values = torch.tensor(inputs["next_q_values"], dtype=torch.float32)
    terminated = torch.tensor(inputs["terminated"], dtype=torch.bool)
    return tensor_to_plain(fn(rewards, next_q_values, terminated, _discount(inputs)),
                           "dqn_target(rewards, next_q_values, terminated, gamma)")


def _compare_dqn_target(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected, got, label=lambda i: f"y_{i}")
    rewards, discount, terminated, truncated = _target_parts(case.inputs)
    next_q = np.asarray(case.inputs["next_q_values"], dtype=float)
    best = next_q.max(axis=1)
    mistakes = _bootstrap_mistakes(rewards, discount, terminated, truncated, best)
    mistakes += [
        (rewards + discount * ~terminated * next_q.mean(axis=1),
         "you averaged the next Q-values over the actions: the target takes their max"),
        (rewards + discount * ~terminated * next_q.min(axis=1),
         "you took the smallest next Q-value: the target takes the max over actions"),
        (rewards + discount * ~terminated * next_q[:, 0],
         "you took the Q-value of action 0: the target takes the max over all actions"),
    ]
    return _diagnose(message, expected, got, mistakes)


def _dqn_case(name: str, rewards: list, next_q_values: list, terminated: list,
              gamma: float | list, hint: str, truncated: list | None = None,
              group: str = RANDOM) -> Case:
    inputs = {"rewards": rewards, "next_q_values": next_q_values, "terminated": terminated,
              "gamma": gamma}
    if truncated is not None:
        inputs["truncated"] = truncated
    return Case(name, inputs, hint, group)


def _dqn_target_cases() -> list[Case]:
    return [
        _dqn_case("one transition, not terminated", [1.0], [[2.0, 5.0]], [False], 0.9,
                  "y = r + gamma * max_a Q(s', a) = 1 + 0.9 * 5", group="length 1"),
        _dqn_case("termination stops the bootstrap", [1.0, -1.0], [[2.0, 5.0], [3.0, 4.0]],
                  [False, True], 0.9,
                  "the second s' is terminal and worth 0: its target is its reward, -1",
                  group="terminated vs truncated"),
        _dqn_case("truncation does not stop the bootstrap", [0.5, 0.5],
                  [[1.0, 3.0, 2.0], [4.0, 0.0, -1.0]], [False, False], 0.99,
                  "the first transition hit the time limit (truncated, not terminated): s' is "
                  "an ordinary state, so y = 0.5 + 0.99 * 3 as for any other",
                  truncated=[True, False], group="terminated vs truncated"),
        _dqn_case("gamma = 0", [2.0, 3.0], [[10.0, 1.0], [-4.0, 7.0]], [False, False], 0.0,
                  "with gamma = 0 the target is the reward alone", group="gamma 0 and 1"),
        _dqn_case("gamma = 1 and negative Q-values", [1.0, 0.0], [[-2.0, -3.0], [0.5, 0.25]],
                  [False, True], 1.0,
                  "with gamma = 1 nothing is discounted: y = 1 + max(-2, -3) = -1",
                  group="gamma 0 and 1"),
        _dqn_case("a discount per transition (n-step: gamma^n)", [1.0, 1.0, 1.0],
                  [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]], [False, False, True],
                  [0.9, 0.81, 0.729],
                  "gamma may be a (B,) tensor (the trainer passes gamma^n for n-step "
                  "transitions): write the formula so that it broadcasts",
                  group="a discount per transition"),
        _dqn_case("a batch of four, three actions", [0.0, 1.0, -0.5, 2.0],
                  [[0.1, 0.4, 0.3], [2.0, -1.0, 0.0], [0.0, 0.0, 0.5], [1.5, 1.5, -3.0]],
                  [False, True, False, False], 0.5,
                  "one target per row: the max is over the actions (dim 1), not the batch",
                  truncated=[False, False, True, False], group="batch shapes"),
    ]


def _random_done_flags(rng: np.random.Generator, batch: int) -> tuple[list, list]:
    terminated = rng.random(batch) < 0.3
    truncated = ~terminated & (rng.random(batch) < 0.3)
    return terminated.tolist(), truncated.tolist()


def _random_gamma(rng: np.random.Generator, batch: int) -> float | list:
    gamma = float(rng.choice(GAMMAS))
    if rng.random() < 0.3:  # n-step transitions: gamma^n with n in 1..3
        return np.round(gamma ** rng.integers(1, 4, size=batch), 6).tolist()
    return gamma


def _random_target_cases(rng: np.random.Generator, make_case: Callable[..., Case],
                         q_tables: int) -> list[Case]:
    """Six random batches for a target exercise taking ``q_tables`` next-state Q tables."""
    cases = []
    for _ in range(6):
        batch, actions = int(rng.integers(1, 9)), int(rng.integers(2, 6))
        terminated, truncated = _random_done_flags(rng, batch)
        rewards = np.round(rng.normal(size=batch), 3).tolist()
        tables = [np.round(rng.normal(scale=2.0, size=(batch, actions)), 3).tolist()
                  for _ in range(q_tables)]
        cases.append(make_case(f"random batch of {batch} transitions, {actions} actions",
                               rewards, *tables, terminated, _random_gamma(rng, batch), "",
                               truncated=truncated, group=RANDOM))
    return cases


def _dqn_target_random(rng: np.random.Generator) -> list[Case]:
    return _random_target_cases(rng, _dqn_case, q_tables=1)


# --- double_dqn_target(rewards, next_q_online, next_q_target, terminated, gamma) -> y ---------

def _call_double_dqn_target(fn: Callable[..., Any], inputs: dict) -> dict:
    rewards = torch.tensor(inputs["rewards"], dtype=torch.float32)
    online = torch.tensor(inputs["next_q_online"], dtype=torch.float32)
    target = torch.tensor(inputs["next_q_target"], dtype=torch.float32)
    terminated = torch.tensor(inputs["terminated"], dtype=torch.bool)
    return tensor_to_plain(
        fn(rewards, online, target, terminated, _discount(inputs)),
        "double_dqn_target(rewards, next_q_online, next_q_target, terminated, gamma)")


def _compare_double_dqn_target(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected, got, label=lambda i: f"y_{i}")
    rewards, discount, terminated, truncated = _target_parts(case.inputs)
    online = np.asarray(case.inputs["next_q_online"], dtype=float)
    target = np.asarray(case.inputs["next_q_target"], dtype=float)
    rows = np.arange(len(rewards))
    chosen = target[rows, online.argmax(axis=1)]
    alive = ~terminated
    mistakes = [
        (rewards + discount * alive * target.max(axis=1),
         "you took max_a Q_target(s', a), the plain DQN target: in Double DQN the online "
         "network chooses a* = argmax_a Q_online(s', a) and the target network rates it, "
         "Q_target(s', a*)"),
        (rewards + discount * alive * online.max(axis=1),
         "you rated a* with the online network: the value must be read from the target "
         "network, Q_target(s', a*)"),
        (rewards + discount * alive * online[rows, target.argmax(axis=1)],
         "the networks are swapped: the online network picks the action (argmax), the target "
         "network gives its value"),
    ]
    mistakes += _bootstrap_mistakes(rewards, discount, terminated, truncated, chosen)
    return _diagnose(message, expected, got, mistakes)


def _double_case(name: str, rewards: list, online: list, target: list, terminated: list,
                 gamma: float | list, hint: str, truncated: list | None = None,
                 group: str = RANDOM) -> Case:
    inputs = {"rewards": rewards, "next_q_online": online, "next_q_target": target,
              "terminated": terminated, "gamma": gamma}
    if truncated is not None:
        inputs["truncated"] = truncated
    return Case(name, inputs, hint, group)


def _double_dqn_target_cases() -> list[Case]:
    return [
        _double_case("the networks disagree on the best action", [1.0], [[3.0, 1.0]],
                     [[2.0, 6.0]], [False], 0.9,
                     "the online network picks action 0 (3 > 1); the target network values it "
                     "at 2, so y = 1 + 0.9 * 2, not 1 + 0.9 * 6", group="the networks' roles"),
        _double_case("the networks agree", [0.0, 1.0], [[1.0, 2.0], [0.0, 5.0]],
                     [[0.5, 1.5], [-1.0, 4.0]], [False, False], 0.5,
                     "when both pick the same action the target is the DQN one",
                     group="the networks' roles"),
        _double_case("termination stops the bootstrap", [1.0, 2.0], [[0.0, 1.0], [1.0, 0.0]],
                     [[3.0, 4.0], [5.0, 6.0]], [False, True], 0.9,
                     "the second s' is terminal: y = r = 2", group="terminated vs truncated"),
        _double_case("truncation does not stop the bootstrap", [0.5, -0.5],
                     [[2.0, 0.0, 1.0], [0.0, 1.0, 3.0]], [[1.0, 7.0, 2.0], [4.0, 2.0, 1.0]],
                     [False, False], 0.99,
                     "the first transition was truncated by the time limit: it still "
                     "bootstraps, y = 0.5 + 0.99 * Q_target(s', 0)",
                     truncated=[True, False], group="terminated vs truncated"),
        _double_case("gamma = 0", [2.0, -1.0], [[1.0, 0.0], [0.0, 1.0]],
                     [[9.0, 9.0], [9.0, 9.0]], [False, False], 0.0,
                     "with gamma = 0 the target is the reward alone", group="gamma 0 and 1"),
        _double_case("gamma = 1", [1.0, 1.0], [[0.2, 0.1], [-1.0, -2.0]],
                     [[-3.0, 5.0], [4.0, 8.0]], [False, False], 1.0,
                     "with gamma = 1: y = r + Q_target(s', argmax_a Q_online(s', a))",
                     group="gamma 0 and 1"),
        _double_case("a discount per transition (n-step: gamma^n)", [1.0, 1.0],
                     [[0.0, 1.0], [1.0, 0.0]], [[2.0, 3.0], [4.0, 5.0]], [False, False],
                     [0.9, 0.729],
                     "gamma may be a (B,) tensor (gamma^n for n-step transitions): write the "
                     "formula so that it broadcasts", group="a discount per transition"),
    ]


def _double_dqn_target_random(rng: np.random.Generator) -> list[Case]:
    return _random_target_cases(rng, _double_case, q_tables=2)


# --- epsilon_greedy_actions(q_values, epsilon, uniform, random_actions) -> actions ----------

# Two fixed probes run with every case: two states, one exploring and one not, in both
# orders. Their answers tell mistakes apart that look alike on a single case (one draw for the
# whole batch acts like "never explore" on one case and like "always explore" on another).
EPSILON_PROBES = [
    {"q_values": [[0.0, 1.0, 0.5], [2.0, 0.0, 1.0]], "epsilon": 0.4, "uniform": [0.1, 0.8],
     "random_actions": [2, 1]},
    {"q_values": [[0.0, 1.0, 0.5], [2.0, 0.0, 1.0]], "epsilon": 0.4, "uniform": [0.8, 0.1],
     "random_actions": [2, 1]},
]


def _epsilon_greedy_actions_of(fn: Callable[..., Any], inputs: dict) -> dict:
    q_values = torch.tensor(inputs["q_values"], dtype=torch.float32)
    uniform = torch.tensor(inputs["uniform"], dtype=torch.float64)  # as rng.random draws them
    random_actions = torch.tensor(inputs["random_actions"], dtype=torch.int64)
    return tensor_to_plain(fn(q_values, inputs["epsilon"], uniform, random_actions),
                           "epsilon_greedy_actions(q_values, epsilon, uniform, random_actions)")


def _call_epsilon_greedy(fn: Callable[..., Any], inputs: dict) -> dict:
    return {"actions": _epsilon_greedy_actions_of(fn, inputs),
            "probes": [_epsilon_greedy_actions_of(fn, probe)["values"]
                       for probe in EPSILON_PROBES]}


def _probe_pattern(got: dict) -> str | None:
    """What the two probes say about a wrong answer: "one draw", "never", "always" or None."""
    greedy = [[1, 0], [1, 0]]
    explored = [[2, 1], [2, 1]]
    probes = [[int(round(a)) for a in values] for values in got["probes"]]
    if probes == [explored[0], greedy[1]]:
        return "one draw"
    if probes == greedy:
        return "never"
    if probes == explored:
        return "always"
    return None


def _compare_epsilon_greedy(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected["actions"], got["actions"],
                              label=lambda i: f"the action of state {i}")
    if message is None:
        return None
    pattern = _probe_pattern(got)
    if pattern == "one draw":
        return (f"{message} (every state followed the first draw: uniform[0] < epsilon "
                "decided for the whole batch; each state i explores on its own draw, where "
                "uniform[i] < epsilon)")
    if pattern == "never":
        return f"{message} (you never explored: take random_actions[i] where uniform[i] < " \
               "epsilon)"
    if pattern == "always":
        return f"{message} (you always explored: act greedily where uniform[i] >= epsilon)"
    q = np.asarray(case.inputs["q_values"], dtype=float)
    uniform = np.asarray(case.inputs["uniform"], dtype=float)
    random_actions = np.asarray(case.inputs["random_actions"])
    epsilon = float(case.inputs["epsilon"])
    greedy = q.argmax(axis=1)
    explore = uniform < epsilon
    last_of_ties = q.shape[1] - 1 - q[:, ::-1].argmax(axis=1)
    mistakes = [
        (np.where(uniform >= epsilon, random_actions, greedy),
         "you explored where uniform >= epsilon: take random_actions[i] exactly where "
         "uniform[i] < epsilon, which happens with probability epsilon"),
        (np.where(uniform <= epsilon, random_actions, greedy),
         "at uniform == epsilon you explored: explore only where uniform < epsilon (with "
         "uniform in [0, 1) that has probability exactly epsilon, and epsilon = 0 never "
         "explores)"),
        (np.where(explore, random_actions, q.argmin(axis=1)),
         "you took the action with the smallest Q-value: the greedy action is the argmax"),
        (np.where(explore, random_actions, last_of_ties),
         "with tied Q-values take the first maximal action (torch.argmax does), not the last"),
    ]
    return _diagnose(message, expected["actions"], got["actions"], mistakes)


def _greedy_case(name: str, q_values: list, epsilon: float, uniform: list,
                 random_actions: list, hint: str, group: str = RANDOM) -> Case:
    return Case(name, {"q_values": q_values, "epsilon": epsilon, "uniform": uniform,
                       "random_actions": random_actions}, hint, group)


def _epsilon_greedy_cases() -> list[Case]:
    return [
        _greedy_case("greedy when uniform >= epsilon", [[0.1, 0.7, 0.2]], 0.1, [0.5], [2],
                     "0.5 >= 0.1: no exploration, take argmax_a Q = action 1",
                     "explore or not"),
        _greedy_case("explore when uniform < epsilon", [[0.1, 0.7, 0.2]], 0.1, [0.05], [2],
                     "0.05 < 0.1: explore, take the drawn random action 2", "explore or not"),
        _greedy_case("epsilon = 0 is greedy", [[1.0, 0.0], [0.0, 1.0]], 0.0, [0.0, 0.3],
                     [1, 0], "with epsilon = 0 every action is the argmax, even at uniform = 0",
                     "epsilon 0 and 1"),
        _greedy_case("epsilon = 1 always explores", [[1.0, 0.0], [0.0, 1.0]], 1.0, [0.0, 0.99],
                     [1, 0], "every draw from [0, 1) is below 1: every action is the random one",
                     "epsilon 0 and 1"),
        _greedy_case("uniform exactly epsilon is greedy", [[0.0, 2.0, 1.0]], 0.5, [0.5], [0],
                     "explore iff uniform < epsilon; 0.5 < 0.5 is false, so act greedily",
                     "uniform exactly epsilon"),
        _greedy_case("ties take the first maximal action", [[3.0, 3.0, 1.0], [0.0, 2.0, 2.0]],
                     0.2, [0.9, 0.6], [2, 0],
                     "torch.argmax returns the first of tied maxima: actions 0 and 1", "ties"),
        _greedy_case("a batch of five states", [[0.0, 1.0], [2.0, -1.0], [0.5, 0.4],
                                                [-1.0, -0.5], [0.0, 0.1]], 0.3,
                     [0.1, 0.8, 0.29, 0.3, 0.95], [0, 1, 1, 0, 0],
                     "decide row by row: state i explores iff uniform[i] < epsilon",
                     "batch shapes"),
    ]


def _epsilon_greedy_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        states, actions = int(rng.integers(1, 12)), int(rng.integers(2, 6))
        q = np.round(rng.normal(size=(states, actions)), 1)  # one decimal: ties happen
        cases.append(_greedy_case(
            f"random batch of {states} states, {actions} actions", q.tolist(),
            float(rng.choice([0.0, 0.05, 0.3, 0.5, 1.0])),
            np.round(rng.random(states), 3).tolist(),
            rng.integers(0, actions, size=states).tolist(), ""))
    return cases


# --- sample_minibatch(memory, size, batch_size, rng) -> minibatch ---------------------------

MEMORY_DTYPES = {"obs": np.float32, "actions": np.int64, "rewards": np.float32,
                 "next_obs": np.float32, "terminated": np.float32}
COVERAGE_DRAWS_PER_SLOT = 300
"""The check draws this many samples per filled slot (with a second generator) to see that
every filled slot is drawn equally often and no empty one ever is."""


def _memory_from_plain(inputs: dict) -> dict[str, np.ndarray]:
    return {name: np.asarray(inputs["memory"][name], dtype=dtype)
            for name, dtype in MEMORY_DTYPES.items()}


def _as_array(value: Any, what: str) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        return value
    raise WrongOutput(f"{what} should be a NumPy array, got {type(value).__name__}")


def _minibatch_slots(memory: dict[str, np.ndarray], batch: dict[str, np.ndarray],
                     ) -> tuple[list[int], str | None]:
    """The memory slot each sampled row came from (-1 if none), and the first problem found."""
    rows = len(next(iter(batch.values())))
    matches = {}
    for name, values in memory.items():
        stored = values.reshape(len(values), -1).astype(float)  # (N, F)
        sampled = batch[name].reshape(rows, -1).astype(float)  # (B, F)
        matches[name] = np.isclose(sampled[:, None, :], stored[None, :, :]).all(-1)  # (B, N)
    common = np.logical_and.reduce(list(matches.values()))  # (B, N): every array matches
    found = common.any(axis=1)
    slots = np.where(found, common.argmax(axis=1), -1).tolist()
    problem = None
    if not found.all():
        k = int(np.flatnonzero(~found)[0])
        missing = [name for name, m in matches.items() if not m[k].any()]
        if missing:
            problem = (f"row {k} of your {missing[0]!r} is not a row of "
                       f"memory[{missing[0]!r}]: return rows of the memory itself")
        else:
            problem = (f"row {k} mixes transitions (its arrays come from different slots): "
                       "draw the indices once and index every array with the same indices")
    return slots, problem


def _call_sample_minibatch(fn: Callable[..., Any], inputs: dict) -> dict:
    size, batch_size = inputs["size"], inputs["batch_size"]
    memory = _memory_from_plain(inputs)

    def draw(count: int, seed: int) -> dict[str, np.ndarray]:
        got = fn({name: values.copy() for name, values in memory.items()}, size, count,
                 np.random.default_rng(seed))
        if not isinstance(got, dict) or set(got) != set(memory):
            keys = sorted(got) if isinstance(got, dict) else type(got).__name__
            raise WrongOutput(f"sample_minibatch should return a dict with the memory's keys "
                              f"{sorted(memory)}, got {keys}")
        batch = {name: _as_array(got[name], f"minibatch[{name!r}]") for name in memory}
        for name, values in batch.items():
            want = (count, *memory[name].shape[1:])
            if values.shape != want:
                raise WrongOutput(f"minibatch[{name!r}] should have shape {want} (batch_size "
                                  f"rows of memory[{name!r}]), you returned shape "
                                  f"{values.shape}")
        return batch

    slots, problem = _minibatch_slots(memory, draw(batch_size, inputs["seed"]))
    # Many more draws from a second generator: how often does each slot come up?
    many = COVERAGE_DRAWS_PER_SLOT * size
    try:
        coverage = draw(many, inputs["seed"] + 1)
    except (WrongOutput, NotImplementedError):
        raise
    except Exception as error:  # the visible batch worked: say what the larger one was
        raise WrongOutput(f"asked for a batch of {many} from a memory of size {size}, your "
                          f"function raised {type(error).__name__}: {error} (sampling is with "
                          "replacement, so a batch may be larger than size)") from None
    coverage_slots, coverage_problem = _minibatch_slots(memory, coverage)
    counts = np.bincount([s for s in coverage_slots if s >= 0],
                         minlength=len(memory["rewards"]))
    # The same large batch from three other seeds, and the visible batch again from its own
    # seed: a sampler that ignores rng gives the same slots for every seed (or different ones
    # for the same seed).
    others = [_minibatch_slots(memory, draw(many, inputs["seed"] + k))[0] for k in (2, 3, 4)]
    again_slots, _ = _minibatch_slots(memory, draw(batch_size, inputs["seed"]))
    steps = np.diff(coverage_slots) % size if size > 1 else np.zeros(0, dtype=int)
    # Independent draws: the step from one draw to the next, (j_(k+1) - j_k) mod size, is
    # uniform over 0..size-1 as well; a sampler that walks a fixed stride from one random
    # start (or repeats its draws) concentrates it on a few values.
    step_counts: list[int] = (np.bincount(steps.astype(int), minlength=size).tolist()
                              if len(steps) else [])
    return {"slots": slots, "problem": problem or coverage_problem, "counts": counts.tolist(),
            "draws": many, "same_for_other_seeds": all(other == coverage_slots for other in others),
            "same_for_the_same_seed": bool(again_slots == slots),
            "consecutive": float(np.mean(steps == 1)) if len(steps) else 0.0,
            "step_counts": step_counts}


def _compare_sample_minibatch(case: Case, expected: dict, got: dict) -> str | None:
    size = case.inputs["size"]
    capacity = len(case.inputs["memory"]["rewards"])
    if got["problem"] is not None:
        return got["problem"]
    empty = [s for s in got["slots"] if s >= size]
    counts = np.asarray(got["counts"])
    if not empty and counts[size:].sum() > 0:
        empty = [int(size + np.flatnonzero(counts[size:])[0])]
    if empty:
        return (f"you sampled slot {empty[0]}, but only slots 0..{size - 1} hold transitions "
                f"(size = {size}; the other {capacity - size} slots of the capacity-{capacity} "
                "arrays are still zeros): draw indices from [0, size), not [0, len(array))")
    expected_count = got["draws"] / size
    never = np.flatnonzero(counts[:size] == 0)
    if len(never) and size > 1:
        if never.tolist() == [0]:
            return (f"in {got['draws']} draws slot 0 never came up: it holds the first (oldest) "
                    "transition stored and must be drawn like any other; draw indices from "
                    "[0, size), 0 included, e.g. rng.integers(0, size)")
        if never.tolist() == list(range(len(never))):
            return (f"in {got['draws']} draws slots 0..{never[-1]} never came up: you drew "
                    "only from the newest transitions; the oldest stored ones must come up as "
                    "often, so draw from the whole filled part [0, size)")
    for slot, count in enumerate(counts[:size]):
        if not 0.7 * expected_count <= count <= 1.3 * expected_count:
            return (f"in {got['draws']} draws slot {slot} came up {count} times, about "
                    f"{expected_count:.0f} expected: sample every filled slot with the same "
                    "probability 1/size (uniformly, with replacement)")
    if size > 1 and got["same_for_other_seeds"]:
        return (f"batches of {got['draws']} drawn with generators of four different seeds "
                "came out identical: your indices do not depend on rng at all; draw them "
                "with rng, e.g. rng.integers(0, size, size=batch_size)")
    if size > 1 and not got["same_for_the_same_seed"]:
        return ("the same seed gave a different batch: use the generator rng you are given "
                "(not np.random, random or torch's global generator), so a seeded run repeats")
    if size >= 3 and got["consecutive"] > 0.5:
        return (f"{got['consecutive']:.0%} of your consecutive draws are neighbouring slots "
                "(j, j + 1): you took a run of consecutive transitions, which is exactly the "
                "correlation replay is meant to break; draw each index independently")
    step_counts = np.asarray(got["step_counts"])
    if size >= 2 and len(step_counts):
        pairs = step_counts.sum()
        expected_step = pairs / size
        stride = int(np.argmax(step_counts))
        if not all(0.7 * expected_step <= c <= 1.3 * expected_step for c in step_counts):
            if stride == 0:
                return (f"your draws are not independent: in {got['draws']} draws, "
                        f"{step_counts[0] / pairs:.0%} of them repeat the index just before "
                        f"(about 1/{size} expected): you reused each drawn index; draw every "
                        "index on its own, rng.integers(0, size, size=batch_size)")
            return (f"your draws are not independent: in {got['draws']} draws, "
                    f"{step_counts[stride] / pairs:.0%} of the steps from one index to the "
                    f"next are j -> j + {stride} (mod size), where each step should come up "
                    f"about 1/{size} of the time; a fixed stride (or repeats) from one random "
                    "start covers the memory but keeps the draws correlated: draw every index "
                    "on its own, rng.integers(0, size, size=batch_size)")
    return None


def _memory(obs: list, actions: list, rewards: list, next_obs: list, terminated: list) -> dict:
    return {"obs": obs, "actions": actions, "rewards": rewards, "next_obs": next_obs,
            "terminated": terminated}


def _sample_case(name: str, memory: dict, size: int, batch_size: int, seed: int,
                 hint: str, group: str = RANDOM) -> Case:
    return Case(name, {"memory": memory, "size": size, "batch_size": batch_size,
                       "seed": seed}, hint, group)


def _unfilled(memory: dict, filled: int) -> dict:
    """Zero every slot from ``filled`` on, as a preallocated memory that is not full yet."""
    return {name: [value if slot < filled else np.zeros_like(np.asarray(value)).tolist()
                   for slot, value in enumerate(values)] for name, values in memory.items()}


_EIGHT_SLOTS = _memory(
    obs=[[0.1, 1.1], [0.2, 1.2], [0.3, 1.3], [0.4, 1.4], [0.5, 1.5], [0.6, 1.6], [0.7, 1.7],
         [0.8, 1.8]],
    actions=[1, 0, 1, 1, 0, 0, 1, 0],
    rewards=[1.0, 0.5, -1.0, 2.0, 0.25, 1.5, -0.5, 3.0],
    next_obs=[[0.2, 1.2], [0.3, 1.3], [0.4, 1.4], [0.5, 1.5], [0.6, 1.6], [0.7, 1.7],
              [0.8, 1.8], [0.9, 1.9]],
    terminated=[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def _sample_minibatch_cases() -> list[Case]:
    first_four = {name: values[:4] for name, values in _EIGHT_SLOTS.items()}
    return [
        _sample_case("a full memory of four transitions", first_four, 4, 3, 0,
                     "draw 3 indices j from {0, 1, 2, 3} and return memory[key][j] for every "
                     "key", "a full memory"),
        _sample_case("partly filled: 3 of 8 slots hold transitions", _unfilled(_EIGHT_SLOTS, 3),
                     3, 5, 1,
                     "the arrays have 8 rows but only size = 3 are filled: draw j from "
                     "{0, 1, 2} only", "a partly filled memory"),
        _sample_case("one transition stored, a batch of four", _unfilled(_EIGHT_SLOTS, 1), 1,
                     4, 2,
                     "sampling is with replacement: the one stored transition comes back "
                     "four times", "length 1"),
        _sample_case("a full ring buffer that has wrapped around", _EIGHT_SLOTS, 8, 6, 3,
                     "once full, every slot holds a transition wherever the write position "
                     "is: draw from all 8", "a full memory"),
    ]


def _sample_minibatch_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(5):
        capacity, features = int(rng.integers(4, 21)), int(rng.integers(1, 5))
        size, batch_size = int(rng.integers(1, capacity + 1)), int(rng.integers(1, 17))
        memory = _memory(
            obs=np.round(rng.normal(size=(capacity, features)), 3).tolist(),
            actions=rng.integers(0, 4, size=capacity).tolist(),
            rewards=np.round(rng.normal(size=capacity), 3).tolist(),
            next_obs=np.round(rng.normal(size=(capacity, features)), 3).tolist(),
            terminated=(rng.random(capacity) < 0.2).astype(float).tolist())
        cases.append(_sample_case(
            f"random memory: {size} of {capacity} slots filled, a batch of {batch_size}",
            _unfilled(memory, size), size, batch_size, int(rng.integers(2**31)), ""))
    return cases


# --- dueling_q_values(features, value_layer, advantage_layer) -> Q --------------------------

def dueling_q_values(features: torch.Tensor, value_layer: torch.nn.Linear,
                     advantage_layer: torch.nn.Linear) -> torch.Tensor:
    """The reference: the package's ``DuelingHead`` with these two layers, on ``features``."""
    head = DuelingHead(value_layer.in_features, advantage_layer.out_features)
    head.value, head.advantage = value_layer, advantage_layer
    return head(features)


def _linear(weight: list, bias: list) -> torch.nn.Linear:
    weight_t = torch.tensor(weight, dtype=torch.float32)
    layer = torch.nn.Linear(weight_t.shape[1], weight_t.shape[0])
    with torch.no_grad():
        layer.weight.copy_(weight_t)
        layer.bias.copy_(torch.tensor(bias, dtype=torch.float32))
    return layer


def _call_dueling(fn: Callable[..., Any], inputs: dict) -> dict:
    features = torch.tensor(inputs["features"], dtype=torch.float32, requires_grad=True)
    value = _linear(inputs["value_weight"], inputs["value_bias"])
    advantage = _linear(inputs["advantage_weight"], inputs["advantage_bias"])
    q_values = fn(features, value, advantage)
    what = "dueling_q_values(features, value_layer, advantage_layer)"
    plain = tensor_to_plain(q_values, what)
    want = (features.shape[0], advantage.out_features)
    if tuple(plain["shape"]) != want:
        raise WrongOutput(f"{what} should have shape {want} (one row of Q-values per state), "
                          f"you returned shape {tuple(plain['shape'])}")
    if not q_values.requires_grad:
        raise WrongOutput("your Q-values carry no gradient: the head is trained through them, "
                          "so do not detach them or compute them under torch.no_grad()")
    upstream = torch.tensor(inputs["upstream"], dtype=torch.float32)
    (q_values * upstream).sum().backward()  # a fixed direction: d(sum_ia u_ia Q_ia) / d(.)

    def grad(tensor: torch.Tensor) -> list:
        g = tensor.grad if tensor.grad is not None else torch.zeros_like(tensor)
        return g.reshape(-1).double().tolist()

    return {"q": plain, "grad_features": grad(features),
            "grad_value": grad(value.weight) + grad(value.bias),
            "grad_advantage": grad(advantage.weight) + grad(advantage.bias)}


def _dueling_parts(inputs: dict) -> tuple[np.ndarray, np.ndarray]:
    """V (B, 1) and A (B, A) of a case, in NumPy."""
    features = np.asarray(inputs["features"], dtype=float)
    value = features @ np.asarray(inputs["value_weight"], dtype=float).T + np.asarray(
        inputs["value_bias"], dtype=float)
    advantage = features @ np.asarray(inputs["advantage_weight"], dtype=float).T + np.asarray(
        inputs["advantage_bias"], dtype=float)
    return value, advantage


def _compare_dueling(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected["q"], got["q"],
                              label=lambda i: f"Q[{i // expected['q']['shape'][1]}, "
                                              f"{i % expected['q']['shape'][1]}]")
    if message is not None:
        value, advantage = _dueling_parts(case.inputs)
        mistakes = [
            (value + advantage, "you added V and A without subtracting the mean advantage: "
                                "Q = V + A - mean_a' A(s, a')"),
            (value + advantage - advantage.max(axis=1, keepdims=True),
             "you subtracted the largest advantage; this head subtracts the mean over the "
             "actions (Wang et al.'s form used by the package)"),
            (value + advantage - advantage.mean(axis=0, keepdims=True),
             "you averaged the advantages over the batch (dim 0): the mean is over the actions "
             "of each state, dim 1 (or -1), with keepdim=True"),
            (value + advantage - advantage.mean(),
             "you subtracted the mean of all advantages of the batch: subtract each state's "
             "own mean over its actions"),
            (advantage - advantage.mean(axis=1, keepdims=True),
             "V(s) is missing: Q = V + A - mean_a' A(s, a')"),
            (np.broadcast_to(value, advantage.shape),
             "your Q-values are V(s) for every action: add the advantages (minus their mean)"),
        ]
        return _diagnose(message, expected["q"], got["q"], mistakes)
    for key, layer in (("grad_value", "the value layer"), ("grad_advantage",
                                                           "the advantage layer"),
                       ("grad_features", "the features")):
        want, have = np.asarray(expected[key]), np.asarray(got[key])
        if want.shape != have.shape or not np.allclose(want, have, rtol=1e-4, atol=1e-5):
            if np.allclose(have, 0.0) and not np.allclose(want, 0.0):
                return (f"the Q-values are right, but no gradient reaches {layer}: something "
                        "in the forward pass was detached (or computed under no_grad)")
            return (f"the Q-values are right, but the gradient with respect to {layer} is "
                    "not: compute Q from the outputs of value_layer(features) and "
                    "advantage_layer(features) with differentiable torch operations")
    return None


def _dueling_case(name: str, rng: np.random.Generator, batch: int, features: int,
                  actions: int, hint: str = "", group: str = RANDOM) -> Case:
    def draw(*shape: int) -> list:
        return np.round(rng.normal(size=shape), 3).tolist()

    return Case(name, {"features": draw(batch, features), "value_weight": draw(1, features),
                       "value_bias": draw(1), "advantage_weight": draw(actions, features),
                       "advantage_bias": draw(actions), "upstream": draw(batch, actions)},
                hint, group)


def _dueling_cases() -> list[Case]:
    rng = np.random.default_rng(3)
    return [
        _dueling_case("one state, two actions", rng, 1, 3, 2,
                      "Q(s, a) = V(s) + A(s, a) - (A(s, 0) + A(s, 1)) / 2", "length 1"),
        _dueling_case("a batch of four states, three actions", rng, 4, 5, 3,
                      "the mean is over the actions of each state (dim 1), not the batch",
                      "batch shapes"),
        _dueling_case("one action: Q = V", rng, 3, 2, 1,
                      "with one action its advantage is its own mean, so Q(s, a) = V(s)",
                      "one action"),
        _dueling_case("a batch of eight, six actions", rng, 8, 4, 6,
                      "value_layer(features) has shape (B, 1): it broadcasts over the actions",
                      "batch shapes"),
    ]


def _dueling_random(rng: np.random.Generator) -> list[Case]:
    return [_dueling_case(f"random head {k + 1}", rng, int(rng.integers(1, 9)),
                          int(rng.integers(1, 7)), int(rng.integers(1, 7))) for k in range(4)]


# --- dqn_loss(batch, q_net, target_net, gamma) -> loss (find the bug) -----------------------

def dqn_loss(batch: ReplaySample, q_net: QNetwork, target_net: QNetwork,
             gamma: float) -> torch.Tensor:
    """The reference: the package's Double DQN target (no gradient, n-step discount, only
    termination stops the bootstrap) and its Huber loss, ``td_target`` and ``q_loss``."""
    targets = td_target(batch.rewards, batch.next_obs, batch.terminated, batch.n_steps, gamma,
                        target_net, q_net)
    return q_loss(q_net, batch, targets, "huber")


def _random_transitions(rng: np.random.Generator, count: int, obs_dim: int, num_actions: int,
                        max_n: int) -> Transitions:
    """``count`` made-up transitions with terminated AND truncated ones among them (the first
    is terminated, the second truncated, the rest drawn), n-step counts in 1..max_n."""
    terminated = rng.random(count) < 0.3
    truncated = ~terminated & (rng.random(count) < 0.4)
    terminated[0], truncated[0] = True, False
    if count > 1:
        terminated[1], truncated[1] = False, True
    return Transitions(
        obs=rng.normal(size=(count, obs_dim)).astype(np.float32),
        actions=rng.integers(0, num_actions, size=count),
        rewards=rng.normal(size=count).astype(np.float32),
        next_obs=rng.normal(size=(count, obs_dim)).astype(np.float32),
        terminated=terminated.astype(np.float32), truncated=truncated.astype(np.float32),
        n_steps=rng.integers(1, max_n + 1, size=count).astype(np.float32))


def _networks(seed: int, obs_dim: int, num_actions: int,
              hidden: int = 16) -> tuple[QNetwork, QNetwork]:
    """An online network and a target network that lags behind it (other weights), seeded.

    The target network's parameters require gradients, so that a loss which lets gradients
    into the target shows it."""
    spec = {"kind": "mlp", "obs_shape": [obs_dim], "num_actions": num_actions,
            "hidden_sizes": [hidden], "dueling": False}
    torch.manual_seed(seed)
    return QNetwork(spec), QNetwork(spec)


def _as_sample(t: Transitions) -> ReplaySample:
    """The transitions as tensors (``torch.from_numpy``: no copies)."""
    return ReplaySample(**{name: torch.from_numpy(np.asarray(getattr(t, name)))
                           for name in SeededReplay.FIELDS})


def _loss_setup(inputs: dict) -> tuple[ReplaySample, QNetwork, QNetwork]:
    rng = np.random.default_rng(inputs["seed"])
    batch = _as_sample(_random_transitions(rng, inputs["batch_size"], inputs["obs_dim"],
                                           inputs["num_actions"], inputs["max_n"]))
    q_net, target_net = _networks(inputs["seed"], inputs["obs_dim"], inputs["num_actions"])
    return batch, q_net, target_net


def _call_dqn_loss(fn: Callable[..., Any], inputs: dict) -> dict:
    with torch_threads(1):  # tiny networks: more threads only cost time
        return _loss_and_gradients(fn, inputs)


def _loss_and_gradients(fn: Callable[..., Any], inputs: dict) -> dict:
    batch, q_net, target_net = _loss_setup(inputs)
    loss = fn(batch, q_net, target_net, inputs["gamma"])
    what = "dqn_loss(batch, q_net, target_net, gamma)"
    if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
        kind = tuple(loss.shape) if isinstance(loss, torch.Tensor) else type(loss).__name__
        raise WrongOutput(f"{what} should return the loss as a scalar tensor, got {kind}")
    if not loss.requires_grad:
        raise WrongOutput("your loss carries no gradient: only the target y is computed "
                          "without gradients, Q_theta(s_j, a_j) must keep them")
    loss.backward()
    target_grads = np.asarray(flat_grads(target_net.parameters()))
    return {"loss": float(loss.detach()), "q_grad": flat_grads(q_net.parameters()),
            "target_grad": float(np.abs(target_grads).sum())}


def _slipped_loss(slip: str) -> Callable[..., Any]:
    """The reference with one typical slip (used only to name a student's mistake)."""
    def loss_fn(batch: ReplaySample, q_net: QNetwork, target_net: QNetwork,
                gamma: float) -> torch.Tensor:
        terminated = batch.terminated
        if slip == "truncation":
            terminated = torch.maximum(batch.terminated, batch.truncated)
        elif slip == "through_termination":
            terminated = torch.zeros_like(batch.terminated)
        n_steps = torch.ones_like(batch.n_steps) if slip == "gamma_not_n" else batch.n_steps
        rater = q_net if slip == "online_rates" else target_net
        chooser = None if slip == "plain_dqn" else q_net
        targets = td_target(batch.rewards, batch.next_obs, terminated, n_steps, gamma, rater,
                            chooser)
        return q_loss(q_net, batch, targets, "mse" if slip == "mse" else "huber")
    return loss_fn


LOSS_SLIPS = {
    "truncation": "you treated truncation as termination: a truncated transition (a time "
                  "limit) still bootstraps; only batch.terminated stops it",
    "through_termination": "you bootstrapped through termination: multiply the bootstrap "
                           "term by (1 - batch.terminated)",
    "gamma_not_n": "the discount of an n-step transition is gamma ** batch.n_steps, not gamma",
    "plain_dqn": "that is the plain DQN target (max of the target network): Double DQN lets "
                 "the online network choose a* and the target network rate it",
    "online_rates": "the online network rated a*: the value must come from the target network",
    "mse": "you used the squared error: the loss is the Huber loss (smooth_l1_loss)",
}


def _compare_dqn_loss(case: Case, expected: dict, got: dict) -> str | None:
    if got["target_grad"] > 0:
        return ("the gradient of your loss reaches the target network: y must be a constant "
                "of the regression, so compute it under torch.no_grad() (or .detach() it)")
    message = compare_scalars("the loss", expected["loss"], got["loss"])
    if message is None:
        want, have = np.asarray(expected["q_grad"]), np.asarray(got["q_grad"])
        if want.shape == have.shape and np.allclose(want, have, rtol=1e-4, atol=1e-6):
            return None
        return ("the loss is right but its gradient is not: compute Q_theta(s_j, a_j) with "
                "q_net(batch.obs).gather(1, batch.actions.unsqueeze(1)) and nothing detached")
    for slip, explanation in LOSS_SLIPS.items():
        variant = _call_dqn_loss(_slipped_loss(slip), case.inputs)
        if (not math.isclose(variant["loss"], expected["loss"], rel_tol=1e-4, abs_tol=1e-6)
                and math.isclose(variant["loss"], got["loss"], rel_tol=1e-4, abs_tol=1e-6)):
            return f"{message} ({explanation})"
    return message


def _loss_case(name: str, seed: int, batch_size: int, gamma: float, max_n: int = 3,
               num_actions: int = 3, hint: str = "", group: str = RANDOM) -> Case:
    return Case(name, {"seed": seed, "batch_size": batch_size, "obs_dim": 4,
                       "num_actions": num_actions, "max_n": max_n, "gamma": gamma}, hint, group)


def _dqn_loss_cases() -> list[Case]:
    return [
        _loss_case("terminated and truncated transitions, 1-step", 0, 8, 0.99, max_n=1,
                   hint="row 0 is terminated (y = r), row 1 truncated (y bootstraps)",
                   group="terminated vs truncated"),
        _loss_case("3-step transitions", 1, 10, 0.9,
                   hint="the discount is gamma ** n_steps", group="n-step discount"),
        _loss_case("gamma = 1, two actions", 2, 6, 1.0, num_actions=2, group="gamma 1"),
        _loss_case("a larger batch", 3, 32, 0.99, group="batch shapes"),
    ]


def _dqn_loss_random(rng: np.random.Generator) -> list[Case]:
    return [_loss_case(f"random batch {k + 1}", int(rng.integers(2**31)),
                       int(rng.integers(2, 33)), float(rng.choice([0.5, 0.9, 0.99, 1.0])),
                       max_n=int(rng.integers(1, 4)), num_actions=int(rng.integers(2, 5)))
            for k in range(3)]


# --- dqn_update(replay, q_net, target_net, optimizer, config) -> metrics ---------------------

UPDATE_METRICS = ("loss", "mean_q", "grad_norm")


def _call_dqn_update(fn: Callable[..., Any], inputs: dict) -> dict:
    with torch_threads(1):  # tiny networks: more threads only cost time
        return _run_updates(fn, inputs)


def _run_updates(fn: Callable[..., Any], inputs: dict) -> dict:
    """Run ``fn`` for a few updates on a seeded replay memory and seeded networks; every
    update's metrics, calls and resulting parameters as plain data.

    The memory holds terminated and truncated transitions with n-step counts; the optimiser is
    plain SGD, whose step is linear in the gradient, so that small rounding differences cannot
    grow into different parameters."""
    memory, settings = inputs["memory"], inputs["config"]
    rng = np.random.default_rng(inputs["seed"])
    replay = SeededReplay(_as_sample(_random_transitions(rng, memory["size"], memory["obs_dim"],
                                                         memory["num_actions"],
                                                         memory["max_n"])),
                          seed=inputs["seed"])
    q_net, target_net = _networks(inputs["seed"], memory["obs_dim"], memory["num_actions"])
    optimizer = torch.optim.SGD(q_net.parameters(), lr=inputs["lr"])
    config = DQNConfig(buffer_size=memory["capacity"], **settings)
    updates = []
    with StepRecorder(optimizer) as record:
        for _ in range(inputs["updates"]):
            replay.requests.clear()
            record.clear()
            metrics = fn(replay, q_net, target_net, optimizer, config)
            if not isinstance(metrics, dict) or not set(UPDATE_METRICS) <= set(metrics):
                keys = sorted(metrics) if isinstance(metrics, dict) else type(metrics).__name__
                raise WrongOutput(f"dqn_update should return a dict with the keys "
                                  f"{list(UPDATE_METRICS)} (as the package's does), got {keys}")
            values = {}
            for key in UPDATE_METRICS:
                try:
                    values[key] = float(metrics[key])
                except (TypeError, ValueError):
                    raise WrongOutput(f"metrics[{key!r}] should be a number, got "
                                      f"{type(metrics[key]).__name__}") from None
            updates.append({**values, "samples": list(replay.requests), "steps": record.steps,
                            "q": flat(q_net.parameters()),
                            "target": flat(target_net.parameters())})
    return {"updates": updates,
            "target_grad": float(np.abs(flat_grads(target_net.parameters())).sum())}


def _slipped_update(slip: str) -> Callable[..., Any]:
    """The package's update step with one typical slip (used only to name a mistake)."""
    def update(replay: Any, q_net: QNetwork, target_net: QNetwork,
               optimizer: torch.optim.Optimizer, config: DQNConfig) -> dict:
        batch = replay.sample(config.batch_size)
        terminated = batch.terminated
        if slip == "truncation":
            terminated = torch.maximum(batch.terminated, batch.truncated)
        elif slip == "through_termination":
            terminated = torch.zeros_like(batch.terminated)
        n_steps = torch.ones_like(batch.n_steps) if slip == "gamma_not_n" else batch.n_steps
        double = config.double != (slip == "double_flipped")
        rater = q_net if slip == "online_target" else target_net
        targets = td_target(batch.rewards, batch.next_obs, terminated, n_steps, config.gamma,
                            rater, q_net if double else None)
        q_values = q_net(batch.obs)
        q_taken = (q_values.max(dim=1).values if slip == "max_not_gather"
                   else q_values.gather(1, batch.actions.unsqueeze(1)).squeeze(1))
        kind = ({"huber": "mse", "mse": "huber"}[config.loss] if slip == "loss_kind"
                else config.loss)
        loss = td_loss(q_taken, targets, kind)
        if slip != "no_zero_grad":
            optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = float("nan")
        if config.max_grad_norm > 0 and slip != "no_clip":
            grad_norm = float(torch.nn.utils.clip_grad_norm_(q_net.parameters(),
                                                             config.max_grad_norm))
        optimizer.step()
        if config.tau < 1.0:
            if slip == "soft_reversed":
                soft_update(target_net, q_net, 1.0 - config.tau)
            elif slip == "hard_copy":
                target_net.load_state_dict(q_net.state_dict())
            elif slip != "no_soft_update":
                soft_update(target_net, q_net, config.tau)
        elif slip == "hard_copy":
            target_net.load_state_dict(q_net.state_dict())
        return {"loss": loss.item(), "mean_q": q_taken.detach().mean().item(),
                "grad_norm": grad_norm}
    return update


UPDATE_SLIPS = {
    "truncation": "you treated truncation as termination: a transition cut by a time limit "
                  "(batch.truncated) still bootstraps; only batch.terminated stops it",
    "through_termination": "you bootstrapped through termination: multiply the bootstrap "
                           "term by (1 - batch.terminated)",
    "gamma_not_n": "an n-step transition is discounted by gamma ** batch.n_steps, not gamma",
    "double_flipped": "the target ignores config.double: Double DQN (config.double True) lets "
                      "the online network choose a* and the target network rate it; plain "
                      "DQN takes the max of the target network",
    "online_target": "the next states were rated by the online network: the bootstrap value "
                     "comes from target_net",
    "max_not_gather": "you regressed max_a Q(s_j, a): the prediction is the Q-value of the "
                      "action taken, q_net(obs).gather(1, actions.unsqueeze(1))",
    "loss_kind": "the loss is not the one config.loss names ('huber' is smooth_l1_loss, "
                 "'mse' the squared error)",
    "no_zero_grad": "gradients piled up from one update to the next: call "
                    "optimizer.zero_grad() before loss.backward()",
    "no_clip": "the gradient was not clipped: call torch.nn.utils.clip_grad_norm_(q_net."
               "parameters(), config.max_grad_norm) between backward() and step()",
    "no_soft_update": "the target network never moved: with config.tau < 1 finish every "
                      "update with the soft update theta' <- tau theta + (1 - tau) theta'",
    "soft_reversed": "the soft update is reversed: theta' <- tau theta + (1 - tau) theta' "
                     "keeps most of the old target (tau is small)",
    "hard_copy": "you copied the online network into the target network: with tau < 1 the "
                 "update is soft, theta' <- tau theta + (1 - tau) theta', and with tau = 1 "
                 "the update leaves it alone (the trainer copies it every C steps)",
}


def _close_lists(want: list, have: list) -> bool:
    """DQN's tolerance: relative to ``have`` (it has always been), NaN equal to NaN."""
    return close(want, have, rtol=1e-4, atol=1e-6, equal_nan=True)


def _same_run(a: dict, b: dict) -> bool:
    return all(math.isclose(x["loss"], y["loss"], rel_tol=1e-4, abs_tol=1e-6)
               and _close_lists(x["q"], y["q"]) and _close_lists(x["target"], y["target"])
               for x, y in zip(a["updates"], b["updates"], strict=True))


_SLIP_RUNS: dict[tuple[str, str], dict] = {}
"""The runs of the slipped updates by (slip, case inputs): deterministic, so each is run once
however many submissions a case explains."""


def _slip_run(slip: str, inputs: dict) -> dict:
    key = (slip, json.dumps(inputs, sort_keys=True))
    if key not in _SLIP_RUNS:
        if len(_SLIP_RUNS) >= 4096:
            _SLIP_RUNS.clear()
        _SLIP_RUNS[key] = _call_dqn_update(_slipped_update(slip), inputs)
    return _SLIP_RUNS[key]


def _update_slip(case: Case, expected: dict, got: dict) -> str | None:
    return first_slip(UPDATE_SLIPS.items(),
                      lambda slip: _slip_run(slip, case.inputs),
                      matches=lambda variant: _same_run(variant, got),
                      differs=lambda variant: not _same_run(variant, expected))


def _compare_dqn_update(case: Case, expected: dict, got: dict) -> str | Diagnosis | None:
    settings = case.inputs["config"]
    for k, have in enumerate(got["updates"]):
        where = f"update {k + 1}"
        if len(have["samples"]) != 1:
            return (f"{where}: replay.sample was called {len(have['samples'])} times; sample "
                    "one minibatch per update, replay.sample(config.batch_size)")
        if have["samples"] != [settings["batch_size"]]:
            return (f"{where}: you sampled {have['samples'][0]} transitions; the minibatch "
                    f"size is config.batch_size = {settings['batch_size']}")
        if have["steps"] != 1:
            return step_count(where, "optimizer", have["steps"],
                              "one update is exactly one step of the optimiser you are given")
    if got["target_grad"] > 0:
        return ("the loss's gradient reached the target network: compute the targets y under "
                "torch.no_grad(), they are constants of the regression")
    computed_right = all(_close_lists(want["q"], have["q"])
                         and _close_lists(want["target"], have["target"])
                         for want, have in zip(expected["updates"], got["updates"],
                                               strict=True))
    clipping = settings.get("max_grad_norm", 10.0) > 0
    message = None
    for k, (want, have) in enumerate(zip(expected["updates"], got["updates"], strict=True)):
        where = f"update {k + 1}"
        if not math.isclose(want["loss"], have["loss"], rel_tol=1e-4, abs_tol=1e-6):
            message = (f"{where}: the loss should be {want['loss']:.5g}, you returned "
                       f"{have['loss']:.5g}")
            if computed_right:
                message += (": the step is right, but metrics['loss'] is not the loss you "
                            "stepped on (return loss.item() of the minibatch's loss)")
        elif not _close_lists(want["q"], have["q"]):
            message = (f"{where}: the loss is right, but the online network's parameters "
                       "after the step differ from the trainer's")
        elif not _close_lists(want["target"], have["target"]):
            message = (f"{where}: the online network is right, but the target network's "
                       "parameters differ from the trainer's")
        elif not math.isclose(want["mean_q"], have["mean_q"], rel_tol=1e-4, abs_tol=1e-6):
            message = (f"{where}: metrics['mean_q'] should be {want['mean_q']:.5g} (the mean "
                       f"of Q_theta(s_j, a_j) over the minibatch, from the Q-values of the "
                       f"loss, before optimizer.step()), you returned {have['mean_q']:.5g}")
        elif clipping and math.isnan(have["grad_norm"]):
            message = (f"{where}: metrics['grad_norm'] is NaN: with config.max_grad_norm > 0 "
                       "clip the gradient with torch.nn.utils.clip_grad_norm_(q_net."
                       "parameters(), config.max_grad_norm) between backward() and step(), "
                       "and return the norm it gives")
            if not computed_right:
                return message
        elif clipping and not math.isclose(want["grad_norm"], have["grad_norm"],
                                           rel_tol=1e-4, abs_tol=1e-6):
            message = (f"{where}: metrics['grad_norm'] should be {want['grad_norm']:.5g}, the "
                       "norm clip_grad_norm_ returns (the norm before clipping), you returned "
                       f"{have['grad_norm']:.5g}")
        if message is not None:
            break
    if message is None:
        return None
    if computed_right:  # the parameters after every step are right: only the metrics differ
        return Diagnosis(message, part=LOGGED)
    slip = _update_slip(case, expected, got)
    if slip is not None:
        return f"{message} ({slip})"
    return check_in_order(message, "one minibatch from replay.sample; y = r + gamma^n (1 - "
                          "terminated) Q_target(s', a*) without gradients (a* from the online "
                          "network when config.double); the Huber or squared loss of Q(s_j, "
                          "a_j); zero_grad, backward, clip, step; the soft update when tau < 1")


UPDATE_DEFAULTS = {"batch_size": 8, "gamma": 0.99, "double": False, "tau": 1.0,
                   "max_grad_norm": 10.0, "loss": "huber"}


def _update_case(name: str, seed: int, hint: str = "", size: int = 24, capacity: int = 32,
                 max_n: int = 1, num_actions: int = 3, updates: int = 3, lr: float = 0.05,
                 group: str = RANDOM, **config: Any) -> Case:
    case = update_case(name, UPDATE_DEFAULTS, config, hint, seed=seed, updates=updates, lr=lr,
                       memory={"capacity": capacity, "size": size, "obs_dim": 4,
                               "num_actions": num_actions, "max_n": max_n})
    return dataclasses.replace(case, group=group)


def _dqn_update_cases() -> list[Case]:
    return [
        _update_case("plain DQN, 1-step, target network held still (tau = 1)", 0,
                     "the memory holds terminated AND truncated transitions: only "
                     "terminated stops the bootstrap", group="terminated vs truncated"),
        _update_case("Double DQN", 1, "config.double: a* = argmax_a Q_online(s', a), rated "
                     "by target_net", double=True, group="Double DQN"),
        _update_case("3-step transitions", 2, "batch.n_steps holds n: discount by gamma ** n",
                     max_n=3, double=True, group="n-step discount"),
        _update_case("soft target updates, tau = 0.1", 3,
                     "after the step: theta' <- tau theta + (1 - tau) theta'", tau=0.1,
                     group="soft target updates"),
        _update_case("the clipping bites: max_grad_norm = 0.05", 4,
                     "clip_grad_norm_ between backward() and step(); its return value is the "
                     "norm before clipping", max_grad_norm=0.05, group="gradient clipping"),
        _update_case("squared loss, no clipping", 5,
                     "config.loss == 'mse'; with max_grad_norm = 0 nothing is clipped and "
                     "grad_norm is NaN", loss="mse", max_grad_norm=0.0, group="squared loss"),
        _update_case("ten transitions, a minibatch of 32", 6,
                     "sampling is with replacement: replay.sample(config.batch_size) may "
                     "return a transition several times", size=10, capacity=64,
                     batch_size=32, group="batch shapes"),
        _update_case("the course's CartPole recipe: Double, 3-step, tau = 0.01", 7,
                     double=True, max_n=3, tau=0.01, gamma=0.99, batch_size=16,
                     group="the course's recipe"),
        _update_case("gamma = 0: the target is the reward", 8,
                     "with gamma = 0 every target is r, terminated or not", gamma=0.0,
                     group="gamma 0 and 1"),
        _update_case("gamma = 1, Double DQN, 3-step", 9,
                     "with gamma = 1 nothing is discounted: only terminated stops the "
                     "bootstrap", gamma=1.0, double=True, max_n=3, group="gamma 0 and 1"),
    ]


def _dqn_update_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(3):
        cases.append(_update_case(
            f"random settings {k + 1}", int(rng.integers(2**31)),
            size=int(rng.integers(6, 40)), capacity=48, max_n=int(rng.integers(1, 4)),
            num_actions=int(rng.integers(2, 5)), batch_size=int(rng.integers(4, 17)),
            gamma=float(rng.choice([0.9, 0.99, 1.0])), double=bool(rng.random() < 0.5),
            tau=float(rng.choice([1.0, 0.05, 0.5])),
            max_grad_norm=float(rng.choice([0.0, 0.1, 10.0])),
            loss=str(rng.choice(["huber", "mse"]))))
    return cases


# --- conceptual questions --------------------------------------------------------------------

QUESTIONS = [
    multiple_choice(
        "q_unbiased_q_target", LESSON, "c",
        {"a": "it bootstraps from a learned estimate, whose errors the target inherits, and "
              "the max of noisy estimates is biased upwards (it also aims at q*, not q_pi)",
         "b": "it bootstraps: unbiased only if the estimate at s' were exactly q_pi, which a "
              "learned one is not; bootstrapping trades that bias for less variance",
         "d": "choosing with one estimate and rating with another reduces the max's upward "
              "bias, but the target still bootstraps from learned estimates"}),
    numeric_answer(
        "q_time_limit_target", LESSON, 80.2, 0.01,
        "y = r + gamma * max_a Q_target(s', a) for a transition that was not terminated",
        mistakes={1.0: "that treats the time limit as termination; a truncated transition still "
              "bootstraps from s'",
         81.0: "the bootstrap term is discounted: multiply the max by gamma = 0.99",
         75.25: "the target takes the max over the actions, 80, not the other Q-value",
         79.2: "add the reward r = 1 to the discounted value"}),
    multiple_choice(
        "q_double_dqn_bias", LESSON, "b",
        {"a": "the target network is a lagged copy of the online network, trained on the same "
              "data: their errors are correlated, so some overestimation remains",
         "c": "choosing with the online network and rating with the target network does "
              "reduce the bias (the simulation of the lecture measures by how much)",
         "d": "the double estimator can underestimate where true values differ, but it is "
              "not a mirror image of the max's bias; its point is a much smaller bias"}),
    multiple_choice(
        "q_deadly_triad", LESSON, "a",
        {"b": "replay memory and a target network are DQN's remedies for the instability, "
              "epsilon-greedy is its exploration: none of them is one of the three causes",
         "c": "Monte-Carlo returns do not bootstrap and on-policy data is the safe case: only "
              "one of the three ingredients is in this list",
         "d": "these are tuning choices; the triad is function approximation, bootstrapping "
              "and off-policy learning"}),
]


EXERCISES = [
    Exercise("dqn_target", LESSON, dqn_target, _call_dqn_target, _compare_dqn_target,
             _dqn_target_cases, _dqn_target_random),
    Exercise("double_dqn_target", LESSON, double_dqn_target, _call_double_dqn_target,
             _compare_double_dqn_target, _double_dqn_target_cases, _double_dqn_target_random),
    Exercise("epsilon_greedy_actions", LESSON, epsilon_greedy_actions, _call_epsilon_greedy,
             _compare_epsilon_greedy, _epsilon_greedy_cases, _epsilon_greedy_random),
    Exercise("sample_minibatch", LESSON, sample_minibatch, _call_sample_minibatch,
             _compare_sample_minibatch, _sample_minibatch_cases, _sample_minibatch_random),
    Exercise("dueling_q_values", LESSON, dueling_q_values, _call_dueling, _compare_dueling,
             _dueling_cases, _dueling_random),
    Exercise("dqn_loss", LESSON, dqn_loss, _call_dqn_loss, _compare_dqn_loss, _dqn_loss_cases,
             _dqn_loss_random),
    # The update calls the targets (and may call the loss) of the earlier exercises: a mistake
    # in one of them is charged there; what it only logs (its metrics) is a third.
    Exercise("dqn_update", LESSON, dqn_update, _call_dqn_update, _compare_dqn_update,
             _dqn_update_cases, _dqn_update_random, logged_share=1 / 3,
             graded_with=("dqn_target", "double_dqn_target", "dqn_loss")),
    *QUESTIONS,
]
