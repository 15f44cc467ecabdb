"""The algorithms the command line can train, and how to rebuild a trained agent."""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import json
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym

from rlcourse.algos.base import AlgorithmModule, action_space_kind, upgrade_checkpoint
from rlcourse.evaluation import ActFn


@dataclass(frozen=True)
class Algorithm:
    """An algorithm module (see ``rlcourse.algos.base.AlgorithmModule``) and its config class."""

    name: str
    module: str
    config_class: str

    def load(self) -> AlgorithmModule:
        """The algorithm's module (imported on first use, so the CLI starts fast), checked
        against the contract (``check_contract``) the first time."""
        return _load_checked(self.module, self.config_class)

    def config_type(self) -> type:
        """The hyperparameter dataclass."""
        return getattr(self.load(), self.config_class)

    def defaults_for(self, env_id: str) -> dict[str, Any]:
        """Tuned defaults for ``env_id`` (empty if the environment has none)."""
        return dict(self.load().DEFAULTS.get(env_id, {}))

    def action_spaces(self) -> tuple[str, ...]:
        """The kinds of action space it acts in (``"discrete"``, ``"box"``)."""
        return tuple(self.load().ACTION_SPACES)

    def train(self) -> Callable[..., Any]:
        """``train(config, progress=...) -> result`` with ``.log`` and ``.checkpoint()``."""
        return self.load().train


class ContractError(TypeError):
    """An algorithm module does not provide what ``rlcourse.algos.base.AlgorithmModule``
    names; the message says what is missing."""


def check_contract(module: Any, config_class: str) -> None:
    """Raise ``ContractError`` unless ``module`` satisfies ``AlgorithmModule``: a
    ``RunConfig`` subclass named ``config_class``; ``DEFAULTS`` mapping environment ids to
    settings that are fields of it; ``ACTION_SPACES`` of ``"discrete"`` and ``"box"``;
    ``train(config, progress, callbacks, ...)``; and
    ``act_fn_from_checkpoint(checkpoint, env_id, deterministic)``."""
    from rlcourse.training import RunConfig

    name = module.__name__
    problems = []
    config_type = getattr(module, config_class, None)
    if not (isinstance(config_type, type) and issubclass(config_type, RunConfig)
            and dataclasses.is_dataclass(config_type)):
        problems.append(f"{config_class} is not a dataclass deriving from RunConfig")
        fields: set[str] = set()
    else:
        fields = {f.name for f in dataclasses.fields(config_type)}
    defaults = getattr(module, "DEFAULTS", None)
    if not isinstance(defaults, dict) or not all(
            isinstance(env, str) and isinstance(settings, dict)
            for env, settings in defaults.items()):
        problems.append("DEFAULTS is not a dict of environment id -> settings dict")
    elif fields:
        for env_id, settings in defaults.items():
            unknown = sorted(set(settings) - fields)
            if unknown:
                problems.append(f"DEFAULTS[{env_id!r}] sets {unknown}, not settings of "
                                f"{config_class}")
    spaces = getattr(module, "ACTION_SPACES", None)
    if not (isinstance(spaces, tuple) and spaces and set(spaces) <= {"discrete", "box"}):
        problems.append("ACTION_SPACES is not a non-empty tuple of 'discrete' and 'box'")
    for function, leading in (("train", ["config", "progress", "callbacks"]),
                              ("act_fn_from_checkpoint",
                               ["checkpoint", "env_id", "deterministic"])):
        value = getattr(module, function, None)
        if not callable(value):
            problems.append(f"it has no function {function}")
            continue
        parameters = list(inspect.signature(value).parameters)
        if parameters[:len(leading)] != leading:
            problems.append(f"{function} takes ({', '.join(parameters)}), expected "
                            f"({', '.join(leading)}, ...)")
    if problems:
        raise ContractError(f"{name} is not an rlcourse algorithm module: "
                            + "; ".join(problems))


@functools.cache
def _load_checked(module_name: str, config_class: str) -> AlgorithmModule:
    module = importlib.import_module(module_name)
    check_contract(module, config_class)
    return cast(AlgorithmModule, module)  # check_contract checked it


