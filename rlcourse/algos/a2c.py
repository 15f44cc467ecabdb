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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from rlcourse.advantages import generalized_advantages
from rlcourse.algos.on_policy import (
    Rollout,
    TrainResult,
    actor_critic_act_fn_from_checkpoint,
    actor_critic_from_checkpoint,
    actor_critic_spec,
    build_actor_critic,
    collect_rollout,
    keep_best_actor_critic,
)
from rlcourse.envs.vector import make_vector_env
from rlcourse.evaluation import ActFn
from rlcourse.hyperparameters import defaults
from rlcourse.networks import ActorCritic
from rlcourse.training import (
    Callbacks,
    RunConfig,
    RunningMeanStd,
    TrainingSession,
    UpdateLog,
    VectorStepper,
    annealed,
    explained_variance,
    set_learning_rate,
)

__all__ = ["A2CConfig", "ACTION_SPACES", "DEFAULTS", "Rollout", "TrainResult", "a2c_loss",
           "a2c_update", "act_fn_from_checkpoint", "actor_critic_from_checkpoint",
           "collect_rollout", "make_optimizer", "train"]


@dataclass
class A2CConfig(RunConfig):
    """Hyperparameters of A2C. Names follow Stable-Baselines3 (the paper's in the notes); the
    settings every algorithm has (seed, budget, evaluation, ...) are ``RunConfig``'s."""

    total_steps: int = 500_000
    num_envs: int = 8
    """Environments stepped in lockstep (the paper's actor-learner threads, synchronised)."""
    n_steps: int = 5
    """t_max: steps of each environment per rollout."""
    gamma: float = 0.99
    gae_lambda: float = 1.0
    """1: the paper's n-step returns; below 1, GAE(lambda)."""
    learning_rate: float = 7e-4
    optimizer: str = "rmsprop"
    """``rmsprop`` (the paper's, with SB3's alpha 0.99 and eps 1e-5) or ``adam``."""
    ent_coef: float = 0.0
    """c_H, the weight of the entropy bonus."""
    vf_coef: float = 0.5
    """c_v, the weight of the value loss."""
    max_grad_norm: float = 0.5
    """Clip the gradient's norm to this value (0 = no clipping)."""
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    """The policy's MLP (and the shared trunk, with ``shared_trunk``)."""
    value_hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    """The critic's MLP when the trunks are separate."""
    activation: str = "tanh"
    shared_trunk: bool = False
    normalize_advantage: bool = False
    """Standardise the advantages of each rollout."""
    init_log_std: float = 0.0
    """Initial log standard deviation of a Gaussian policy (continuous actions)."""
    normalize_observations: bool = False
    """Standardise observations with running statistics (saved with the agent)."""
    anneal_lr: bool = False
    """Decay the learning rate linearly to 0 over ``total_steps``."""

    def checks(self) -> list[tuple[bool, str]]:
        """A2C's own settings' ranges (``RunConfig.validate`` runs them)."""
        return [
            (self.num_envs >= 1, "num_envs must be at least 1"),
            (self.n_steps >= 1, "n_steps must be at least 1"),
            (0.0 <= self.gamma <= 1.0, "gamma must lie in [0, 1]"),
            (0.0 <= self.gae_lambda <= 1.0, "gae_lambda must lie in [0, 1]"),
            (self.learning_rate > 0, "learning_rate must be positive"),
            (self.optimizer in ("rmsprop", "adam"), "optimizer must be 'rmsprop' or 'adam'"),
            (self.ent_coef >= 0, "ent_coef must be non-negative"),
            (self.vf_coef >= 0, "vf_coef must be non-negative"),
            (self.max_grad_norm >= 0, "max_grad_norm must be non-negative"),
            (self.activation in ("tanh", "relu"), "activation must be 'tanh' or 'relu'"),
            (all(h > 0 for h in self.hidden_sizes + self.value_hidden_sizes),
             "hidden_sizes must be positive"),
            (not self.shared_trunk or len(self.hidden_sizes) >= 1,
             "shared_trunk needs at least one hidden layer"),
        ]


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


def a2c_update(model: ActorCritic, optimizer: torch.optim.Optimizer, rollout: Rollout,
               config: A2CConfig) -> dict[str, float]:
    """One A2C update on a rollout: GAE, the loss of ``a2c_loss``, one clipped gradient step.

    Returns:
        ``policy_loss``, ``value_loss``, ``entropy``, ``explained_variance`` (of the values
        against the returns) and ``grad_norm`` (before clipping; NaN without clipping).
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
                           / (flat_advantages.std() + 1e-8))
    actions = rollout.actions.reshape(steps * envs, *rollout.actions.shape[2:])
    log_probs = distribution.log_prob(actions)[valid]
    loss, metrics = a2c_loss(log_probs, flat_advantages, all_values[valid],
                             returns.reshape(-1)[valid], distribution.entropy()[valid],
                             config.vf_coef, config.ent_coef)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = float("nan")
    if config.max_grad_norm > 0:
        grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm))
    optimizer.step()
    metrics["explained_variance"] = explained_variance(all_values.detach()[valid],
                                                       returns.reshape(-1)[valid])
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
    """Train an actor-critic with A2C.

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``rlcourse.training.Callbacks``).
        update_fn: replaces ``a2c_update`` (a student's update step); see ``UpdateFn``.
    """
    update = update_fn or a2c_update
    with TrainingSession(f"a2c {config.env_id}", config, progress, callbacks) as session:
        envs = session.closing(make_vector_env(config.env_id, config.num_envs))
        observation_space, action_space = envs.single_observation_space, envs.single_action_space
        spec = actor_critic_spec(observation_space, action_space, config)
        model = build_actor_critic(spec, config, "a2c")
        optimizer = make_optimizer(model, config)
        stepper = VectorStepper(envs, config.seed, obs_dtype=np.float32)
        normalizer = (RunningMeanStd((spec.policy.obs_dim,))
                      if config.normalize_observations else None)
        _, kept = keep_best_actor_critic(session, model, spec, observation_space, action_space,
                                         normalizer, "a2c")
        updates = UpdateLog()

        while stepper.steps < config.total_steps:
            # 1. Roll out n_steps steps of every environment.
            before = stepper.steps
            rollout = collect_rollout(stepper, model, config.n_steps, action_space, normalizer)
            # 2. One update on it.
            if config.anneal_lr:
                set_learning_rate(optimizer, annealed(config.learning_rate, before,
                                                      config.total_steps))
            updates.add(stepper.steps, update(model, optimizer, rollout, config))
            # 3. Report, and now and then evaluate the greedy policy.
            if session.report(stepper.steps, stepper.log):
                break
        if session.finish(stepper.steps, restore=model.load_state_dict) is not None:
            normalizer = kept.kept
    return TrainResult(model=model, log=stepper.log, config=config, spec=spec, updates=updates,
                       normalizer=normalizer, algo="a2c", **session.outcome())


# --- rebuilding a trained agent --------------------------------------------------------------


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained policy as ``actions = act_fn(observations)``: the most probable action (the
    Gaussian's mean) by default, sampled with ``deterministic=False``."""
    return actor_critic_act_fn_from_checkpoint(checkpoint, env_id, deterministic, algo="a2c")
