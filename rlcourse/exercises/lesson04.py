"""Exercises of lesson 04 (n-step TD): the n-step return, tabular n-step TD prediction over
episodes that terminate or are truncated (Sutton & Barto, section 7.1), and four conceptual
questions."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcourse.envs.random_walk import NUM_STATES, sample_walks
from rlcourse.exercises.questions import multiple_choice
from rlcourse.exercises.spec import Case, Exercise, WrongOutput, compare_tensors, tensor_to_plain
from rlcourse.td import n_step_return, n_step_td_prediction

LESSON = "04_n_step_td"


# --- n_step_return(rewards, next_value, gamma, terminated) -> G ----------------------------------

def _call_n_step_return(fn: Callable[..., Any], inputs: dict) -> dict:
    """The return ``G``, and ``flag``: "reversed" when ``fn`` with every terminated flag
    flipped gives the right answer and vice versa (on one window that mistake looks like
    never, or always, bootstrapping: the probe tells them apart)."""
    rewards = torch.tensor(inputs["rewards"], dtype=torch.float32)
    next_value = torch.tensor(inputs["next_value"], dtype=torch.float32)
    terminated = torch.tensor(inputs["terminated"], dtype=torch.bool)
    got = tensor_to_plain(fn(rewards.clone(), next_value.clone(), inputs["gamma"], terminated),
                          "n_step_return(rewards, next_value, gamma, terminated)")
    flag = ""
    try:
        flipped = fn(rewards.clone(), next_value.clone(), inputs["gamma"], ~terminated)
        right, right_flipped = (n_step_return(rewards, next_value, inputs["gamma"], t)
                                for t in (terminated, ~terminated))
        have, have_flipped = (torch.as_tensor(v, dtype=torch.float64).detach().reshape(-1)
                              for v in (got["values"], flipped))
        if (not torch.allclose(right, right_flipped)
                and have.shape == have_flipped.shape == right.reshape(-1).shape
                and torch.allclose(have, right_flipped.double().reshape(-1), atol=1e-4)
                and torch.allclose(have_flipped, right.double().reshape(-1), atol=1e-4)):
            flag = "reversed"
    except Exception:  # noqa: BLE001  (only a probe for the diagnosis)
        flag = ""
    return {"G": got, "flag": flag}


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
        (total(0, rewards.shape[0], alive),
         "the bootstrap is discounted by gamma^len(rewards), but len() counts the windows of "
         "a batch (the first axis): the window length h is rewards.shape[-1]"),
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
         "the first reward is discounted: r_t counts fully, r_{t+k} gets gamma^k"),
        (total(0, window + 1, alive),
         "the bootstrap term is discounted by gamma^(n+1): after n rewards it is gamma^n"),
        (rewards.sum(-1) + np.where(alive, gamma**window * next_value, 0.0),
         "the rewards are not discounted: r_{t+k} gets gamma^k"),
        ((rewards * gamma ** (window - 1 - powers)).sum(-1)
         + np.where(alive, gamma**window * next_value, 0.0),
         "the discounts run backwards: the first reward r_t gets gamma^0 = 1 and the last, "
         "r_{t+h-1}, gets gamma^(h-1)"),
    ]


def _compare_n_step_return(case: Case, expected: dict, got: dict) -> str | None:
    flag = got["flag"]
    expected, got = expected["G"], got["G"]

    def label(i: int) -> str:
        return "G" if not expected["shape"] else f"G of window {i}"

    message = compare_tensors(expected, got, label=label)
    if message is not None and got["shape"] == [] and expected["shape"]:
        return (f"{message} (you added up the windows too: one return per window, summed "
                "along the last axis only)")
    if message is None or got["shape"] != expected["shape"]:
        return message
    if flag == "reversed":
        return (f"{message} (the terminated flag is the wrong way round: with every flag "
                "flipped your function gives the right returns; bootstrap where the window "
                "did NOT terminate, drop the bootstrap where it did)")
    want = np.asarray(expected["values"], dtype=float)
    have = np.asarray(got["values"], dtype=float)
    for wrong, explanation in _typical_mistakes(case.inputs):
        # Only a diagnosis when the slip changes the answer here and explains it completely.
        if not np.allclose(wrong, want, atol=1e-4) and np.allclose(wrong, have, atol=1e-4):
            return f"{message} ({explanation})"
    return message


def _case(name: str, rewards: list, next_value: Any, gamma: float, terminated: Any,
          hint: str, group: str = "") -> Case:
    return Case(name, {"rewards": rewards, "next_value": next_value, "gamma": gamma,
                       "terminated": terminated}, hint, group)


def _n_step_return_cases() -> list[Case]:
    return [
        _case("n = 1 is the TD(0) target", [0.5], 2.0, 0.9, False,
              "one reward and the discounted next value: r_t + gamma V(s_{t+1})",
              "n = 1"),
        _case("three rewards, then bootstrap", [1.0, 0.0, 2.0], 8.0, 0.5, False,
              "1 + 0.5 * 0 + 0.25 * 2 + 0.125 * 8: the bootstrap gets gamma^n with n = 3",
              "n rewards, then bootstrap"),
        _case("termination inside the window", [1.0, 1.0], 10.0, 0.9, True,
              "the episode ended: the next state is terminal and worth 0, so G = 1 + 0.9",
              "termination inside the window"),
        _case("truncation still bootstraps", [1.0, 1.0], 10.0, 0.9, False,
              "a time limit is not a terminal state: G = 1 + 0.9 + 0.81 * 10",
              "truncation"),
        _case("n >= T is the Monte-Carlo return", [0.0, 0.0, 0.0, 1.0], 0.7, 0.9, True,
              "the window holds the whole rest of the episode: G = 0.9^3 * 1, no bootstrap",
              "n larger than the episode"),
        _case("gamma = 0", [3.0, 5.0], 7.0, 0.0, False,
              "with gamma = 0 only the first reward counts (gamma^0 = 1)",
              "gamma 0 and 1"),
        _case("gamma = 1", [1.0, 2.0, 3.0], 4.0, 1.0, False,
              "with gamma = 1 the return is the plain sum of the rewards plus the next value",
              "gamma 0 and 1"),
        _case("a batch of two windows", [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], [0.5, 0.3], 1.0,
              [False, True],
              "one return per row: sum along the last axis, terminated is one flag per row",
              "batch shapes"),
        _case("a batch of four discounted windows of two rewards",
              [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.0, 0.0]], [1.0, 2.0, -1.0, 3.0], 0.9,
              [False, True, False, False],
              "h is the number of rewards in a window, rewards.shape[-1] = 2, not the number of "
              "windows (len(rewards) = 4)",
              "batch shapes"),
        _case("a batch of one-step windows", [[1.0], [2.0]], [4.0, -4.0], 0.5, [False, False],
              "each row is a TD(0) target: r_t + 0.5 V(s_{t+1})",
              "n = 1"),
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
            (rng.random(batch) < 0.5).tolist(), "", "random cases"))
    return cases


# --- n_step_td_prediction(values, episodes, n, alpha, gamma) -> values ---------------------------

def _episodes(inputs: dict) -> list[tuple[list[int], list[float], bool, bool]]:
    return [(list(e["states"]), list(e["rewards"]), bool(e["terminated"]), bool(e["truncated"]))
            for e in inputs["episodes"]]


def _call_n_step_td_prediction(fn: Callable[..., Any], inputs: dict) -> dict:
    values = torch.tensor(inputs["values"], dtype=torch.float64)
    result = fn(values, _episodes(inputs), inputs["n"], inputs["alpha"], inputs["gamma"])
    if result is None:
        raise WrongOutput("n_step_td_prediction returned None: return the value table "
                          "(updating it in place is fine, but return it too)")
    return tensor_to_plain(result, "n_step_td_prediction(values, episodes, n, alpha, gamma)")


def _td_variant(inputs: dict, mistake: str | None = None) -> np.ndarray:
    """The book's algorithm in plain Python, or with one typical slip (for the diagnosis)."""
    values = np.array(inputs["values"], dtype=float)
    n, alpha, gamma = inputs["n"], inputs["alpha"], inputs["gamma"]
    for states, rewards, terminated, truncated in _episodes(inputs):
        length = len(rewards)
        start = values.copy()
        ends_terminal = terminated
        if mistake == "truncation_as_termination":
            ends_terminal = terminated or truncated
        elif mistake == "truncated_wins":
            ends_terminal = terminated and not truncated
        last = max(length - n + 1, 0) if mistake == "no_tail" else length
        for tau in range(last):
            end = min(tau + n, length)
            read = start if mistake == "stale" else values
            first = tau + 1 if mistake == "reward_offset" else tau
            target = sum(gamma ** (k - first) * rewards[k]
                         for k in range(first, min(end + (first - tau), length)))
            if not (end == length and ends_terminal) or mistake == "bootstrap_terminal":
                power = n if mistake == "full_power" else end - tau
                target += gamma**power * read[states[end]]
            values[states[tau]] += alpha * (target - values[states[tau]])
    return values


