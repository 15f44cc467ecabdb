"""The contract between the command line and an algorithm module, and the checkpoint shape.

An algorithm module (``rlcourse/algos/NAME.py``) provides (``AlgorithmModule`` below;
``rlcourse.algos.registry.check_contract`` checks it when the registry first loads the module):

* a config dataclass deriving from ``rlcourse.training.RunConfig`` (so every algorithm takes
  the same common settings: env id, seed, budget, evaluation, ``stop_return``, threads,
  ``init_from``), with ``validate()``;
* ``DEFAULTS``: tuned settings per environment id (anything not listed keeps the default);
* ``ACTION_SPACES``: the kinds of action space it can act in (``"discrete"``, ``"box"``);
* ``train(config, progress=None, callbacks=None, **teaching_hooks) -> result``, where
  ``callbacks`` is an ``rlcourse.training.Callbacks`` (``on_episodes``, ``on_best``,
  ``on_evaluation``, ``stop_on_interrupt``), the teaching hooks are the pieces a student's code
  replaces (``update_fn``, ``loss_fn``, ...), and ``result`` satisfies ``TrainResult`` (below);
* ``act_fn_from_checkpoint(checkpoint, env_id, deterministic) -> act_fn``.

Every checkpoint has one shape, plain data and tensors only (``weights_only``-safe)::

    {"algo": "dqn", "config": {...every setting...},
     "networks": {"q": {"spec": {...}, "state": {...state_dict...}}},
     "selected_step": 120000 or None}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym

from rlcourse.evaluation import ActFn, policy_act_fn
from rlcourse.runs import EpisodeLog
from rlcourse.training import Callbacks, UpdateLog

ActionSpaceKind = str  # "discrete" or "box"


class TrainingFailed(RuntimeError):
    """Training stopped on an error that is not the user's input (a worker process raised or
    was killed, say). What was saved before it (the best network so far) is kept."""


@runtime_checkable
class TrainResult(Protocol):
    """What ``train`` returns (each algorithm's ``TrainResult`` derives from
    ``rlcourse.training.RunOutcome``)."""

    log: EpisodeLog
    """The finished training episodes."""
    updates: UpdateLog
    """One row per update (``updates.csv``)."""
    wall_s: float
    """Seconds the training took."""
    evaluations: list[dict[str, float]]
    """``{steps, mean, std}`` of each greedy evaluation during training (empty if none)."""
    selected_step: int | None
    """The step whose network the result holds (the best evaluation's), None if the last."""
    stopped_early_at_step: int | None
    """Where Ctrl-C stopped the run, None if its budget was spent."""

    def checkpoint(self) -> dict[str, Any]:
        """The trained networks in the shape described in this module's docstring."""
        ...


class AlgorithmModule(Protocol):
    """What ``rlcourse.algos.registry`` expects of an algorithm's module."""

    DEFAULTS: dict[str, dict[str, Any]]
    ACTION_SPACES: tuple[ActionSpaceKind, ...]

    def train(self, config: Any, progress: bool | None = None,
              callbacks: Callbacks | None = None, **teaching_hooks: Any) -> TrainResult:
        """Train with the settings in ``config``."""
        ...

    def act_fn_from_checkpoint(self, checkpoint: dict[str, Any], env_id: str,
                               deterministic: bool = True) -> ActFn:
        """Rebuild the trained agent for ``env_id``."""
        ...


def action_space_kind(action_space: gym.Space) -> ActionSpaceKind:
    """``"discrete"`` for ``Discrete``, ``"box"`` for a ``Box``, else the space's class name."""
    if isinstance(action_space, gym.spaces.Discrete):
        return "discrete"
    if isinstance(action_space, gym.spaces.Box):
        return "box"
    return type(action_space).__name__


def make_checkpoint(algo: str, config: dict[str, Any], networks: dict[str, tuple[dict, dict]],
                    selected_step: int | None = None, **extra: Any) -> dict[str, Any]:
    """The checkpoint dict: ``networks`` maps a name to ``(spec, state_dict)``."""
    return {"algo": algo, "config": dict(config),
            "networks": {name: {"spec": dict(spec), "state": state}
                         for name, (spec, state) in networks.items()},
            "selected_step": selected_step, **extra}


def upgrade_checkpoint(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint in the current shape; run directories written before it are converted.

    Earlier REINFORCE checkpoints held ``policy_spec`` / ``policy_state`` (and ``value_state``),
    earlier DQN ones ``network_spec`` / ``q_state``.
    """
    if "networks" in checkpoint:
        return checkpoint
    algo = checkpoint.get("algo")
    config = checkpoint.get("config", {})
    if algo == "dqn" and {"network_spec", "q_state"} <= checkpoint.keys():
        return make_checkpoint("dqn", config,
                               {"q": (checkpoint["network_spec"], checkpoint["q_state"])},
                               checkpoint.get("selected_step"))
    if {"policy_spec", "policy_state"} <= checkpoint.keys():
        networks = {"policy": (checkpoint["policy_spec"], checkpoint["policy_state"])}
        if "value_state" in checkpoint:
            from rlcourse.networks import ValueSpec

            value = ValueSpec(checkpoint["policy_spec"]["obs_dim"],
                              config.get("baseline_hidden_sizes", [32]),
                              config.get("activation", "tanh"))
            networks["value"] = (value.to_dict(), checkpoint["value_state"])
        return make_checkpoint(algo or "reinforce", config, networks)
    raise ValueError("not an rlcourse checkpoint: expected the keys algo, config and networks "
                     f"(found {sorted(checkpoint)})")


def network_entry(checkpoint: dict[str, Any], name: str, algo: str) -> tuple[dict, dict]:
    """``(spec, state_dict)`` of network ``name`` in a checkpoint of ``algo``; a clear error
    when the checkpoint is of another algorithm or lacks that network."""
    checkpoint = upgrade_checkpoint(checkpoint)
    if checkpoint.get("algo") != algo:
        raise ValueError(f"not a {algo} checkpoint (its algo is {checkpoint.get('algo')!r})")
    networks = checkpoint["networks"]
    if name not in networks:
        raise ValueError(f"the {algo} checkpoint holds no {name!r} network (it holds "
                         f"{sorted(networks)})")
    return networks[name]["spec"], networks[name]["state"]


class InitFromError(ValueError):
    """``init_from`` names no checkpoint, or one this run cannot start from; the message says
    what is wrong and what is accepted. Raised before any training, so nothing is lost."""


def init_from_checkpoint_path(init_from: str) -> Path:
    """The ``model.pt`` that ``init_from`` (a run directory or its ``model.pt``) names; a
    relative path not found from the current folder is read from the repository's root."""
    path = Path(init_from)
    if not path.exists() and not path.is_absolute():
        # The shipped agents' commands name notebooks/agents/...: relative to the repository,
        # so that a retraining started from elsewhere (a Ray task's folder) finds them too.
        path = Path(__file__).resolve().parents[2] / init_from
    return path / "model.pt" if path.is_dir() else path


def initial_weights(init_from: str, algo: str, name: str,
                    spec: dict[str, Any]) -> dict[str, Any]:
    """The state dict a run starts from instead of a random initialisation: network ``name``
    of the ``algo`` agent saved in ``init_from`` (a run directory or its ``model.pt``; a
    relative path not found from the current folder is read from the repository's root).

    Used for a curriculum, e.g. the plain BipedalWalker's agent as the start of the hardcore
    course's. The saved network must be the one this run builds (``spec``: the same
    observation and action shapes and layer sizes). Raises ``InitFromError`` when there is no
    checkpoint at ``init_from``, when it is another algorithm's, or when its network differs
    (naming the settings that do).
    """
    from rlcourse.checkpoints import load_checkpoint

    path = init_from_checkpoint_path(init_from)
    if not path.is_file():
        raise InitFromError(f"init_from={init_from!r}: no checkpoint there; expected a run "
                            "directory holding model.pt, or the model.pt itself")
    try:
        saved_spec, state = network_entry(load_checkpoint(path), name, algo)
    except ValueError as error:  # unreadable, or another algorithm's agent
        raise InitFromError(f"init_from={init_from!r}: {error}; expected a {algo} agent's run "
                            "directory or model.pt") from None
    saved_spec, spec = _as_plain(saved_spec), _as_plain(spec)
    if saved_spec != spec:
        differences = sorted(key for key in set(saved_spec) | set(spec)
                             if saved_spec.get(key) != spec.get(key))
        raise InitFromError(
            f"init_from={init_from!r}: its {name} network differs from the one this run builds "
            f"in {differences} (saved: {[saved_spec.get(k) for k in differences]}, this run: "
            f"{[spec.get(k) for k in differences]}); it needs the same observation and action "
            "spaces and the same layer sizes")
    return state


def _as_plain(value: Any) -> Any:
    """Tuples as lists, recursively, so that a spec read back from disk compares equal."""
    if isinstance(value, dict):
        return {key: _as_plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_as_plain(item) for item in value]
    return value


def policy_act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str, algo: str,
                                  deterministic: bool = True) -> ActFn:
    """The ``"policy"`` network of an ``algo`` checkpoint as ``actions = act_fn(observations)``:
    the most probable action (a Gaussian's mean) by default, sampled with
    ``deterministic=False``; continuous actions are clipped to ``env_id``'s bounds."""
    from rlcourse.networks import build_policy

    spec, state = network_entry(checkpoint, "policy", algo)
    policy = build_policy(spec)
    policy.load_state_dict(state)
    policy.eval()
    env = gym.make(env_id)
    try:
        return policy_act_fn(policy, env.observation_space, env.action_space, deterministic)
    finally:
        env.close()
