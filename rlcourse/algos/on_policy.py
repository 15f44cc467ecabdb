"""The on-policy actor-critic core that A2C, PPO and A3C share: the rollout of ``n_steps`` steps
of a vector env, the actor-critic their configs describe, keep-best evaluation of its greedy
policy (with the observation statistics the kept network was used with), its checkpoint and
how a trained one is rebuilt.

Each of ``a2c.py``, ``ppo.py`` and ``a3c.py`` imports these and adds only its own update and
its own loop; the GAE(lambda) the updates compute is ``rlcourse.advantages``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch

from rlcourse.algos.base import initial_weights, make_checkpoint, network_entry
from rlcourse.evaluation import ActFn, EvaluationResult, evaluate, policy_act_fn
from rlcourse.networks import ActorCritic, ActorCriticSpec, policy_spec_for
from rlcourse.runs import EpisodeLog
from rlcourse.training import (
    KeepBest,
    RunningMeanStd,
    RunOutcome,
    TrainingSession,
    UpdateLog,
    VectorStepper,
)

# --- one rollout ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Rollout:
    """``n_steps`` steps of ``N`` environments, as tensors (``T = n_steps``).

    ``obs[t]`` is ``s_t`` and ``obs[t + 1]`` the state step ``t`` led to (the final observation
    where an episode ended), so ``obs`` has ``T + 1`` rows. Rows where ``valid`` is False were a
    vector env's reset-only steps, not transitions.
    """

    obs: torch.Tensor  # (T + 1, N, obs_dim) float32
    actions: torch.Tensor  # (T, N) int64, or (T, N, act_dim) float32 (as sampled, unclipped)
    rewards: torch.Tensor  # (T, N) float32
    terminated: torch.Tensor  # (T, N) bool
    truncated: torch.Tensor  # (T, N) bool
    valid: torch.Tensor  # (T, N) bool


def collect_rollout(stepper: VectorStepper, model: ActorCritic, n_steps: int,
                    action_space: gym.Space,
                    normalizer: RunningMeanStd | None = None) -> Rollout:
    """Step the vector env ``n_steps`` times with actions sampled from ``model``'s policy.

    With a ``normalizer``, each observation first updates the running statistics and is then
    standardised by them; the rollout holds what the model saw.
    """
    obs_rows, action_rows, reward_rows = [], [], []
    terminated_rows, truncated_rows, valid_rows = [], [], []
    box = isinstance(action_space, gym.spaces.Box)

    def observe(update: bool) -> torch.Tensor:
        obs = stepper.obs.reshape(stepper.num_envs, -1)
        if normalizer is not None:
            if update:
                normalizer.update(obs)
            obs = normalizer.normalize(obs)
        return torch.as_tensor(obs)

    for _ in range(n_steps):
        obs = observe(update=True)
        with torch.no_grad():
            actions = model.act(obs)
        env_actions = actions.numpy()
        if box:  # the Gaussian samples outside the bounds; the env gets them clipped
            bounds = cast(gym.spaces.Box, action_space)
            env_actions = np.clip(env_actions, bounds.low, bounds.high)
        step = stepper.step(env_actions)
        obs_rows.append(obs)
        action_rows.append(actions)
        reward_rows.append(torch.as_tensor(step.rewards, dtype=torch.float32))
        terminated_rows.append(torch.as_tensor(step.terminated))
        truncated_rows.append(torch.as_tensor(step.truncated))
        valid_rows.append(torch.as_tensor(step.valid))
    obs_rows.append(observe(update=False))  # the next rollout's first step counts it
    return Rollout(torch.stack(obs_rows), torch.stack(action_rows), torch.stack(reward_rows),
                   torch.stack(terminated_rows), torch.stack(truncated_rows),
                   torch.stack(valid_rows))


# --- the network, its result and its checkpoint -------------------------------------------------


def actor_critic_spec(observation_space: gym.Space, action_space: gym.Space,
                      config: Any) -> ActorCriticSpec:
    """The actor-critic that ``config`` (A2C's, A3C's or PPO's) describes for these spaces."""
    return ActorCriticSpec(policy_spec_for(observation_space, action_space,
                                           config.hidden_sizes, config.activation,
                                           config.init_log_std),
                           config.shared_trunk, list(config.value_hidden_sizes))


def build_actor_critic(spec: ActorCriticSpec, config: Any, algo: str,
                       initialise: Callable[[ActorCritic], None] | None = None) -> ActorCritic:
    """A new actor-critic of ``spec`` (re-initialised by ``initialise`` where given), started
    from the ``algo`` agent in ``config.init_from`` where it names one."""
    model = ActorCritic(spec)
    if initialise is not None:
        initialise(model)
    if config.init_from:
        model.load_state_dict(initial_weights(config.init_from, algo, "actor_critic",
                                              spec.to_dict()))
    return model


def actor_critic_checkpoint(spec: ActorCriticSpec, state: dict[str, torch.Tensor], config: Any,
                            selected_step: int | None, normalizer: RunningMeanStd | None = None,
                            algo: str = "a2c") -> dict:
    """The checkpoint of an actor-critic (A2C's, PPO's or A3C's), with its observation
    statistics."""
    extra = {} if normalizer is None else {"obs_normalizer": normalizer.state_dict()}
    return make_checkpoint(algo, asdict(config), {"actor_critic": (spec.to_dict(), state)},
                           selected_step, **extra)


@dataclass(kw_only=True)
class TrainResult(RunOutcome):
    """What A2C, PPO and A3C return: the actor-critic, its logs and its reproducible spec."""

    model: ActorCritic
    log: EpisodeLog
    config: Any
    spec: ActorCriticSpec
    updates: UpdateLog
    normalizer: RunningMeanStd | None = None
    """With ``config.normalize_observations``: the statistics the kept network was used with."""
    algo: str = "a2c"
    """The name written into the checkpoint."""

    def checkpoint(self) -> dict:
        """A ``weights_only``-safe checkpoint dict (see ``rlcourse.algos.base``)."""
        return actor_critic_checkpoint(self.spec, self.model.state_dict(), self.config,
                                       self.selected_step, self.normalizer, self.algo)


# --- keep-best evaluation -------------------------------------------------------------------------


def greedy_evaluation(model: ActorCritic, config: Any, observation_space: gym.Space,
                      action_space: gym.Space,
                      normalizer: RunningMeanStd | None = None) -> EvaluationResult:
    """``config.eval_episodes`` episodes of the most probable action, seeded from ``eval_seed``
    (observations standardised with the current statistics, frozen)."""
    act = actor_critic_act_fn(model, observation_space, action_space, True, normalizer)
    return evaluate(act, config.env_id, config.eval_episodes, config.eval_seed)


class KeptNormalizer:
    """The observation statistics as they were when the kept network was evaluated (a copy
    taken at each evaluation's state; None without normalisation)."""

    def __init__(self, normalizer: RunningMeanStd | None) -> None:
        self.live = normalizer
        self.kept: RunningMeanStd | None = None

    def snapshot(self) -> None:
        """Copy the live statistics (called where the network's state is taken)."""
        if self.live is not None:
            self.kept = RunningMeanStd.from_state_dict(self.live.state_dict())


def keep_best_actor_critic(session: TrainingSession, model: ActorCritic, spec: ActorCriticSpec,
                           observation_space: gym.Space, action_space: gym.Space,
                           normalizer: RunningMeanStd | None, algo: str,
                           ) -> tuple[KeepBest, KeptNormalizer]:
    """Keep-best greedy evaluation of an actor-critic (A2C's and PPO's) in ``session``.

    Returns the ``KeepBest`` and the ``KeptNormalizer`` that holds the observation statistics
    the kept network was used with.
    """
    config = session.config
    kept = KeptNormalizer(normalizer)

    def state() -> dict[str, Any]:  # the network, and the statistics it was used with
        kept.snapshot()
        return model.state_dict()

    keep_best = session.keep_best(
        evaluate=lambda: greedy_evaluation(model, config, observation_space, action_space,
                                           normalizer),
        state=state,
        checkpoint=lambda steps, best: actor_critic_checkpoint(spec, best, config, steps,
                                                               kept.kept, algo))
    return keep_best, kept


# --- rebuilding a trained agent ------------------------------------------------------------------


def actor_critic_act_fn(model: ActorCritic, observation_space: gym.Space,
                        action_space: gym.Space, deterministic: bool = True,
                        normalizer: RunningMeanStd | None = None) -> ActFn:
    """``actions = act_fn(observations)``, standardising observations first with a copy of
    ``normalizer``'s statistics as they are now."""
    act = policy_act_fn(model, observation_space, action_space, deterministic)
    if normalizer is None:
        return act
    frozen = RunningMeanStd.from_state_dict(normalizer.state_dict())
    return lambda obs: act(frozen.normalize(np.asarray(obs).reshape(len(obs), -1)))


def actor_critic_from_checkpoint(checkpoint: dict[str, Any], algo: str = "a2c") -> ActorCritic:
    """The actor-critic saved by ``TrainResult.checkpoint()``, in eval mode."""
    spec, state = network_entry(checkpoint, "actor_critic", algo)
    model = ActorCritic(spec)
    model.load_state_dict(state)
    return model.eval()


def actor_critic_act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                                        deterministic: bool = True,
                                        algo: str = "a2c") -> ActFn:
    """The trained policy as ``actions = act_fn(observations)``: the most probable action (the
    Gaussian's mean) by default, sampled with ``deterministic=False``."""
    model = actor_critic_from_checkpoint(checkpoint, algo)
    normalizer = (RunningMeanStd.from_state_dict(checkpoint["obs_normalizer"])
                  if checkpoint.get("obs_normalizer") is not None else None)
    env = gym.make(env_id)
    try:
        return actor_critic_act_fn(model, env.observation_space, env.action_space,
                                   deterministic, normalizer)
    finally:
        env.close()
