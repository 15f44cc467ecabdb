"""Actor-critic with a choice of score: the four rows of the lecture's table in one trainer.

Every policy-gradient method in this course updates the actor with

    theta <- theta + alpha * (1/M) sum_t Psi_t grad log pi_theta(a_t | s_t),

and the methods differ only in the weight ``Psi_t`` (``psi`` below):

    psi = "return"     Psi_t = G_t                                  REINFORCE (no critic)
    psi = "q"          Psi_t = Q_w(s_t, a_t)                        Q actor-critic
    psi = "advantage"  Psi_t = Q_w(s_t, a_t) - V_v(s_t)             advantage actor-critic
    psi = "td"         Psi_t = r_t + gamma V_v(s_{t+1}) - V_v(s_t)  TD actor-critic

The critics learn by one-step TD on the same transitions, with targets that are constants:

    V_v:  y_t = r_t + gamma (1 - terminated_t) V_v(s_{t+1})
    Q_w:  y_t = r_t + gamma (1 - terminated_t) sum_a pi(a | s_{t+1}) Q_w(s_{t+1}, a)
          (expected SARSA: Q_w estimates q_pi of the current policy, not q_*)

``s_{t+1}`` at the end of an episode is its final observation: a time limit (truncation) keeps
the bootstrap, a terminal state removes it. ``G_t`` has no critic to bootstrap from, so it
stops at either kind of end (REINFORCE's rule, lesson 02).

Data: ``N`` copies of the environment step in lockstep. A batch follows every copy from where
it stands until the episode it is in ends, so each ``G_t`` is a complete reward-to-go and all
four scores are computed on exactly the same kind of batch. A copy that finishes early keeps
stepping (the vector env cannot pause one copy); those steps start its next episode under the
current policy and are dropped, so every update uses only transitions of the current policy
(they still count as environment steps). The next batch picks that episode up where it stands.

One iteration, top to bottom:
  1. collect a batch (above) with the current policy;
  2. compute ``Psi_t`` with the critics as they are (constants for the actor);
  3. one gradient step on ``-(1/M) sum_t Psi_t log pi(a_t|s_t) - c_H (1/M) sum_t H[pi(.|s_t)]``;
  4. ``critic_updates`` gradient steps of each critic on ``(1/M) sum_t (critic_t - y_t)^2``.

The factor ``gamma^t`` of the exact discounted gradient is left out, as in almost every
implementation (it would let late steps of long episodes contribute nothing); lesson 05
measures the bias this adds on a small MDP.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

from rlcourse.advantages import td_errors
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
    mlp,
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
    VectorStepper,
)

PSI_CHOICES = ("return", "q", "advantage", "td")


@dataclass
class ActorCriticConfig(RunConfig):
    """Hyperparameters of the actor-critic family (``psi`` picks the row of the table)."""

    total_steps: int = 100_000
    """Environment steps to train for, over all copies (whole batches: the last may go past)."""
    psi: str = "td"
    """The score: ``return`` (G_t), ``q`` (Q_w), ``advantage`` (Q_w - V_v) or ``td`` (delta)."""
    num_envs: int = 4
    """Copies stepped in lockstep; each gives one episode (or its rest) per batch."""
    gamma: float = 0.99
    actor_lr: float = 2e-3
    critic_lr: float = 1e-2
    critic_updates: int = 10
    """Gradient steps of each critic per batch (on the whole batch)."""
    hidden_sizes: list[int] = field(default_factory=lambda: [64])
    """The actor's MLP."""
    critic_hidden_sizes: list[int] = field(default_factory=lambda: [64])
    """The MLP of V_v and of Q_w."""
    activation: str = "tanh"
    ent_coef: float = 0.0
    """c_H, the weight of the entropy bonus."""
    max_grad_norm: float = 0.0
    """Clip the actor's gradient norm to this value (0 = no clipping)."""

    def checks(self) -> list[tuple[bool, str]]:
        """ActorCritic's own settings' ranges (``RunConfig.validate`` runs them)."""
        return [
            (self.psi in PSI_CHOICES, f"psi must be one of {', '.join(PSI_CHOICES)}"),
            (self.num_envs >= 1, "num_envs must be at least 1"),
            (0.0 <= self.gamma <= 1.0, "gamma must lie in [0, 1]"),
            (self.actor_lr > 0 and self.critic_lr > 0, "learning rates must be positive"),
            (self.critic_updates >= 1, "critic_updates must be at least 1"),
            (self.activation in ("tanh", "relu"), "activation must be 'tanh' or 'relu'"),
            (all(h > 0 for h in self.hidden_sizes + self.critic_hidden_sizes),
             "hidden sizes must be positive"),
            (self.ent_coef >= 0, "ent_coef must be non-negative"),
            (self.max_grad_norm >= 0, "max_grad_norm must be non-negative"),
        ]


