"""REINFORCE: Monte-Carlo policy gradient (Williams 1992; Sutton & Barto section 13.3).

The policy-gradient theorem for episodes ``tau = (s_0, a_0, r_0, ..., s_T)`` gives

    grad J(theta) = E_tau[ sum_t Psi_t grad log pi_theta(a_t | s_t) ],

because ``log p(tau | theta) = log mu(s_0) + sum_t [log pi(a_t|s_t) + log P(s_{t+1}|s_t,a_t)]``
and only the policy terms depend on theta. This file uses the reward-to-go
``G_t = sum_{k>=t} gamma^(k-t) r_k`` for ``Psi_t`` (optionally times ``gamma^t``, which the
exact gradient of the discounted objective has), minus an optional learned baseline
``V_w(s_t)``, which lowers the variance without adding bias.

One iteration, top to bottom:
  1. reset ``N`` environments and run every one to the end of its episode (a vector env);
  2. compute ``G_t`` for every step, backwards in time, for all episodes at once;
  3. ``Psi_t = G_t - V_w(s_t)`` (or ``G_t``), optionally standardised over the batch;
  4. one gradient step on ``loss = -(1/N) sum_{episodes, t} Psi_t log pi(a_t|s_t)``;
  5. with a baseline, one gradient step on ``(1/M) sum (V_w(s_t) - G_t)^2`` over the M steps.

Truncated episodes (time limits) simply end the sum: REINFORCE has no critic to bootstrap.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import gymnasium as gym
import numpy as np
import torch

from rlcourse.algos.base import initial_weights, make_checkpoint, policy_act_fn_from_checkpoint
from rlcourse.envs.vector import make_vector_env
from rlcourse.evaluation import ActFn, EvaluationResult, evaluate, policy_act_fn
from rlcourse.hyperparameters import defaults
from rlcourse.networks import (
    Policy,
    PolicySpec,
    ValueNetwork,
    ValueSpec,
    build_policy,
    observation_to_tensor,
    policy_spec_for,
)
from rlcourse.returns import batched_discounted_returns
from rlcourse.runs import EpisodeLog
from rlcourse.training import (
    Callbacks,
    RunConfig,
    RunOutcome,
    TrainingSession,
    UpdateLog,
    annealed,
    set_learning_rate,
)

LossFn = Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor]
IterationFn = Callable[..., tuple[np.ndarray, np.ndarray]]
"""``iteration_fn(envs, policy, policy_optimizer, value, value_optimizer, config, seed)``
returns ``(episode_returns, episode_lengths)``: one iteration, as ``reinforce_iteration``."""


@dataclass
class ReinforceConfig(RunConfig):
    """Hyperparameters of REINFORCE. Names follow Sutton & Barto (alpha, gamma)."""

    total_steps: int = 200_000
    """Environment steps to train for (whole batches: the last one may go past it)."""
    episodes_per_batch: int = 16
    """N: episodes collected side by side for each gradient step."""
    gamma: float = 0.99
    alpha: float = 0.01
    """Policy step size."""
    optimizer: str = "adam"
    """``adam`` or ``sgd`` (plain ``theta += alpha * gradient``, as in the book)."""
    hidden_sizes: list[int] = field(default_factory=lambda: [32])
    activation: str = "tanh"
    baseline: bool = False
    """Learn a state-value baseline ``V_w`` and use ``G_t - V_w(s_t)``."""
    alpha_w: float = 0.01
    """Baseline step size."""
    baseline_hidden_sizes: list[int] = field(default_factory=lambda: [32])
    normalize_advantages: bool = False
    """Standardise ``Psi`` over each batch (a scale-free step size)."""
    discount_weighting: bool = False
    """Multiply ``Psi_t`` by ``gamma^t`` (the exact gradient of the discounted objective)."""
    init_log_std: float = -0.5
    """Initial log standard deviation of a Gaussian policy (continuous actions only)."""
    max_grad_norm: float = 0.0
    """Clip the policy gradient's norm to this value (0 = no clipping)."""
    anneal_alpha: bool = False
    """Decay both step sizes linearly to 0 over ``total_steps`` (settles the final policy)."""

    def checks(self) -> list[tuple[bool, str]]:
        """Reinforce's own settings' ranges (``RunConfig.validate`` runs them)."""
        return [
            (self.episodes_per_batch >= 1, "episodes_per_batch must be at least 1"),
            (0.0 <= self.gamma <= 1.0, "gamma must lie in [0, 1]"),
            (self.alpha > 0, "alpha must be positive"),
            (self.alpha_w > 0, "alpha_w must be positive"),
            (self.optimizer in ("adam", "sgd"), "optimizer must be 'adam' or 'sgd'"),
            (self.activation in ("tanh", "relu"), "activation must be 'tanh' or 'relu'"),
            (self.max_grad_norm >= 0, "max_grad_norm must be non-negative"),
        ]