_TD_MISTAKES = {
    "truncation_as_termination":
        "an episode that was truncated (stopped by a time limit) did not reach a terminal "
        "state: its last windows bootstrap from V(s_T), the value of the state it stopped in",
    "truncated_wins":
        "when terminated and truncated are both set, the episode did reach a terminal state: "
        "terminated wins and nothing is bootstrapped",
    "no_tail":
        "the last n - 1 states of the episode were never updated: after the episode ends, "
        "keep going until u = T - 1, with windows cut short at T",
    "bootstrap_terminal":
        "you bootstrapped from a terminal state's table entry: after termination nothing is "
        "bootstrapped (that entry is never read, whatever it holds)",
    "stale":
        "every target read the values from the start of the episode: the algorithm is "
        "online, so a target reads values already updated earlier in the same episode",
    "full_power":
        "a window cut short by the end of a truncated episode holds only T - u rewards: "
        "its bootstrap is discounted by gamma^(T - u), not gamma^n",
    "reward_offset":
        "rewards[k] is r_k, the reward of step k: the window of step u is rewards[u:u + n], "
        "which starts with r_u",
}


def _compare_n_step_td_prediction(case: Case, expected: dict, got: dict) -> str | None:
    message = compare_tensors(expected, got, label=lambda i: f"V({i})")
    if message is None or got["shape"] != expected["shape"]:
        return message
    want = np.asarray(expected["values"], dtype=float)
    have = np.asarray(got["values"], dtype=float)
    for mistake, explanation in _TD_MISTAKES.items():
        wrong = _td_variant(case.inputs, mistake)
        if not np.allclose(wrong, want, atol=1e-4) and np.allclose(wrong, have, atol=1e-4):
            return f"{message} ({explanation})"
    return message


