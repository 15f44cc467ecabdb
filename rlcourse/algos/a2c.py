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

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rlcourse.advantages import generalized_advantages
from rlcourse.algos.base import make_checkpoint, network_entry
from rlcourse.envs.vector import make_vector_env
from rlcourse.evaluation import ActFn, EvaluationResult, evaluate, policy_act_fn
from rlcourse.networks import ActorCritic, ActorCriticSpec, policy_spec_for
from rlcourse.progress import progress_bar
from rlcourse.runs import EpisodeLog
from rlcourse.seeding import seed_everything
from rlcourse.threads import torch_threads
from rlcourse.training import (
    KeepBest,
    RunningMeanStd,
    UpdateLog,
    VectorStepper,
    annealed,
    check_settings,
    explained_variance,
    set_learning_rate,
)


@dataclass
class A2CConfig:
    """Hyperparameters of A2C. Names follow Stable-Baselines3 (the paper's in the notes)."""

    env_id: str = "CartPole-v1"
    seed: int = 0
    total_steps: int = 500_000
    """Environment steps to train for, over all copies."""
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
    eval_interval: int = 0
    """Every this many steps (and at the end), evaluate the greedy policy and keep the best
    network; 0 = return the last one."""
    eval_episodes: int = 10
    eval_seed: int = 1_000_000
    """Evaluation episode ``i`` is seeded ``eval_seed + i``, away from the test seeds."""
    stop_return: float = math.inf
    """Stop once a greedy evaluation's mean reaches this (inf: never). The earliest of tied
    evaluations is kept anyway, so at the task's best score this only saves time."""
    torch_threads: int = 1

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first setting that is out of range."""
        check_settings(self, [
            (self.total_steps > 0, "total_steps must be positive"),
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
             "hidden sizes must be positive"),
            (not self.shared_trunk or len(self.hidden_sizes) >= 1,
             "a shared trunk needs at least one hidden layer"),
            (self.eval_interval >= 0, "eval_interval must be non-negative (0 = none)"),
            (self.eval_episodes >= 1, "eval_episodes must be at least 1"),
            (self.seed >= 0, "seed must be non-negative"),
            (self.torch_threads >= 1, "torch_threads must be at least 1"),
        ])


ACTION_SPACES = ("discrete", "box")
"""A categorical policy for ``Discrete`` actions, a Gaussian one for a 1-D ``Box``."""

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/a2c.py.
from rlcourse.hyperparameters import defaults  # noqa: E402  (beside its one use)

DEFAULTS: dict[str, dict] = defaults("a2c")


# --- one rollout and one update ------------------------------------------------------------------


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


UpdateFn = Callable[[ActorCritic, torch.optim.Optimizer, Rollout, "A2CConfig"],
                    dict[str, float]]
"""``metrics = update_fn(model, optimizer, rollout, config)``: one A2C update (the signature
of ``a2c_update`` and of ``train``'s ``update_fn``)."""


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
            env_actions = np.clip(env_actions, action_space.low, action_space.high)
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


@dataclass
class TrainResult:
    """What training returns: the actor-critic, its logs and its reproducible spec."""

    model: ActorCritic
    log: EpisodeLog
    config: A2CConfig
    spec: ActorCriticSpec
    wall_s: float
    updates: UpdateLog
    evaluations: list[dict[str, float]] = field(default_factory=list)
    selected_step: int | None = None
    normalizer: RunningMeanStd | None = None
    """With ``config.normalize_observations``: the statistics the kept network was used with."""
    algo: str = "a2c"
    """The name written into the checkpoint (PPO returns this result too)."""

    def checkpoint(self) -> dict:
        """A ``weights_only``-safe checkpoint dict (see ``rlcourse.algos.base``)."""
        return a2c_checkpoint(self.spec, self.model.state_dict(), self.config,
                              self.selected_step, self.normalizer, self.algo)


def a2c_checkpoint(spec: ActorCriticSpec, state: dict[str, torch.Tensor], config: Any,
                   selected_step: int | None, normalizer: RunningMeanStd | None = None,
                   algo: str = "a2c") -> dict:
    """The checkpoint of an actor-critic (also A3C's), with its observation statistics."""
    extra = {} if normalizer is None else {"obs_normalizer": normalizer.state_dict()}
    return make_checkpoint(algo, asdict(config), {"actor_critic": (spec.to_dict(), state)},
                           selected_step, **extra)


def make_optimizer(model: nn.Module, config: A2CConfig) -> torch.optim.Optimizer:
    """RMSprop as in the paper (SB3's alpha 0.99, eps 1e-5) or Adam."""
    if config.optimizer == "rmsprop":
        return torch.optim.RMSprop(model.parameters(), lr=config.learning_rate, alpha=0.99,
                                   eps=1e-5)
    return torch.optim.Adam(model.parameters(), lr=config.learning_rate)


def actor_critic_spec(observation_space: gym.Space, action_space: gym.Space,
                      config: Any) -> ActorCriticSpec:
    """The actor-critic that ``config`` (A2C's, A3C's or PPO's) describes for these spaces."""
    return ActorCriticSpec(policy_spec_for(observation_space, action_space,
                                           config.hidden_sizes, config.activation,
                                           config.init_log_std),
                           config.shared_trunk, list(config.value_hidden_sizes))


def keep_best_actor_critic(model: ActorCritic, spec: ActorCriticSpec, config: Any,
                           observation_space: gym.Space, action_space: gym.Space,
                           normalizer: RunningMeanStd | None,
                           on_best: Callable[[int, dict], None] | None,
                           algo: str,
                           on_evaluation: Callable[[list[dict]], None] | None = None,
                           ) -> tuple[KeepBest, Callable[[], RunningMeanStd | None]]:
    """Keep-best greedy evaluation of an actor-critic (A2C's and PPO's).

    Returns the ``KeepBest`` and a function giving the observation statistics the kept network
    was used with (a copy taken whenever a network is kept; None without normalisation).
    """
    kept_normalizer: list[RunningMeanStd | None] = [None]

    def state() -> dict[str, Any]:  # the network, and the statistics it was used with
        if normalizer is not None:
            kept_normalizer[0] = RunningMeanStd.from_state_dict(normalizer.state_dict())
        return model.state_dict()

    keep_best = KeepBest(
        config.eval_interval, config.total_steps,
        evaluate=lambda: greedy_evaluation(model, config, observation_space, action_space,
                                           normalizer),
        state=state,
        on_best=None if on_best is None else (
            lambda steps, kept: on_best(steps, a2c_checkpoint(spec, kept, config, steps,
                                                              kept_normalizer[0], algo))),
        stop_return=config.stop_return, on_evaluation=on_evaluation)
    return keep_best, lambda: kept_normalizer[0]


def greedy_evaluation(model: ActorCritic, config: A2CConfig, observation_space: gym.Space,
                      action_space: gym.Space,
                      normalizer: RunningMeanStd | None = None) -> EvaluationResult:
    """``config.eval_episodes`` episodes of the most probable action, seeded from ``eval_seed``
    (observations standardised with the current statistics, frozen)."""
    act = actor_critic_act_fn(model, observation_space, action_space, True, normalizer)
    return evaluate(act, config.env_id, config.eval_episodes, config.eval_seed)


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


def train(config: A2CConfig, progress: bool | None = None,
          callback: Callable[[int, EpisodeLog], bool] | None = None,
          on_best: Callable[[int, dict], None] | None = None,
          update_fn: UpdateFn | None = None,
          on_evaluation: Callable[[list[dict]], None] | None = None) -> TrainResult:
    """Train an actor-critic with A2C.

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callback: called after every update with ``(steps, log)``; return True to stop.
        on_best: called with ``(steps, checkpoint)`` at every new best evaluation.
        update_fn: replaces ``a2c_update`` (a student's update step); see ``UpdateFn``.
        on_evaluation: called after every evaluation with the list of all so far
            (``{"steps", "mean", "std"}`` each; the CLI stores it in ``config.json``).
    """
    config.validate()
    update = update_fn or a2c_update
    with torch_threads(config.torch_threads):
        seed_everything(config.seed)
        envs = make_vector_env(config.env_id, config.num_envs)
        observation_space, action_space = envs.single_observation_space, envs.single_action_space
        spec = actor_critic_spec(observation_space, action_space, config)
        model = ActorCritic(spec)
        optimizer = make_optimizer(model, config)
        stepper = VectorStepper(envs, config.seed, obs_dtype=np.float32)
        normalizer = (RunningMeanStd((spec.policy.obs_dim,))
                      if config.normalize_observations else None)
        keep_best, kept_normalizer = keep_best_actor_critic(
            model, spec, config, observation_space, action_space, normalizer, on_best, "a2c",
            on_evaluation)
        updates = UpdateLog()

        bar = progress_bar(config.total_steps, f"a2c {config.env_id}", progress)
        try:
            while stepper.steps < config.total_steps:
                # 1. Roll out n_steps steps of every environment.
                before = stepper.steps
                rollout = collect_rollout(stepper, model, config.n_steps, action_space,
                                          normalizer)
                # 2. One update on it.
                if config.anneal_lr:
                    set_learning_rate(optimizer, annealed(config.learning_rate, before,
                                                          config.total_steps))
                metrics = update(model, optimizer, rollout, config)
                updates.add(stepper.steps, metrics)
                # 3. Report, and now and then evaluate the greedy policy.
                bar.update(min(stepper.steps - before, max(config.total_steps - bar.n, 0)))
                bar.set_postfix(mean_return=f"{stepper.log.recent_mean():.1f}")
                if keep_best.maybe_evaluate(stepper.steps):
                    bar.set_postfix(greedy=f"{keep_best.evaluations[-1]['mean']:.1f}",
                                    best=f"{keep_best.best_mean:.1f}")
                asked_to_stop = callback is not None and callback(stepper.steps, stepper.log)
                if asked_to_stop or keep_best.should_stop:
                    break
            best_state = keep_best.finish(stepper.steps)
        finally:
            bar.close()
            stepper.close()
        if best_state is not None:
            model.load_state_dict(best_state)
            normalizer = kept_normalizer()
        return TrainResult(model, stepper.log, config, spec,
                           time.perf_counter() - stepper.start, updates,
                           keep_best.evaluations, keep_best.best_step, normalizer)


# --- rebuilding a trained agent --------------------------------------------------------------


def actor_critic_from_checkpoint(checkpoint: dict[str, Any], algo: str = "a2c") -> ActorCritic:
    """The actor-critic saved by ``TrainResult.checkpoint()``, in eval mode."""
    spec, state = network_entry(checkpoint, "actor_critic", algo)
    model = ActorCritic(spec)
    model.load_state_dict(state)
    return model.eval()


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True, algo: str = "a2c") -> ActFn:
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