ACTION_SPACES = ("discrete",)
"""Q_w(s, .) is a vector over the actions (and expected SARSA sums over them): discrete only."""

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/actor_critic.py.

DEFAULTS: dict[str, dict] = defaults("actor-critic")


class QNetwork(nn.Module):
    """``Q_w(s, .)``: observations ``(B, obs_dim)`` to action values ``(B, num_actions)``."""

    def __init__(self, obs_dim: int, num_actions: int, hidden_sizes: list[int],
                 activation: str = "tanh") -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden_sizes, num_actions], activation, output_gain=1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Action values ``(B, num_actions)``."""
        return self.net(obs)


# --- one batch -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Batch:
    """The ``M`` transitions of one batch, time-major over the copies.

    Row ``i`` is ``(obs[i], actions[i], rewards[i], next_obs[i])`` with ``next_obs`` the final
    observation where the episode ended; ``returns[i]`` is the reward-to-go ``G_t`` to the end
    of that episode (no bootstrap).
    """

    obs: torch.Tensor  # (M, obs_dim)
    actions: torch.Tensor  # (M,) int64
    rewards: torch.Tensor  # (M,)
    next_obs: torch.Tensor  # (M, obs_dim)
    terminated: torch.Tensor  # (M,) bool
    truncated: torch.Tensor  # (M,) bool
    returns: torch.Tensor  # (M,)


def collect_batch(stepper: VectorStepper, policy: Policy, gamma: float) -> Batch:
    """Step every copy until the episode it is in when the batch begins has ended.

    Returns the transitions of those episode parts (see the module docstring for why a copy's
    steps after its end are not kept).
    """
    n = stepper.num_envs
    waiting = np.ones(n, dtype=bool)  # still inside the episode this batch follows
    columns: dict[str, list[np.ndarray]] = {k: [] for k in
                                            ("obs", "actions", "rewards", "next_obs",
                                             "terminated", "truncated", "keep")}
    while waiting.any():
        obs = torch.as_tensor(stepper.obs).reshape(n, -1)
        with torch.no_grad():
            actions = policy.act(obs).numpy()
        step = stepper.step(actions)
        keep = waiting & step.valid
        for key, value in (("obs", step.obs), ("actions", actions), ("rewards", step.rewards),
                           ("next_obs", step.next_obs), ("terminated", step.terminated),
                           ("truncated", step.truncated), ("keep", keep)):
            columns[key].append(np.asarray(value).reshape(n, -1) if key in ("obs", "next_obs")
                                else np.asarray(value))
        waiting &= ~step.ended
    keep = torch.as_tensor(np.stack(columns["keep"]))  # (T, N)
    rewards = torch.as_tensor(np.stack(columns["rewards"]), dtype=torch.float32)
    terminated = torch.as_tensor(np.stack(columns["terminated"]))
    truncated = torch.as_tensor(np.stack(columns["truncated"]))
    # Each copy's kept rows end with its episode's last step, so the reward-to-go of every
    # column (restarting at each end) is G_t of those episodes; dropped rows come after an end.
    returns = batched_discounted_returns(rewards, gamma, terminated | truncated)

    def rows(key: str, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(np.stack(columns[key]), dtype=dtype)[keep]

    return Batch(rows("obs", torch.float32), rows("actions", torch.int64), rewards[keep],
                 rows("next_obs", torch.float32), terminated[keep], truncated[keep],
                 returns[keep])


# --- the score and the losses ----------------------------------------------------------------


def expected_q(q: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:
    """``sum_a pi(a|s) Q(s, a)``: ``(M, A)`` values and probabilities to ``(M,)``."""
    return (probs * q).sum(-1)


def scores(batch: Batch, psi: str, gamma: float, value: ValueNetwork | None,
           q: QNetwork | None) -> torch.Tensor:
    """``Psi_t`` for every row of the batch, shape ``(M,)``, without gradients.

    ``return``: ``G_t``; ``q``: ``Q_w(s_t, a_t)``; ``advantage``: ``Q_w(s_t, a_t) - V_v(s_t)``;
    ``td``: ``r_t + gamma (1 - terminated_t) V_v(s_{t+1}) - V_v(s_t)``.
    """
    with torch.no_grad():
        if psi == "return":
            return batch.returns.clone()
        if psi in ("q", "advantage"):
            assert q is not None  # the config builds the critics that psi reads
            q_taken = q(batch.obs).gather(1, batch.actions[:, None]).squeeze(1)
            if psi == "q":
                return q_taken
            assert value is not None
            return q_taken - value(batch.obs)
        if psi == "td":
            assert value is not None
            values = torch.stack([value(batch.obs), value(batch.next_obs)])  # (2, M)
            # td_errors takes (T, N): here each transition is a column of length T = 1.
            return td_errors(batch.rewards[None], values, batch.terminated[None], gamma)[0]
    raise ValueError(f"psi must be one of {', '.join(PSI_CHOICES)}, got {psi!r}")


def critic_targets(batch: Batch, gamma: float, policy: Policy, value: ValueNetwork | None,
                   q: QNetwork | None) -> dict[str, torch.Tensor]:
    """One-step TD targets ``(M,)`` for the critics that exist (``"value"``, ``"q"``)."""
    not_terminal = 1.0 - batch.terminated.float()
    targets = {}
    with torch.no_grad():
        if value is not None:
            targets["value"] = batch.rewards + gamma * not_terminal * value(batch.next_obs)
        if q is not None:
            # A Q critic exists only for discrete actions: the policy is categorical.
            probs = cast(Categorical, policy.distribution(batch.next_obs)).probs
            targets["q"] = batch.rewards + gamma * not_terminal * expected_q(
                q(batch.next_obs), probs)
    return targets


def actor_loss(log_probs: torch.Tensor, psi: torch.Tensor, entropy: torch.Tensor,
               ent_coef: float) -> torch.Tensor:
    """``-(1/M) sum_t Psi_t log pi(a_t|s_t) - c_H (1/M) sum_t H_t``; ``Psi`` is a constant.

    Args:
        log_probs, entropy: ``(M,)``, attached to the policy's graph.
        psi: ``(M,)`` the scores.
    """
    return -(log_probs * psi.detach()).mean() - ent_coef * entropy.mean()


# --- training --------------------------------------------------------------------------------


@dataclass(kw_only=True)
class TrainResult(RunOutcome):
    """What training returns: the actor, its critics, the logs and the reproducible spec."""

    policy: Policy
    value: ValueNetwork | None
    q: QNetwork | None
    log: EpisodeLog
    config: ActorCriticConfig
    policy_spec: PolicySpec
    updates: UpdateLog

    def checkpoint(self) -> dict:
        """A ``weights_only``-safe checkpoint dict (see ``rlcourse.algos.base``)."""
        return _checkpoint(self.policy_spec, self.policy.state_dict(), self.config,
                           self.selected_step)


def _checkpoint(spec: PolicySpec, state: dict, config: ActorCriticConfig,
                selected_step: int | None) -> dict:
    # The actor is the agent; the critics are training machinery and are not needed to act.
    return make_checkpoint("actor-critic", asdict(config), {"policy": (spec.to_dict(), state)},
                           selected_step)


def train(config: ActorCriticConfig, progress: bool | None = None,
          callbacks: Callbacks | None = None) -> TrainResult:
    """Train an actor-critic whose score is ``config.psi``.

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``rlcourse.training.Callbacks``).
    """
    label = f"actor-critic ({config.psi}) {config.env_id}"
    with TrainingSession(label, config, progress, callbacks) as session:
        envs = session.closing(make_vector_env(config.env_id, config.num_envs))
        observation_space, action_space = envs.single_observation_space, envs.single_action_space
        if not isinstance(action_space, gym.spaces.Discrete):
            raise ValueError(f"actor-critic needs Discrete actions, {config.env_id} has "
                             f"{action_space}")
        spec = policy_spec_for(observation_space, action_space, config.hidden_sizes,
                               config.activation)
        policy = build_policy(spec)
        actor_optimizer = torch.optim.Adam(policy.parameters(), lr=config.actor_lr)
        value = q = None
        if config.psi in ("advantage", "td"):
            value = ValueNetwork(ValueSpec(spec.obs_dim, list(config.critic_hidden_sizes),
                                             config.activation))
        if config.psi in ("q", "advantage"):
            q = QNetwork(spec.obs_dim, spec.act_dim, config.critic_hidden_sizes,
                         config.activation)
        critics = {"value": value, "q": q}
        critic_optimizers = {name: torch.optim.Adam(net.parameters(), lr=config.critic_lr)
                             for name, net in critics.items() if net is not None}
        if config.init_from:
            policy.load_state_dict(initial_weights(config.init_from, "actor-critic", "policy",
                                                   spec.to_dict()))
        stepper = VectorStepper(envs, config.seed, obs_dtype=np.float32)
        session.keep_best(
            evaluate=lambda: _greedy_evaluation(policy, config, observation_space, action_space),
            state=policy.state_dict,
            checkpoint=lambda steps, state: _checkpoint(spec, state, config, steps))
        updates = UpdateLog()
        session.track({"policy": policy, "actor_optimizer": actor_optimizer, "stepper": stepper,
                       "updates": updates, **{name: critics[name] for name in critic_optimizers},
                       **{f"{name}_optimizer": opt for name, opt in critic_optimizers.items()}})
        session.restore()
        while stepper.steps < config.total_steps:
            # 1. A batch of episode parts, each followed to its episode's end.
            batch = collect_batch(stepper, policy, config.gamma)
            # 2. The scores, from the critics as they are now.
            psi = scores(batch, config.psi, config.gamma, value, q)
            # 3. One step of the actor.
            distribution = policy.distribution(batch.obs)
            loss = actor_loss(distribution.log_prob(batch.actions), psi,
                              distribution.entropy(), config.ent_coef)
            actor_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = _clip(policy, config.max_grad_norm)
            actor_optimizer.step()
            # 4. The critics, towards one-step TD targets of the updated policy's batch.
            metrics = {"actor_loss": loss.item(), "psi_mean": psi.mean().item(),
                       "psi_std": psi.std().item() if len(psi) > 1 else 0.0,
                       "entropy": distribution.entropy().mean().item(),
                       "grad_norm": grad_norm, "batch_size": float(len(psi))}
            for name, optimizer in critic_optimizers.items():
                critic = critics[name]
                assert critic is not None  # critic_optimizers has the critics that exist
                metrics[f"{name}_loss"] = _fit_critic(batch, name, critic, optimizer,
                                                      policy, config)
            updates.add(stepper.steps, metrics)
            if session.report(stepper.steps, stepper.log):
                break
        session.finish(stepper.steps, restore=policy.load_state_dict)
    return TrainResult(policy=policy, value=value, q=q, log=stepper.log, config=config,
                       policy_spec=spec, updates=updates, **session.outcome())


def _clip(module: nn.Module, max_norm: float) -> float:
    """Clip the gradient's norm to ``max_norm`` (0: no clipping, NaN returned)."""
    if max_norm <= 0:
        return float("nan")
    return float(nn.utils.clip_grad_norm_(module.parameters(), max_norm))