ACTION_SPACES = ("discrete", "box")
"""A categorical policy for ``Discrete`` actions, a Gaussian one for a 1-D ``Box``."""

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/reinforce.py.

DEFAULTS: dict[str, dict] = defaults("reinforce")


def reinforce_loss(log_probs: torch.Tensor, advantages: torch.Tensor,
                   num_episodes: int) -> torch.Tensor:
    """Surrogate loss whose gradient is minus the REINFORCE gradient estimate.

    ``loss = -(1/N) sum_i Psi_i log pi(a_i|s_i)`` over all ``M`` steps of ``N`` episodes.

    Args:
        log_probs: ``(M,)`` ``log pi_theta(a_t|s_t)``, attached to the policy's graph.
        advantages: ``(M,)`` the weights ``Psi_t``; treated as constants (detached).
        num_episodes: ``N``, the number of episodes the ``M`` steps come from.

    Returns:
        a scalar tensor (shape ``()``).
    """
    return -(log_probs * advantages.detach()).sum() / num_episodes


@dataclass
class Batch:
    """The valid steps of ``N`` finished episodes, flattened to ``M`` rows."""

    obs: torch.Tensor  # (M, obs_dim)
    actions: torch.Tensor  # (M,) or (M, act_dim)
    returns: torch.Tensor  # (M,) G_t
    discounts: torch.Tensor  # (M,) gamma^t
    episode_returns: np.ndarray  # (N,) undiscounted totals
    episode_lengths: np.ndarray  # (N,)


def collect_episodes(envs: gym.vector.VectorEnv, policy: Policy, gamma: float, seed: int,
                     observation_space: gym.Space, action_space: gym.Space) -> Batch:
    """Run each of the vector's environments to the end of one episode, with no gradients.

    All ``N`` environments are reset together, so step ``t`` of the rollout is step ``t`` of
    every episode; a mask drops what happens after an episode's end (the vector env's
    automatic reset).
    """
    obs, _ = envs.reset(seed=seed)
    num = envs.num_envs
    alive = np.ones(num, dtype=bool)
    obs_steps, action_steps, reward_steps, alive_steps = [], [], [], []
    while alive.any():
        obs_tensor = observation_to_tensor(obs, observation_space)
        with torch.no_grad():
            actions = policy.act(obs_tensor)
        env_actions = actions.numpy()
        if isinstance(action_space, gym.spaces.Box):
            env_actions = np.clip(env_actions, action_space.low, action_space.high)
        obs, rewards, terminated, truncated, _ = envs.step(env_actions)
        obs_steps.append(obs_tensor)
        action_steps.append(actions)
        reward_steps.append(np.where(alive, rewards, 0.0))
        alive_steps.append(alive.copy())
        alive &= ~(terminated | truncated)
    mask = torch.as_tensor(np.stack(alive_steps))  # (T, N)
    rewards = torch.as_tensor(np.stack(reward_steps), dtype=torch.float32)  # (T, N)
    returns = batched_discounted_returns(rewards, gamma)  # zeros after the end add nothing
    steps = torch.arange(mask.shape[0], dtype=torch.float32).unsqueeze(1).expand_as(rewards)
    discounts = torch.pow(torch.tensor(float(gamma)), steps)
    # Row order: time-major, so mask indexing keeps obs, actions and returns aligned.
    return Batch(
        obs=torch.stack(obs_steps)[mask],
        actions=torch.stack(action_steps)[mask],
        returns=returns[mask],
        discounts=discounts[mask],
        episode_returns=rewards.sum(0).numpy().astype(float),
        episode_lengths=mask.sum(0).numpy(),
    )


