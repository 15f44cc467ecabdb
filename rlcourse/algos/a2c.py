"""A2C: synchronous advantage actor-critic over a vector env (Mnih et al. 2016, the
synchronous variant of their A3C; Schulman et al. 2016 for GAE).

``N`` environments step in lockstep for ``n_steps`` steps; then one gradient step on

    L(theta, w) = -(1/M) sum_t log pi_theta(a_t|s_t) A_t                       (policy)
                  + c_v (1/M) sum_t (V_w(s_t) - R_t)^2                          (value)
                  - c_H (1/M) sum_t H[pi_theta(.|s_t)]                          (entropy bonus)

over the ``M`` transitions of the rollout, where ``A_t`` is GAE(lambda) from
``rlcourse.advantages`` (a constant: no gradient flows through it) and ``R_t = A_t + V_w(s_t)``.
``lambda = 1`` gives the n-step returns of the paper; ``lambda < 1`` trades a little bias for
less variance. At the end of an episode the bootstrap uses the episode's final observation:
``V(s_final)`` when a time limit truncated it, 0 when it terminated.

One iteration, top to bottom:
  1. roll out ``n_steps`` steps of ``num_envs`` environments with the current policy;
  2. ``update(model, optimizer, rollout, config)``: values of every state, GAE, the loss above,
     one optimiser step with the gradient's norm clipped to ``max_grad_norm``;
  3. now and then, evaluate the greedy policy and keep the best network (``eval_interval``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from rlcourse.advantages import generalized_advantages
from rlcourse.algos.on_policy import (
    Rollout,
    RolloutConfig,
    TrainResult,
    actor_critic_act_fn_from_checkpoint,
    actor_critic_from_checkpoint,
    collect_rollout,
    train_on_rollouts,
)
from rlcourse.evaluation import ActFn
from rlcourse.hyperparameters import defaults
from rlcourse.networks import ActorCritic
from rlcourse.training import Callbacks, explained_variance

__all__ = ["A2CConfig", "ACTION_SPACES", "DEFAULTS", "Rollout", "TrainResult", "a2c_loss",
           "a2c_rollout_loss", "a2c_update", "act_fn_from_checkpoint",
           "actor_critic_from_checkpoint",
           "collect_rollout", "make_optimizer", "train"]


@dataclass
class A2CConfig(RolloutConfig):
    """Hyperparameters of A2C. Names follow Stable-Baselines3 (the paper's in the notes); the
    settings of the synchronous loop are ``RolloutConfig``'s (``num_envs``: the paper's
    actor-learner threads, synchronised; ``n_steps``: its t_max), those of every actor-critic
    ``OnPolicyConfig``'s and of every run ``RunConfig``'s."""

    total_steps: int = 500_000
    optimizer: str = "rmsprop"
    """``rmsprop`` (the paper's, with SB3's alpha 0.99 and eps 1e-5) or ``adam``."""

    def checks(self) -> list[tuple[bool, str]]:
        """A2C's own settings' ranges, after the shared ones."""
        return [*super().checks(),
                (self.optimizer in ("rmsprop", "adam"), "optimizer must be 'rmsprop' or 'adam'")]


ACTION_SPACES = ("discrete", "box")
"""A categorical policy for ``Discrete`` actions, a Gaussian one for a 1-D ``Box``."""

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/a2c.py.

DEFAULTS: dict[str, dict] = defaults("a2c")


# --- one rollout and one update ------------------------------------------------------------------


UpdateFn = Callable[[ActorCritic, torch.optim.Optimizer, Rollout, "A2CConfig"],
                    dict[str, float]]
"""``metrics = update_fn(model, optimizer, rollout, config)``: one A2C update (the signature
of ``a2c_update`` and of ``train``'s ``update_fn``)."""


def a2c_loss(log_probs: torch.Tensor, advantages: torch.Tensor, values: torch.Tensor,
             returns: torch.Tensor, entropy: torch.Tensor, vf_coef: float,
             ent_coef: float) -> tuple[torch.Tensor, dict[str, float]]:
    """``L = -mean(log_prob * A) + c_v mean((V - R)^2) - c_H mean(H)`` over ``M`` transitions.

    Args:
        log_probs, values, entropy: ``(M,)``, attached to the model's graph.
        advantages, returns: ``(M,)``, treated as constants.

    Returns:
        the scalar loss and its parts as numbers.
    """
    policy_loss = -(log_probs * advantages.detach()).mean()
    value_loss = nn.functional.mse_loss(values, returns.detach())
    entropy_mean = entropy.mean()
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy_mean
    return loss, {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(),
                  "entropy": entropy_mean.item()}


def a2c_rollout_loss(model: ActorCritic, rollout: Rollout, config: A2CConfig,
                     std_correction: int = 1
                     ) -> tuple[torch.Tensor, dict[str, float], torch.Tensor, torch.Tensor]:
    """``a2c_loss`` on a rollout: the values of every state, GAE, the returns
    ``R_t = A_t + V(s_t)`` and (with ``normalize_advantage``) the advantages standardised
    with ``std(correction=std_correction)`` (1: the sample std, 0: the population's).

    Returns:
        the loss, its parts, and the values and returns ``(M,)`` of the valid transitions.
    """
    steps, envs = rollout.rewards.shape
    flat_obs = rollout.obs.reshape((steps + 1) * envs, -1)
    distribution, all_values = model(flat_obs[: steps * envs])
    with torch.no_grad():
        last_values = model.value(flat_obs[steps * envs:])
    values = torch.cat([all_values.detach(), last_values]).reshape(steps + 1, envs)
    advantages = generalized_advantages(rollout.rewards, values, rollout.terminated,
                                        rollout.truncated, config.gamma, config.gae_lambda,
                                        rollout.valid)
    returns = advantages + values[:-1]
    valid = rollout.valid.reshape(-1)
    flat_advantages = advantages.reshape(-1)[valid]
    if config.normalize_advantage and len(flat_advantages) > 1:
        flat_advantages = ((flat_advantages - flat_advantages.mean())
                           / (flat_advantages.std(correction=std_correction) + 1e-8))
    actions = rollout.actions.reshape(steps * envs, *rollout.actions.shape[2:])
    log_probs = distribution.log_prob(actions)[valid]
    loss, metrics = a2c_loss(log_probs, flat_advantages, all_values[valid],
                             returns.reshape(-1)[valid], distribution.entropy()[valid],
                             config.vf_coef, config.ent_coef)
    return loss, metrics, all_values[valid], returns.reshape(-1)[valid]


def a2c_update(model: ActorCritic, optimizer: torch.optim.Optimizer, rollout: Rollout,
               config: A2CConfig) -> dict[str, float]:
    """One A2C update on a rollout: the loss of ``a2c_rollout_loss`` (GAE, ``a2c_loss``), one
    clipped gradient step.

    Returns:
        ``policy_loss``, ``value_loss``, ``entropy``, ``explained_variance`` (of the values
        against the returns) and ``grad_norm`` (before clipping; NaN without clipping).
    """
    loss, metrics, values, returns = a2c_rollout_loss(model, rollout, config)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = float("nan")
    if config.max_grad_norm > 0:
        grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm))
    optimizer.step()
    metrics["explained_variance"] = explained_variance(values.detach(), returns)
    metrics["grad_norm"] = grad_norm
    return metrics