def _fit_critic(batch: Batch, name: str, critic: nn.Module, optimizer: torch.optim.Optimizer,
                policy: Policy, config: ActorCriticConfig) -> float:
    """``critic_updates`` steps on the mean squared TD error; the mean loss as a number."""
    losses = []
    for _ in range(config.critic_updates):
        # Targets are recomputed each step (semi-gradient TD: they never carry a gradient).
        target = critic_targets(batch, config.gamma, policy,
                                cast(ValueNetwork, critic) if name == "value" else None,
                                cast(QNetwork, critic) if name == "q" else None)[name]
        if name == "value":
            prediction = critic(batch.obs)
        else:
            prediction = critic(batch.obs).gather(1, batch.actions[:, None]).squeeze(1)
        loss = nn.functional.mse_loss(prediction, target)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return float(np.mean(losses))


def _greedy_evaluation(policy: Policy, config: ActorCriticConfig, observation_space: gym.Space,
                       action_space: gym.Space) -> EvaluationResult:
    act = policy_act_fn(policy, observation_space, action_space, deterministic=True)
    return evaluate(act, config.env_id, config.eval_episodes, config.eval_seed)


# --- rebuilding a trained agent --------------------------------------------------------------


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained policy as ``actions = act_fn(observations)``: the most probable action by
    default, sampled with ``deterministic=False``."""
    return policy_act_fn_from_checkpoint(checkpoint, env_id, "actor-critic", deterministic)