def _episode(states: list[int], rewards: list[float], terminated: bool,
             truncated: bool = False) -> dict:
    return {"states": states, "rewards": rewards, "terminated": terminated,
            "truncated": truncated}


def _td_case(name: str, values: list[float], episodes: list[dict], n: int, alpha: float,
             gamma: float, hint: str, group: str = "") -> Case:
    return Case(name, {"values": values, "episodes": episodes, "n": n, "alpha": alpha,
                       "gamma": gamma}, hint, group)


# Tables of 7 entries: cells 1 .. 5 of a five-cell walk, 0 and 6 its terminal ends.
_RAMP = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.0]


def _n_step_td_prediction_cases() -> list[Case]:
    return [
        _td_case("one step into a terminal state, n = 1", _RAMP, [_episode([5, 6], [1.0], True)],
                 1, 0.5, 1.0, "G_{0:1} = r_0 = 1 (the next state is terminal): "
                 "V(5) = 0.5 + 0.5 (1 - 0.5)", "n = 1"),
        _td_case("n = 1 is TD(0) along an episode", _RAMP,
                 [_episode([3, 4, 5, 6], [0.0, 0.0, 1.0], True)], 1, 0.5, 1.0,
                 "each state moves towards r_u + gamma V(s_{u+1}), in order of u", "n = 1"),
        _td_case("n = 2: the states near the end are updated after it", _RAMP,
                 [_episode([3, 2, 1, 0], [0.0, 0.0, -1.0], True)], 2, 0.5, 0.9,
                 "u runs from 0 to T - 1 = 2; the window of u = 2 holds only r_2 = -1",
                 "the updates after the episode ends"),
        _td_case("a truncated episode bootstraps from the state it stopped in", _RAMP,
                 [_episode([3, 4, 5], [0.0, 0.0], False, True)], 2, 0.5, 0.9,
                 "a time limit, not a terminal state: G_{0:2} = 0.81 V(5), and the window of "
                 "u = 1 is cut short: G = 0 + 0.9 V(5)", "truncation"),
        _td_case("a one-step truncated episode", _RAMP,
                 [_episode([3, 4], [0.5], False, True)], 3, 0.5, 0.9,
                 "the only window holds one reward and bootstraps with gamma^1: 0.5 + 0.9 V(4)",
                 "truncation"),
        _td_case("a terminal state's entry is never read", [5.0, 0.0, 0.2, 0.0, 0.0, 0.0, 5.0],
                 [_episode([2, 1, 0], [0.0, -1.0], True)], 4, 0.5, 1.0,
                 "the episode terminated in cell 0: both windows are Monte-Carlo returns, "
                 "whatever the table holds for cell 0", "termination inside the window"),
        _td_case("terminated and truncated both set", [5.0, 0.0, 0.0, 0.0, 0.3, 0.0, 5.0],
                 [_episode([4, 5, 6], [0.0, 1.0], True, True)], 3, 0.5, 1.0,
                 "the last step reached a terminal state (the time limit struck at the same "
                 "moment): no bootstrap", "terminated and truncated both set"),
        _td_case("a later target reads a value updated earlier", [0.0, 0.0, 0.0, 0.5, 0.0, 0.0,
                                                                  0.0],
                 [_episode([3, 4, 3, 4, 5, 6], [0.0, 0.0, 0.0, 0.0, 1.0], True)], 1, 0.5, 1.0,
                 "update V(s_u) before computing the next target: u = 1 bootstraps from "
                 "V(3) as updated at u = 0", "online updates"),
        _td_case("gamma = 0: only the first reward counts", _RAMP,
                 [_episode([1, 2, 3], [2.0, 3.0], False, True)], 2, 1.0, 0.0,
                 "with gamma = 0 and alpha = 1 each state takes its next reward: V(1) = 2, "
                 "V(2) = 3", "gamma 0 and 1"),
        _td_case("n longer than the episode: Monte Carlo", _RAMP,
                 [_episode([3, 4, 5, 6], [0.0, 0.0, 1.0], True)], 10, 1.0, 1.0,
                 "every window reaches the terminal state: with alpha = 1 each visited state "
                 "takes the return 1", "n larger than the episode"),
        _td_case("two episodes, the second starts from the first's values", _RAMP,
                 [_episode([3, 2, 1, 0], [0.0, 0.0, -1.0], True),
                  _episode([3, 4, 5], [0.0, 0.0], False, True)], 2, 0.5, 0.9,
                 "learn from the episodes in order, with one value table", "several episodes"),
    ]