# --- training --------------------------------------------------------------------------------


def make_optimizer(model: nn.Module, config: A2CConfig) -> torch.optim.Optimizer:
    """RMSprop as in the paper (SB3's alpha 0.99, eps 1e-5) or Adam."""
    if config.optimizer == "rmsprop":
        return torch.optim.RMSprop(model.parameters(), lr=config.learning_rate, alpha=0.99,
                                   eps=1e-5)
    return torch.optim.Adam(model.parameters(), lr=config.learning_rate)


def train(config: A2CConfig, progress: bool | None = None, callbacks: Callbacks | None = None,
          update_fn: UpdateFn | None = None) -> TrainResult:
    """Train an actor-critic with A2C: roll out ``n_steps`` steps of ``num_envs``
    environments, one ``a2c_update`` on the rollout, repeat (``on_policy.train_on_rollouts``).

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``rlcourse.training.Callbacks``).
        update_fn: replaces ``a2c_update`` (a student's update step); see ``UpdateFn``.
    """
    return train_on_rollouts("a2c", config, progress, callbacks, update_fn or a2c_update,
                             make_optimizer=lambda model: make_optimizer(model, config))


# --- rebuilding a trained agent --------------------------------------------------------------


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained policy as ``actions = act_fn(observations)``: the most probable action (the
    Gaussian's mean) by default, sampled with ``deterministic=False``."""
    return actor_critic_act_fn_from_checkpoint(checkpoint, env_id, deterministic, algo="a2c")
