"""Exercises of lesson 00 (the RL loop): play episodes and say how each one ended, and
conceptual questions.

``play_episodes`` has no counterpart elsewhere in the package (the evaluation code runs many
episodes side by side and keeps only their returns), so its reference lives here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from rlcourse.exercises.questions import multiple_choice, numeric_answer
from rlcourse.exercises.spec import Case, Exercise, Plain, WrongOutput

LESSON = "00_rl_loop"
ANGLE, ANGULAR_VELOCITY = 2, 3


def play_episodes(env: gym.Env, policy: Callable[[np.ndarray], int], episodes: int,
                  seed: int) -> tuple[list[float], list[str]]:
    """Play ``episodes`` episodes, episode ``i`` from ``env.reset(seed=seed + i)``.

    Returns:
        the undiscounted return of each episode, and how each one ended: ``"terminated"``
        (the task ended it) or ``"truncated"`` (a time limit cut it).
    """
    returns, endings = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, terminated, truncated = 0.0, False, False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += float(reward)
        returns.append(total)
        endings.append("terminated" if terminated else "truncated")
    return returns, endings


class SteppedPastTheEnd(Exception):
    """``step`` was called on an episode that had already ended."""


_GAMMAS = (0.9, 0.95, 0.99, 0.999)
"""Discounts a student might have used by mistake: the trace keeps each one's return."""


class _Referee(gym.Wrapper):
    """Raises ``SteppedPastTheEnd`` when an ended episode is stepped again without a reset, and
    keeps a trace of every episode played (its reset seed, rewards and last flags), for the
    diagnosis."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.ended: str | None = None
        self.steps = 0
        self.episodes: list[dict[str, Any]] = []
        self.last_obs: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> Any:
        self.ended, self.steps = None, 0
        seed = kwargs.get("seed")
        self.episodes.append({"seed": "none" if seed is None else str(int(seed)),
                              "rewards": [], "terminated": False, "truncated": False,
                              "stale": False})
        obs, info = self.env.reset(**kwargs)
        self.last_obs = np.array(obs, dtype=float)
        return obs, info

    def step(self, action: Any) -> Any:
        if self.ended is not None:
            raise SteppedPastTheEnd(self.ended)
        result = self.env.step(action)
        self.steps += 1
        obs, reward, terminated, truncated, _ = result
        self.last_obs = np.array(obs, dtype=float)
        if self.episodes:
            episode = self.episodes[-1]
            episode["rewards"].append(float(reward))
            episode["terminated"], episode["truncated"] = bool(terminated), bool(truncated)
        if terminated or truncated:
            self.ended = (f"terminated at step {self.steps}" if terminated
                          else f"truncated by the time limit at step {self.steps}")
        return result

    def saw(self, obs: Any) -> None:
        """The policy was called on ``obs``: note it when it is not the latest observation."""
        try:
            latest = self.last_obs is None or np.allclose(np.asarray(obs, dtype=float),
                                                          self.last_obs)
        except (TypeError, ValueError):
            latest = True  # an observation the check cannot read: no diagnosis from it
        if not latest and self.episodes:
            self.episodes[-1]["stale"] = True

    def trace(self, episodes: int) -> list[dict[str, Plain]]:
        """One entry per episode played (a reset followed by steps), ``episodes`` of them, of
        a fixed layout (the grader compares layouts)."""
        played = [e for e in self.episodes if e["rewards"]][:episodes]
        played += [{"seed": "none", "rewards": [], "terminated": False, "truncated": False,
                    "stale": False}] * (episodes - len(played))
        return [{"seed": e["seed"], "steps": len(e["rewards"]),
                 "without_last": float(sum(e["rewards"][:-1])),
                 "discounted": [float(sum(g**t * r for t, r in enumerate(e["rewards"])))
                                for g in _GAMMAS],
                 "terminated": e["terminated"], "truncated": e["truncated"],
                 "stale": e["stale"]} for e in played]


class _VariedRewards(gym.Wrapper):
    """CartPole paying ``0.5 + 10 |pole angle|`` per step instead of 1, so that a return is
    not an episode's length."""

    def step(self, action: Any) -> Any:
        obs, _, terminated, truncated, info = self.env.step(action)
        return (obs, round(0.5 + 10.0 * abs(float(obs[ANGLE])), 4), terminated, truncated,
                info)


def _make_policy(kind: str, seed: int) -> Callable[[np.ndarray], int]:
    rng = np.random.default_rng(seed)

    def policy(obs: np.ndarray) -> int:
        obs = np.asarray(obs, dtype=float)
        if kind == "always left":
            return 0
        if kind == "lean and turn":
            return int(obs[ANGLE] + obs[ANGULAR_VELOCITY] > 0)
        return int(rng.integers(0, 2))  # "random"

    return policy