def _n_step_td_prediction_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        count = int(rng.integers(1, 4))
        walks = sample_walks(count, np.random.default_rng(int(rng.integers(0, 2**31))))
        episodes = []
        for r in range(count):
            length = int(walks.lengths[r])
            cut = min(length, int(rng.integers(1, 60)))
            episodes.append(_episode(walks.states[:cut + 1, r].tolist(),
                                     walks.rewards[:cut, r].tolist(), cut == length,
                                     cut < length or bool(rng.random() < 0.2)))
        n = int(rng.choice([1, 2, 3, 4, 8, 16, 64]))
        cases.append(_td_case(
            f"{count} random walk episode(s), n = {n}",
            np.round(rng.normal(scale=0.3, size=NUM_STATES + 2), 3).tolist(), episodes, n,
            float(np.round(rng.uniform(0.05, 1.0), 3)),
            float(rng.choice([0.0, 0.5, 0.9, 1.0])), "", "random cases"))
    return cases


# --- conceptual questions ------------------------------------------------------------------------

QUESTIONS = [
    multiple_choice(
        "q_unbiased_target", LESSON, "c",
        {"a": "the TD(0) target trusts V(s_{t+1}): its mean is off by gamma times the error "
              "of V there, so it is biased while V is wrong",
         "b": "G_{t:t+4} still bootstraps from V(s_{t+4}) whenever the episode lasts longer "
              "than 4 more steps, so it inherits the error of V there",
         "d": "a time limit drops every reward after it: without bootstrapping from the state "
              "it stopped in, the target is biased (truncation treated as termination)"}),
    multiple_choice(
        "q_truncated_window", LESSON, "b",
        {"a": "that treats the time limit as a terminal state: cell 15 has a value, and the "
              "window must bootstrap from it",
         "c": "there is no s_{T+2}: the episode stopped at T, so the window is cut short at T "
              "and bootstraps from s_T",
         "d": "the rewards after T were never observed: a window cannot use them"}),
    multiple_choice(
        "q_error_reduction", LESSON, "b",
        {"a": "the property bounds the worst case over all states; the bias at one state is "
              "not gamma^n times the error at that state (in the lesson's table it stayed the "
              "same from n = 1 to n = 4)",
         "c": "the property is about the expected n-step return, not its variance, which in "
              "fact grows with n",
         "d": "with gamma = 1 the bound does not shrink at all, and the bias at a single state "
              "need not fall as n grows"}),
    multiple_choice(
        "q_best_n_large_alpha", LESSON, "b",
        {"a": "the opposite: with a large step every single target moves V a lot, so the "
              "noisy long returns do worse",
         "c": "n = 4 is best only around alpha = 0.3 to 0.5: above it n = 2 and then n = 1 "
              "win, below it larger n",
         "d": "the curves do not meet at large alpha: the large-n curves are far above the "
              "small-n ones there"}),
]


EXERCISES = [
    Exercise("n_step_return", LESSON, n_step_return, _call_n_step_return,
             _compare_n_step_return, _n_step_return_cases, _n_step_return_random),
    # A learner that calls the student's n_step_return is graded with the reference one: a
    # mistake in the n-step return is charged on its own exercise, once.
    Exercise("n_step_td_prediction", LESSON, n_step_td_prediction, _call_n_step_td_prediction,
             _compare_n_step_td_prediction, _n_step_td_prediction_cases,
             _n_step_td_prediction_random, graded_with=("n_step_return",)),
    *QUESTIONS,
]
