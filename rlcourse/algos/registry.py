"""The algorithms the command line can train, and how to rebuild a trained agent."""

from __future__ import annotations

import dataclasses
import importlib
import json
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from rlcourse.evaluation import ActFn, policy_act_fn
from rlcourse.networks import build_policy


@dataclass(frozen=True)
class Algorithm:
    """An algorithm module: its config dataclass, per-environment defaults and ``train``."""

    name: str
    module: str
    config_class: str

    def load(self) -> Any:
        """The algorithm's module (imported on first use, so the CLI starts fast)."""
        return importlib.import_module(self.module)

    def config_type(self) -> type:
        """The hyperparameter dataclass."""
        return getattr(self.load(), self.config_class)

    def defaults_for(self, env_id: str) -> dict[str, Any]:
        """Tuned defaults for ``env_id`` (empty if the environment has none)."""
        return dict(getattr(self.load(), "DEFAULTS", {}).get(env_id, {}))

    def train(self) -> Callable[..., Any]:
        """``train(config, progress=...) -> result`` with ``.log`` and ``.checkpoint()``."""
        return self.load().train


ALGORITHMS: dict[str, Algorithm] = {
    "reinforce": Algorithm("reinforce", "rlcourse.algos.reinforce", "ReinforceConfig"),
    "dqn": Algorithm("dqn", "rlcourse.algos.dqn", "DQNConfig"),
}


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
    """Rebuild the trained agent in a checkpoint as an ``act_fn`` for ``env_id``.

    An algorithm module may define its own ``act_fn_from_checkpoint(checkpoint, env_id,
    deterministic)`` (a Q-network, say); otherwise the checkpoint must hold a policy network.
    """
    algo = checkpoint.get("algo")
    if isinstance(algo, str) and algo in ALGORITHMS:
        own = getattr(ALGORITHMS[algo].load(), "act_fn_from_checkpoint", None)
        if own is not None:
            return own(checkpoint, env_id, deterministic)
    if "policy_spec" not in checkpoint or "policy_state" not in checkpoint:
        raise ValueError("the checkpoint holds no policy (expected keys policy_spec, "
                         f"policy_state; found {sorted(checkpoint)})")
    policy = build_policy(checkpoint["policy_spec"])
    policy.load_state_dict(checkpoint["policy_state"])
    policy.eval()
    env = gym.make(env_id)
    try:
        return policy_act_fn(policy, env.observation_space, env.action_space, deterministic)
    finally:
        env.close()