ALGORITHMS: dict[str, Algorithm] = {
    "reinforce": Algorithm("reinforce", "rlcourse.algos.reinforce", "ReinforceConfig"),
    "dqn": Algorithm("dqn", "rlcourse.algos.dqn", "DQNConfig"),
    "a2c": Algorithm("a2c", "rlcourse.algos.a2c", "A2CConfig"),
    "actor-critic": Algorithm("actor-critic", "rlcourse.algos.actor_critic", "ActorCriticConfig"),
    "ppo": Algorithm("ppo", "rlcourse.algos.ppo", "PPOConfig"),
    "a3c": Algorithm("a3c", "rlcourse.algos.a3c", "A3CConfig"),
    "ddpg": Algorithm("ddpg", "rlcourse.algos.ddpg", "DDPGConfig"),
    "td3": Algorithm("td3", "rlcourse.algos.td3", "TD3Config"),
}


def check_action_space(algorithm: Algorithm, env_id: str, action_space: gym.Space) -> None:
    """Raise a one-line ``ValueError`` when ``algorithm`` cannot act in ``action_space``,
    naming the algorithms that can."""
    kind = action_space_kind(action_space)
    if kind in algorithm.action_spaces():
        return
    able = [name for name, other in ALGORITHMS.items() if kind in other.action_spaces()]
    described = {"discrete": "discrete", "box": "continuous (Box)"}.get(kind, kind)
    raise ValueError(f"{algorithm.name} cannot act in {env_id}: its actions are {described} "
                     f"({action_space}), and {algorithm.name} takes "
                     f"{' or '.join(algorithm.action_spaces())} actions; algorithms for "
                     f"{kind} actions: {', '.join(able) or 'none yet'}")


def get_algorithm(name: str) -> Algorithm:
    """The algorithm called ``name``; a clear error listing the valid names otherwise."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of: {', '.join(ALGORITHMS)}")
    return ALGORITHMS[name]


def parse_overrides(config_type: type, assignments: list[str]) -> dict[str, Any]:
    """Turn ``["alpha=0.01", "hidden_sizes=64,64"]`` into typed values for ``config_type``.

    Each key must be a field of the dataclass; each value must parse as that field's type
    (int, float, bool, str or list[int]). Errors list what is accepted.
    """
    hints = typing.get_type_hints(config_type)
    fields = {f.name: f for f in dataclasses.fields(config_type)}
    values: dict[str, Any] = {}
    for assignment in assignments:
        if "=" not in assignment:
            raise ValueError(f"--set takes key=value, got {assignment!r}")
        key, text = (part.strip() for part in assignment.split("=", 1))
        if key not in fields:
            accepted = ", ".join(f"{name} ({_type_name(hints[name])})" for name in fields)
            raise ValueError(f"unknown hyperparameter {key!r}; accepted: {accepted}")
        values[key] = _parse_value(key, text, hints[key])
    return values


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) is list:
        return "list[int], e.g. 64,64"
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _parse_value(key: str, text: str, hint: Any) -> Any:
    try:
        if hint is bool:
            lowered = text.lower()
            if lowered in {"1", "true", "yes", "on"}:
                return True
            if lowered in {"0", "false", "no", "off"}:
                return False
            raise ValueError
        if hint is int:
            try:
                return int(text)
            except ValueError:
                number = float(text)  # 1e5 for a step budget
                if not number.is_integer():
                    raise
                return int(number)
        if hint is float:
            return float(text)
        if hint is str:
            return text
        if typing.get_origin(hint) is list:
            if text.startswith("["):
                return [int(v) for v in json.loads(text)]
            return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        pass
    raise ValueError(f"{key} takes a value of type {_type_name(hint)}, got {text!r}")


def build_config(algorithm: Algorithm, env_id: str, overrides: dict[str, Any]) -> Any:
    """The dataclass default, then the environment's tuned defaults, then ``overrides``."""
    values = {"env_id": env_id, **algorithm.defaults_for(env_id), **overrides}
    config = algorithm.config_type()(**values)
    config.validate()
    return config


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """Rebuild the trained agent in a checkpoint as an ``act_fn`` for ``env_id``, with the
    ``act_fn_from_checkpoint`` of the algorithm that wrote it."""
    checkpoint = upgrade_checkpoint(checkpoint)
    algo = checkpoint.get("algo")
    if not isinstance(algo, str) or algo not in ALGORITHMS:
        raise ValueError(f"the checkpoint was written by an unknown algorithm {algo!r}; known: "
                         f"{', '.join(ALGORITHMS)}")
    return ALGORITHMS[algo].load().act_fn_from_checkpoint(checkpoint, env_id, deterministic)