def reinforce_iteration(envs: gym.vector.VectorEnv, policy: Policy,
                        policy_optimizer: torch.optim.Optimizer, value: ValueNetwork | None,
                        value_optimizer: torch.optim.Optimizer | None, config: ReinforceConfig,
                        seed: int, loss_fn: LossFn = reinforce_loss,
                        metrics: dict[str, float] | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """One REINFORCE iteration: steps 1 to 5 of the list at the top of this file.

    Args:
        envs: the vector env of ``N = config.episodes_per_batch`` environments.
        policy, policy_optimizer: the policy and its optimiser (one step per iteration).
        value, value_optimizer: the baseline ``V_w`` and its optimiser, or ``None`` (no
            baseline).
        config: the settings read here: ``gamma``, ``discount_weighting``,
            ``normalize_advantages``, ``max_grad_norm``.
        seed: the seed of this iteration's ``envs.reset``.
        loss_fn: the surrogate loss (``reinforce_loss``).
        metrics: if given, filled with what the update log records: the surrogate loss, the
            policy's mean entropy, the policy gradient's norm (before clipping) and, with a
            baseline, its squared error.

    Returns:
        ``(episode_returns, episode_lengths)``, each of shape ``(N,)``: what the loop logs.
    """
    batch = collect_episodes(envs, policy, config.gamma, seed, envs.single_observation_space,
                             envs.single_action_space)
    advantages = batch.returns
    if config.discount_weighting:
        advantages = advantages * batch.discounts
    if value is not None:
        with torch.no_grad():
            advantages = advantages - value(batch.obs)
    if config.normalize_advantages and len(advantages) > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

    log_probs = policy.distribution(batch.obs).log_prob(batch.actions)
    loss = loss_fn(log_probs, advantages, config.episodes_per_batch)
    _check_loss(loss)
    policy_optimizer.zero_grad()
    loss.backward()
    if metrics is not None:  # read before clipping changes the gradient
        grads = [p.grad for p in policy.parameters() if p.grad is not None]
        metrics["grad_norm"] = float(torch.linalg.vector_norm(
            torch.stack([torch.linalg.vector_norm(g) for g in grads]))) if grads else 0.0
    if config.max_grad_norm > 0:
        torch.nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
    policy_optimizer.step()

    if value is not None:
        assert value_optimizer is not None  # a baseline comes with its optimiser
        value_loss = ((value(batch.obs) - batch.returns) ** 2).mean()
        value_optimizer.zero_grad()
        value_loss.backward()
        value_optimizer.step()
    if metrics is not None:
        with torch.no_grad():
            metrics["loss"] = loss.item()
            metrics["entropy"] = policy.distribution(batch.obs).entropy().mean().item()
            if value is not None:
                metrics["value_loss"] = value_loss.item()
    return batch.episode_returns, batch.episode_lengths


@dataclass(kw_only=True)
class TrainResult(RunOutcome):
    """What training returns: the policy (and baseline), its log and its reproducible spec."""

    policy: Policy
    value: ValueNetwork | None
    log: EpisodeLog
    config: ReinforceConfig
    policy_spec: PolicySpec
    updates: UpdateLog = field(default_factory=UpdateLog)
    """One row per iteration (its single policy-gradient step)."""

    def checkpoint(self) -> dict:
        """A ``weights_only``-safe checkpoint dict (see ``rlcourse.algos.base``)."""
        return reinforce_checkpoint(self.policy_spec, self.policy.state_dict(), self.value,
                                    self.config, self.selected_step)


def value_spec(spec: PolicySpec, config: ReinforceConfig) -> ValueSpec:
    """What rebuilds the baseline ``V_w``: its input size, hidden sizes and activation."""
    return ValueSpec(spec.obs_dim, list(config.baseline_hidden_sizes), config.activation)


def reinforce_checkpoint(spec: PolicySpec, policy_state: dict[str, torch.Tensor],
                         value: ValueNetwork | None, config: ReinforceConfig,
                         selected_step: int | None) -> dict:
    """The checkpoint of a REINFORCE policy (and its baseline, where it has one)."""
    networks = {"policy": (spec.to_dict(), policy_state)}
    if value is not None:
        networks["value"] = (value_spec(spec, config).to_dict(), value.state_dict())
    return make_checkpoint("reinforce", asdict(config), networks, selected_step)


def build_networks(spec: PolicySpec, config: ReinforceConfig
                   ) -> tuple[Policy, torch.optim.Optimizer, ValueNetwork | None,
                              torch.optim.Optimizer | None]:
    """The policy and its optimiser (Adam or plain SGD, step ``alpha``) and, with
    ``config.baseline``, the baseline ``V_w`` and its optimiser (step ``alpha_w``)."""
    policy = build_policy(spec)
    make_optimizer = torch.optim.Adam if config.optimizer == "adam" else torch.optim.SGD
    policy_optimizer = make_optimizer(policy.parameters(), lr=config.alpha)
    value = value_optimizer = None
    if config.baseline:
        value = ValueNetwork(value_spec(spec, config))
        value_optimizer = make_optimizer(value.parameters(), lr=config.alpha_w)
    return policy, policy_optimizer, value, value_optimizer


def greedy_evaluation(policy: Policy, config: ReinforceConfig, observation_space: gym.Space,
                      action_space: gym.Space) -> EvaluationResult:
    """``config.eval_episodes`` episodes of the most probable action, seeded from
    ``eval_seed``."""
    act = policy_act_fn(policy, observation_space, action_space, deterministic=True)
    return evaluate(act, config.env_id, config.eval_episodes, config.eval_seed)


def train(config: ReinforceConfig, progress: bool | None = None,
          callbacks: Callbacks | None = None, loss_fn: LossFn = reinforce_loss,
          iteration_fn: IterationFn | None = None) -> TrainResult:
    """Train a policy with REINFORCE.

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``rlcourse.training.Callbacks``).
        loss_fn: ``loss_fn(log_probs, advantages, num_episodes) -> scalar``; a student's
            version plugs in here.
        iteration_fn: one whole iteration, called as ``reinforce_iteration`` is (a student's
            version plugs in here); None runs ``reinforce_iteration`` with ``loss_fn``.
    """
    metrics: dict[str, float] = {}  # the package's iteration fills it; a student's does not
    if iteration_fn is None:
        iteration_fn = functools.partial(reinforce_iteration, loss_fn=loss_fn, metrics=metrics)
    elif loss_fn is not reinforce_loss:
        raise ValueError("give loss_fn or iteration_fn, not both: an iteration_fn computes "
                         "its own loss")
    with TrainingSession(f"reinforce {config.env_id}", config, progress, callbacks) as session:
        rng = np.random.default_rng(config.seed)
        envs = session.closing(make_vector_env(config.env_id, config.episodes_per_batch))
        observation_space, action_space = envs.single_observation_space, envs.single_action_space
        spec = policy_spec_for(observation_space, action_space, config.hidden_sizes,
                               config.activation, config.init_log_std)
        policy, policy_optimizer, value, value_optimizer = build_networks(spec, config)
        if config.init_from:
            policy.load_state_dict(initial_weights(config.init_from, "reinforce", "policy",
                                                   spec.to_dict()))
        session.keep_best(
            evaluate=lambda: greedy_evaluation(policy, config, observation_space, action_space),
            state=policy.state_dict,
            checkpoint=lambda steps, state: reinforce_checkpoint(spec, state, value, config,
                                                                 steps))
        log, updates = EpisodeLog(), UpdateLog()
        optional = {"value": value, "value_optimizer": value_optimizer}
        session.track({"policy": policy, "policy_optimizer": policy_optimizer, "rng": rng,
                       "log": log, "updates": updates,
                       **{name: obj for name, obj in optional.items() if obj is not None}},
                      values=lambda: {"steps": steps})
        steps = (session.restore() or {"steps": 0})["steps"]
        while steps < config.total_steps:
            if config.anneal_alpha:
                set_learning_rate(policy_optimizer, annealed(config.alpha, steps,
                                                             config.total_steps))
                if value_optimizer is not None:
                    set_learning_rate(value_optimizer, annealed(config.alpha_w, steps,
                                                                config.total_steps))
            # 1-5. One iteration: N whole episodes, their returns and the gradient steps.
            episode_returns, episode_lengths = _check_iteration_result(
                iteration_fn(envs, policy, policy_optimizer, value, value_optimizer, config,
                             int(rng.integers(2**31))), envs.num_envs)
            for episode_return, length in zip(episode_returns, episode_lengths, strict=True):
                steps += int(length)
                log.add(steps, float(episode_return), int(length), session.wall_s)
            updates.add(steps, metrics)
            if session.report(steps, log):
                break
        session.finish(steps, restore=policy.load_state_dict)
    return TrainResult(policy=policy, value=value, log=log, config=config, policy_spec=spec,
                       updates=updates, **session.outcome())


def _check_iteration_result(result: object, num_envs: int) -> tuple[np.ndarray, np.ndarray]:
    """An iteration's ``(episode_returns, episode_lengths)`` as arrays of shape ``(N,)``."""
    if not isinstance(result, (tuple, list)) or len(result) != 2:
        raise TypeError("iteration_fn must return (episode_returns, episode_lengths), got "
                        f"{type(result).__name__}")
    returns, lengths = (np.asarray(torch.as_tensor(x).detach(), dtype=float) for x in result)
    for name, array in (("episode_returns", returns), ("episode_lengths", lengths)):
        if array.shape != (num_envs,):
            raise ValueError(f"iteration_fn's {name} must have shape ({num_envs},), one per "
                             f"environment, got shape {array.shape}")
    if not (np.all(lengths >= 1) and np.all(lengths == np.round(lengths))):
        raise ValueError(f"iteration_fn's episode_lengths must be whole numbers >= 1, got "
                         f"{lengths.tolist()}")
    return returns, lengths.astype(np.int64)


def _check_loss(loss: object) -> None:
    """A loss function's result must be a differentiable scalar tensor."""
    if not isinstance(loss, torch.Tensor):
        raise TypeError(f"loss_fn must return a torch.Tensor, got {type(loss).__name__}")
    if loss.dim() != 0:
        raise ValueError(f"loss_fn must return a scalar (shape ()), got shape {tuple(loss.shape)}")
    if not loss.requires_grad:
        raise ValueError("loss_fn returned a tensor with no gradient: it must depend on log_probs")


def act_fn_from_checkpoint(checkpoint: dict, env_id: str, deterministic: bool = True) -> ActFn:
    """The trained policy as ``actions = act_fn(observations)``: the most probable action (the
    Gaussian's mean) by default, sampled with ``deterministic=False``."""
    return policy_act_fn_from_checkpoint(checkpoint, env_id, "reinforce", deterministic)