def _call_play_episodes(fn: Callable[..., Any], inputs: dict) -> dict:
    env: gym.Env = gym.make("CartPole-v1", max_episode_steps=inputs["time_limit"])
    if inputs.get("rewards") == "varied":
        env = _VariedRewards(env)
    referee = _Referee(env)
    act = _make_policy(inputs["policy"], inputs["seed"])

    def policy(obs: np.ndarray) -> int:
        referee.saw(obs)
        return act(obs)

    try:
        result = fn(referee, policy, inputs["episodes"], inputs["seed"])
    except SteppedPastTheEnd as error:
        raise WrongOutput(f"you called env.step() after the episode had ended ({error}): "
                          "an episode is over when terminated OR truncated is True; stop "
                          "there and reset for the next one") from None
    finally:
        referee.close()
    if not isinstance(result, (tuple, list)) or len(result) != 2:
        raise WrongOutput("play_episodes(...) should return (returns, endings), got "
                          f"{type(result).__name__}")
    returns, endings = result
    try:
        returns = [float(x) for x in returns]
    except (TypeError, ValueError):
        raise WrongOutput("returns should be a list of numbers, one per episode") from None
    endings = list(endings) if isinstance(endings, (list, tuple)) else endings
    if not isinstance(endings, list) or not all(e in ("terminated", "truncated")
                                               for e in endings):
        raise WrongOutput('endings should be a list of "terminated" or "truncated", one per '
                          "episode")
    if len(returns) != inputs["episodes"] or len(endings) != inputs["episodes"]:
        raise WrongOutput(f"return one return and one ending for each of the "
                          f"{inputs['episodes']} episodes, got {len(returns)} and "
                          f"{len(endings)}")
    return {"returns": returns, "endings": endings,
            "trace": referee.trace(inputs["episodes"])}


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-6 * max(1.0, abs(a))


def _seed_mistake(case: Case, got: dict) -> str | None:
    """How the episodes were reset, when not from ``seed + i``."""
    seed = case.inputs["seed"]
    seeds = [t["seed"] for t in got["trace"]]
    for i, used in enumerate(seeds):
        if used == str(seed + i):
            continue
        if used == "none":
            return (f"episode {i} started from env.reset() without a seed: reset with the seed "
                    f"seed + i, env.reset(seed={seed + i}) here, so that the episodes are the "
                    "ones the check expects")
        if len(set(seeds)) == 1 and len(seeds) > 1:
            return (f"every episode started from env.reset(seed={used}): start episode i from "
                    "env.reset(seed=seed + i), not from the same seed")
        return (f"episode {i} started from env.reset(seed={used}): start episode i from "
                f"env.reset(seed=seed + i) = env.reset(seed={seed + i})")
    return None


def _return_mistake(case: Case, i: int, want: float, have: float, played: dict) -> str:
    message = f"the return of episode {i} should be {want:g}, you returned {have:g}"
    if played["stale"]:
        return (f"{message}: the policy was called on an older observation; call it once per "
                "step on the latest one, obs from the last env.step()")
    if _close(have, played["steps"]) and not _close(want, played["steps"]):
        return (f"{message}: that is the number of steps, {played['steps']}; the return adds up "
                "the rewards, which here are not all 1")
    if _close(have, played["without_last"]):
        return f"{message}: count the reward of the last step too"
    for gamma, discounted in zip(_GAMMAS, played["discounted"], strict=True):
        if _close(have, discounted):
            return (f"{message}: that is the return discounted with gamma = {gamma}; the "
                    "exercise asks for the undiscounted return, the plain sum of the rewards")
    return (f"{message}: start episode i from env.reset(seed=seed + i), call the policy once "
            "per step on the latest observation, and add up every reward")


def _compare_play_episodes(case: Case, expected: dict, got: dict) -> str | None:
    wrong_return = next(((i, w, h) for i, (w, h) in enumerate(
        zip(expected["returns"], got["returns"], strict=True)) if not _close(w, h)), None)
    wrong_ending = next(((i, w, h) for i, (w, h) in enumerate(
        zip(expected["endings"], got["endings"], strict=True)) if w != h), None)
    if wrong_return is None and wrong_ending is None:
        return None
    seeding = _seed_mistake(case, got)
    if wrong_return is not None:
        i, w, h = wrong_return
        if seeding is not None:
            return f"the return of episode {i} should be {w:g}, you returned {h:g}: {seeding}"
        return _return_mistake(case, i, w, h, got["trace"][i])
    assert wrong_ending is not None
    i, w, h = wrong_ending
    if seeding is not None:
        return f"episode {i} should be {w!r}, you said {h!r}: {seeding}"
    played = got["trace"][i]
    if w == "truncated":
        return (f"episode {i} was cut by the time limit of {case.inputs['time_limit']} "
                f"steps (truncated, with terminated False), you said {h!r}: the pole "
                "was still up, only the clock ran out")
    if played["terminated"] and played["truncated"]:
        return (f"episode {i} ended with terminated and truncated both True (the pole fell "
                f"on the last step the time limit of {case.inputs['time_limit']} allowed), you "
                "said 'truncated': the task ended it, so terminated takes precedence, "
                "\"terminated\"")
    return (f"episode {i} terminated (the pole fell or the cart left the track), you "
            f"said {h!r}: look at the terminated flag of the last step")


