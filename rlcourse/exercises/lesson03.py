"""Exercises of lesson 03 (DQN): the DQN and Double DQN targets, epsilon-greedy on given random
draws, and a minibatch from the filled part of a replay memory.

Every reference is the package's own function, the one the trainer runs: ``dqn_target``,
``double_dqn_target`` and ``epsilon_greedy_actions`` from ``rlcourse.algos.dqn``, and
``sample_minibatch`` from ``rlcourse.replay``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcourse.algos.dqn import double_dqn_target, dqn_target, epsilon_greedy_actions
from rlcourse.exercises.spec import Case, Exercise, WrongOutput, compare_tensors, tensor_to_plain
from rlcourse.replay import sample_minibatch

LESSON = "03_dqn"
GAMMAS = [0.0, 0.5, 0.9, 0.99, 1.0]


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
              gamma: float | list, hint: str, truncated: list | None = None) -> Case:
    inputs = {"rewards": rewards, "next_q_values": next_q_values, "terminated": terminated,
              "gamma": gamma}
    if truncated is not None:
        inputs["truncated"] = truncated
    return Case(name, inputs, hint)


def _dqn_target_cases() -> list[Case]:
    return [
        _dqn_case("one transition, not terminated", [1.0], [[2.0, 5.0]], [False], 0.9,
                  "y = r + gamma * max_a Q(s', a) = 1 + 0.9 * 5"),
        _dqn_case("termination stops the bootstrap", [1.0, -1.0], [[2.0, 5.0], [3.0, 4.0]],
                  [False, True], 0.9,
                  "the second s' is terminal and worth 0: its target is its reward, -1"),
        _dqn_case("truncation does not stop the bootstrap", [0.5, 0.5],
                  [[1.0, 3.0, 2.0], [4.0, 0.0, -1.0]], [False, False], 0.99,
                  "the first transition hit the time limit (truncated, not terminated): s' is "
                  "an ordinary state, so y = 0.5 + 0.99 * 3 as for any other",
                  truncated=[True, False]),
        _dqn_case("gamma = 0", [2.0, 3.0], [[10.0, 1.0], [-4.0, 7.0]], [False, False], 0.0,
                  "with gamma = 0 the target is the reward alone"),
        _dqn_case("gamma = 1 and negative Q-values", [1.0, 0.0], [[-2.0, -3.0], [0.5, 0.25]],
                  [False, True], 1.0,
                  "with gamma = 1 nothing is discounted: y = 1 + max(-2, -3) = -1"),
        _dqn_case("a discount per transition (n-step: gamma^n)", [1.0, 1.0, 1.0],
                  [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]], [False, False, True],
                  [0.9, 0.81, 0.729],
                  "gamma may be a (B,) tensor (the trainer passes gamma^n for n-step "
                  "transitions): write the formula so that it broadcasts"),
        _dqn_case("a batch of four, three actions", [0.0, 1.0, -0.5, 2.0],
                  [[0.1, 0.4, 0.3], [2.0, -1.0, 0.0], [0.0, 0.0, 0.5], [1.5, 1.5, -3.0]],
                  [False, True, False, False], 0.5,
                  "one target per row: the max is over the actions (dim 1), not the batch",
                  truncated=[False, False, True, False]),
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
                               truncated=truncated))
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
                 gamma: float | list, hint: str, truncated: list | None = None) -> Case:
    inputs = {"rewards": rewards, "next_q_online": online, "next_q_target": target,
              "terminated": terminated, "gamma": gamma}
    if truncated is not None:
        inputs["truncated"] = truncated
    return Case(name, inputs, hint)


def _double_dqn_target_cases() -> list[Case]:
    return [
        _double_case("the networks disagree on the best action", [1.0], [[3.0, 1.0]],
                     [[2.0, 6.0]], [False], 0.9,
                     "the online network picks action 0 (3 > 1); the target network values it "
                     "at 2, so y = 1 + 0.9 * 2, not 1 + 0.9 * 6"),
        _double_case("the networks agree", [0.0, 1.0], [[1.0, 2.0], [0.0, 5.0]],
                     [[0.5, 1.5], [-1.0, 4.0]], [False, False], 0.5,
                     "when both pick the same action the target is the DQN one"),
        _double_case("termination stops the bootstrap", [1.0, 2.0], [[0.0, 1.0], [1.0, 0.0]],
                     [[3.0, 4.0], [5.0, 6.0]], [False, True], 0.9,
                     "the second s' is terminal: y = r = 2"),
        _double_case("truncation does not stop the bootstrap", [0.5, -0.5],
                     [[2.0, 0.0, 1.0], [0.0, 1.0, 3.0]], [[1.0, 7.0, 2.0], [4.0, 2.0, 1.0]],
                     [False, False], 0.99,
                     "the first transition was truncated by the time limit: it still "
                     "bootstraps, y = 0.5 + 0.99 * Q_target(s', 0)",
                     truncated=[True, False]),
        _double_case("gamma = 0", [2.0, -1.0], [[1.0, 0.0], [0.0, 1.0]],
                     [[9.0, 9.0], [9.0, 9.0]], [False, False], 0.0,
                     "with gamma = 0 the target is the reward alone"),
        _double_case("gamma = 1", [1.0, 1.0], [[0.2, 0.1], [-1.0, -2.0]],
                     [[-3.0, 5.0], [4.0, 8.0]], [False, False], 1.0,
                     "with gamma = 1: y = r + Q_target(s', argmax_a Q_online(s', a))"),
        _double_case("a discount per transition (n-step: gamma^n)", [1.0, 1.0],
                     [[0.0, 1.0], [1.0, 0.0]], [[2.0, 3.0], [4.0, 5.0]], [False, False],
                     [0.9, 0.729],
                     "gamma may be a (B,) tensor (gamma^n for n-step transitions): write the "
                     "formula so that it broadcasts"),
    ]


def _double_dqn_target_random(rng: np.random.Generator) -> list[Case]:
    return _random_target_cases(rng, _double_case, q_tables=2)


# --- epsilon_greedy_actions(q_values, epsilon, uniform, random_actions) -> actions ----------

def _call_epsilon_greedy(fn: Callable[..., Any], inputs: dict) -> dict:
    q_values = torch.tensor(inputs["q_values"], dtype=torch.float32)
    uniform = torch.tensor(inputs["uniform"], dtype=torch.float64)  # as rng.random draws them
    random_actions = torch.tensor(inputs["random_actions"], dtype=torch.int64)
    return tensor_to_plain(fn(q_values, inputs["epsilon"], uniform, random_actions),
                           "epsilon_greedy_actions(q_values, epsilon, uniform, random_actions)")


def _compare_epsilon_greedy(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected, got, label=lambda i: f"the action of state {i}")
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
        (greedy, "you never explored: take random_actions[i] where uniform[i] < epsilon"),
        (random_actions, "you always explored: act greedily where uniform[i] >= epsilon"),
        (np.where(explore, random_actions, last_of_ties),
         "with tied Q-values take the first maximal action (torch.argmax does), not the last"),
    ]
    return _diagnose(message, expected, got, mistakes)


def _greedy_case(name: str, q_values: list, epsilon: float, uniform: list,
                 random_actions: list, hint: str) -> Case:
    return Case(name, {"q_values": q_values, "epsilon": epsilon, "uniform": uniform,
                       "random_actions": random_actions}, hint)


def _epsilon_greedy_cases() -> list[Case]:
    return [
        _greedy_case("greedy when uniform >= epsilon", [[0.1, 0.7, 0.2]], 0.1, [0.5], [2],
                     "0.5 >= 0.1: no exploration, take argmax_a Q = action 1"),
        _greedy_case("explore when uniform < epsilon", [[0.1, 0.7, 0.2]], 0.1, [0.05], [2],
                     "0.05 < 0.1: explore, take the drawn random action 2"),
        _greedy_case("epsilon = 0 is greedy", [[1.0, 0.0], [0.0, 1.0]], 0.0, [0.0, 0.3],
                     [1, 0], "with epsilon = 0 every action is the argmax, even at uniform = 0"),
        _greedy_case("epsilon = 1 always explores", [[1.0, 0.0], [0.0, 1.0]], 1.0, [0.0, 0.99],
                     [1, 0], "every draw from [0, 1) is below 1: every action is the random one"),
        _greedy_case("uniform exactly epsilon is greedy", [[0.0, 2.0, 1.0]], 0.5, [0.5], [0],
                     "explore iff uniform < epsilon; 0.5 < 0.5 is false, so act greedily"),
        _greedy_case("ties take the first maximal action", [[3.0, 3.0, 1.0], [0.0, 2.0, 2.0]],
                     0.2, [0.9, 0.6], [2, 0],
                     "torch.argmax returns the first of tied maxima: actions 0 and 1"),
        _greedy_case("a batch of five states", [[0.0, 1.0], [2.0, -1.0], [0.5, 0.4],
                                                [-1.0, -0.5], [0.0, 0.1]], 0.3,
                     [0.1, 0.8, 0.29, 0.3, 0.95], [0, 1, 1, 0, 0],
                     "decide row by row: state i explores iff uniform[i] < epsilon"),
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
    slots, problem = [], None
    for k in range(rows):
        common = np.logical_and.reduce([m[k] for m in matches.values()])
        if common.any():
            slots.append(int(np.flatnonzero(common)[0]))
            continue
        slots.append(-1)
        if problem is None:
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
    return {"slots": slots, "problem": problem or coverage_problem, "counts": counts.tolist(),
            "draws": many}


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
    for slot, count in enumerate(counts[:size]):
        if not 0.7 * expected_count <= count <= 1.3 * expected_count:
            return (f"in {got['draws']} draws slot {slot} came up {count} times, about "
                    f"{expected_count:.0f} expected: sample every filled slot with the same "
                    "probability 1/size (uniformly, with replacement)")
    return None


def _memory(obs: list, actions: list, rewards: list, next_obs: list, terminated: list) -> dict:
    return {"obs": obs, "actions": actions, "rewards": rewards, "next_obs": next_obs,
            "terminated": terminated}


def _sample_case(name: str, memory: dict, size: int, batch_size: int, seed: int,
                 hint: str) -> Case:
    return Case(name, {"memory": memory, "size": size, "batch_size": batch_size,
                       "seed": seed}, hint)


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
                     "key"),
        _sample_case("partly filled: 3 of 8 slots hold transitions", _unfilled(_EIGHT_SLOTS, 3),
                     3, 5, 1,
                     "the arrays have 8 rows but only size = 3 are filled: draw j from "
                     "{0, 1, 2} only"),
        _sample_case("one transition stored, a batch of four", _unfilled(_EIGHT_SLOTS, 1), 1,
                     4, 2,
                     "sampling is with replacement: the one stored transition comes back "
                     "four times"),
        _sample_case("a full ring buffer that has wrapped around", _EIGHT_SLOTS, 8, 6, 3,
                     "once full, every slot holds a transition wherever the write position "
                     "is: draw from all 8"),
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


EXERCISES = [
    Exercise("dqn_target", LESSON, dqn_target, _call_dqn_target, _compare_dqn_target,
             _dqn_target_cases, _dqn_target_random),
    Exercise("double_dqn_target", LESSON, double_dqn_target, _call_double_dqn_target,
             _compare_double_dqn_target, _double_dqn_target_cases, _double_dqn_target_random),
    Exercise("epsilon_greedy_actions", LESSON, epsilon_greedy_actions, _call_epsilon_greedy,
             _compare_epsilon_greedy, _epsilon_greedy_cases, _epsilon_greedy_random),
    Exercise("sample_minibatch", LESSON, sample_minibatch, _call_sample_minibatch,
             _compare_sample_minibatch, _sample_minibatch_cases, _sample_minibatch_random),
]