def _episodes_case(name: str, policy: str, time_limit: int, episodes: int, seed: int,
                   group: str, rewards: str = "cartpole", hint: str = "") -> Case:
    inputs: dict[str, Plain] = {"policy": policy, "time_limit": time_limit,
                                "episodes": episodes, "seed": seed}
    if rewards != "cartpole":
        inputs["rewards"] = rewards
    return Case(name, inputs, hint, group)


def _play_episodes_cases() -> list[Case]:
    return [
        _episodes_case("always left: every episode terminates", "always left", 500, 3, 0,
                       "terminated episodes"),
        _episodes_case("lean and turn with a time limit of 30 steps", "lean and turn", 30, 3, 0,
                       "truncated by the time limit"),
        _episodes_case("random actions, a time limit of 12: some episodes are truncated",
                       "random", 12, 6, 4, "truncated by the time limit"),
        _episodes_case("lean and turn, the real limit of 500 steps", "lean and turn", 500, 4, 0,
                       "truncated by the time limit"),
        _episodes_case("one episode", "random", 500, 1, 7, "one episode"),
        _episodes_case("rewards other than 1: 0.5 + 10 |pole angle| per step", "lean and turn",
                       40, 3, 2, "rewards other than 1", "varied",
                       "the return is the sum of the rewards env.step() gives, whatever they "
                       "are: not the number of steps"),
        _episodes_case("rewards other than 1, episodes that terminate", "random", 500, 3, 5,
                       "rewards other than 1", "varied"),
        _episodes_case("terminated and truncated both set: the pole falls at the time limit",
                       "always left", 9, 1, 2, "terminated and truncated together",
                       hint="when both flags are True, the task ended the episode: "
                            "terminated takes precedence"),
    ]


def _play_episodes_random(rng: np.random.Generator) -> list[Case]:
    return [_episodes_case(f"random case {n + 1}",
                           str(rng.choice(["always left", "lean and turn", "random"])),
                           int(rng.choice([10, 20, 60, 500])), int(rng.integers(1, 6)),
                           int(rng.integers(0, 10_000)), "random cases",
                           str(rng.choice(["cartpole", "varied"])))
            for n in range(4)]


QUESTIONS = [
    multiple_choice(
        "q_truncated_target", LESSON, "b",
        {"a": "r alone says the future is empty, which is true only after termination; the "
              "pole is still up and would keep earning rewards",
         "c": "the last step still earned its reward r, and the state after it still has a "
              "value",
         "d": "500 is the return of the whole episode, not the target of its last step"}),
    numeric_answer(
        "q_discounted_return", LESSON, 0.25, 1e-3,
        "G_0 = r_0 + gamma r_1 + gamma^2 r_2",
        {1.0: "that is the undiscounted sum (gamma = 1)",
         0.5: "the reward of step 2 is discounted twice, by gamma^2, not once",
         0.125: "the reward of step 2 is discounted by gamma^2, not gamma^3: the reward of "
                "step 0 has weight gamma^0 = 1"}),
    multiple_choice(
        "q_stochastic_policy", LESSON, "b",
        {"a": "1[angle > 0] gives one action for each state: deterministic",
         "c": "always pushing left is deterministic, and it ignores the state",
         "d": "the greedy action argmax_a Q(s, a) is one action per state: deterministic"}),
    numeric_answer(
        "q_return_bound", LESSON, 100.0, 0.5,
        "sum the geometric series 1 + gamma + gamma^2 + ...",
        {99.0: "the series starts with gamma^0 = 1: its sum is 1 / (1 - gamma)",
         500.0: "that is the undiscounted return of a 500-step episode; with gamma < 1 the "
                "sum of an endless stream of rewards of 1 is 1 / (1 - gamma)",
         1.0: "that is the largest single reward; the return adds up all discounted rewards"}),
]


EXERCISES = [
    Exercise("play_episodes", LESSON, play_episodes, _call_play_episodes,
             _compare_play_episodes, _play_episodes_cases, _play_episodes_random),
    *QUESTIONS,
]
