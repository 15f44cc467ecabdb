"""DDPG (Lillicrap et al. 2016) and TD3's three fixes (Fujimoto et al. 2018) as switches.

A deterministic actor ``mu_theta(s)`` (tanh-scaled into the action bounds) and a critic
``Q_w(s, a)`` learn off-policy from a replay memory of continuous actions:

    critic:  y_j = r_j + gamma (1 - terminated_j) Q_w'(s_{j+1}, mu_theta'(s_{j+1})),
             minimise  mean_j (Q_w(s_j, a_j) - y_j)^2;
    actor:   maximise  mean_j Q_w(s_j, mu_theta(s_j))  (the deterministic policy gradient,
             Silver et al. 2014: grad_theta J = E[grad_a Q_w(s, a)|_{a = mu(s)} grad_theta mu(s)]);
    targets: theta' <- tau theta + (1 - tau) theta',  w' <- tau w + (1 - tau) w'  (Polyak).

Only termination stops the bootstrap: BipedalWalker's fall (-100) terminates, its time limit
truncates, and a truncated transition bootstraps from its final observation.

TD3's fixes, each a switch of ``DDPGConfig`` so that they can be ablated one by one:

* ``clipped_double_q``: two critics; the target takes the smaller, ``min_i Q_wi'(s', a')``,
  which counters the overestimation that maximising a noisy critic causes;
* ``policy_delay = d``: the actor and the targets move once every ``d`` critic updates, so the
  actor climbs a critic that has had time to settle;
* ``target_policy_noise = sigma``: the target action is smoothed,
  ``a' = clip(mu_theta'(s') + clip(eps, -c, c), low, high)`` with ``eps ~ N(0, sigma^2)``, so
  the critic cannot exploit a narrow peak of its own. ``sigma`` and ``c`` are fractions of half
  the action range (TD3's 0.2 and 0.5 for actions in [-1, 1]).

Exploration adds noise to ``mu_theta(s)`` before clipping to the bounds: Gaussian
``N(0, (sigma (high - low) / 2)^2)`` or the Ornstein-Uhlenbeck process of the DDPG paper
(``x <- x + theta (0 - x) + sigma N(0, 1)``, reset at each episode's start); ``sigma`` is
constant, or falls linearly to ``exploration_final_sigma`` (the comparison report's DDPG
decayed its noise from 1.0 to 0.1). The first ``learning_starts`` steps act uniformly at
random, as TD3's code does. A curriculum (``init_from``) starts the actor from a saved agent's;
its critics start fresh, so the first steps act with that actor and the critics learn alone for
``critic_warmup_steps`` before the actor climbs them.

One iteration, top to bottom:
  1. act with exploration noise and store the transitions in the replay memory;
  2. after ``learning_starts`` steps, every ``train_freq`` steps: ``gradient_steps`` times,
     ``update(...)``: the critic step on a minibatch, and every ``policy_delay``-th time the
     actor step and the Polyak averaging of the targets;
  3. now and then, evaluate the deterministic policy and keep the best actor.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rlcourse.algos.base import initial_weights, make_checkpoint, network_entry
from rlcourse.algos.off_policy import OffPolicyConfig
from rlcourse.envs.vector import make_vector_env
from rlcourse.evaluation import ActFn, EvaluationResult, evaluate
from rlcourse.hyperparameters import defaults
from rlcourse.networks import DeterministicActor, DeterministicActorSpec, QCritic, observation_dim
from rlcourse.replay import ReplayBuffer, ReplaySample, valid_transitions
from rlcourse.runs import EpisodeLog
from rlcourse.training import (
    Callbacks,
    RunOutcome,
    TrainingSession,
    UpdateLog,
    VectorStep,
    VectorStepper,
    linear_schedule,
    soft_update,
)


@dataclass
class DDPGConfig(OffPolicyConfig):
    """Hyperparameters of DDPG, with TD3's switches off. Names follow Stable-Baselines3; the
    replay learner's settings are ``OffPolicyConfig``'s, those of every run ``RunConfig``'s."""

    env_id: str = "Pendulum-v1"
    total_steps: int = 100_000
    learning_starts: int = 10_000
    """Steps before learning starts, acting uniformly at random (with ``init_from``: the loaded
    actor's actions plus exploration noise, so the memory holds the states it reaches)."""
    critic_warmup_steps: int = 0
    """Steps after ``learning_starts`` in which only the critics learn (their targets follow);
    for ``init_from``, whose actor should climb a critic that has learnt its values first."""
    actor_learning_rate: float = 1e-3
    critic_learning_rate: float = 1e-3
    exploration_noise: str = "gaussian"
    """``gaussian`` or ``ornstein-uhlenbeck`` (the DDPG paper's)."""
    exploration_sigma: float = 0.1
    """Noise scale, as a fraction of half the action range (the initial one, with
    ``exploration_final_sigma``)."""
    exploration_final_sigma: float | None = None
    """With a value, the noise scale falls linearly from ``exploration_sigma`` to this over the
    first ``exploration_fraction`` of training (the comparison report's DDPG: 1.0 to 0.1);
    None keeps it constant."""
    exploration_fraction: float = 1.0
    """The share of ``total_steps`` over which a decaying noise scale falls."""
    ou_theta: float = 0.15
    """Mean reversion of the Ornstein-Uhlenbeck process (the DDPG paper's 0.15)."""
    clipped_double_q: bool = False
    """TD3: two critics, the target takes the smaller."""
    policy_delay: int = 1
    """TD3: critic updates per actor (and target) update (TD3: 2)."""
    target_policy_noise: float = 0.0
    """TD3: sigma of the target action's smoothing noise, a fraction of half the range
    (TD3: 0.2; 0 = off)."""
    target_noise_clip: float = 0.5
    """TD3: the smoothing noise is clipped to this fraction of half the range."""
    actor_hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    critic_hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])

    def checks(self) -> list[tuple[bool, str]]:
        """DDPG's own settings' ranges, after the shared ones."""
        return [
            *super().checks(),
            (self.critic_warmup_steps >= 0, "critic_warmup_steps must be non-negative"),
            (self.actor_learning_rate > 0, "actor_learning_rate must be positive"),
            (self.critic_learning_rate > 0, "critic_learning_rate must be positive"),
            (self.exploration_noise in ("gaussian", "ornstein-uhlenbeck"),
             "exploration_noise must be 'gaussian' or 'ornstein-uhlenbeck'"),
            (self.exploration_sigma >= 0, "exploration_sigma must be non-negative"),
            (self.exploration_final_sigma is None or self.exploration_final_sigma >= 0,
             "exploration_final_sigma must be non-negative (or None: constant noise)"),
            (0.0 < self.exploration_fraction <= 1.0, "exploration_fraction must lie in (0, 1]"),
            (0.0 <= self.ou_theta <= 1.0, "ou_theta must lie in [0, 1]"),
            (self.policy_delay >= 1, "policy_delay must be at least 1"),
            (self.target_policy_noise >= 0, "target_policy_noise must be non-negative"),
            (self.target_noise_clip >= 0, "target_noise_clip must be non-negative"),
            (all(h > 0 for h in self.actor_hidden_sizes + self.critic_hidden_sizes),
             "hidden_sizes must be positive"),
        ]


ACTION_SPACES = ("box",)
"""A deterministic actor needs continuous (``Box``) actions."""

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/ddpg.py.

DEFAULTS: dict[str, dict] = defaults("ddpg")


# --- the networks and one update ---------------------------------------------------------------


class Learner(nn.Module):
    """The actor, its critics (one, or two with clipped double-Q) and their target copies."""

    def __init__(self, obs_dim: int, action_low: np.ndarray, action_high: np.ndarray,
                 config: DDPGConfig) -> None:
        super().__init__()
        self.actor = DeterministicActor(DeterministicActorSpec(
            obs_dim, action_low.tolist(), action_high.tolist(), list(config.actor_hidden_sizes)))
        act_dim = len(action_low)
        self.critics = nn.ModuleList(
            QCritic(obs_dim, act_dim, config.critic_hidden_sizes)
            for _ in range(2 if config.clipped_double_q else 1))
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_targets = copy.deepcopy(self.critics).requires_grad_(False)

    @property
    def half_range(self) -> torch.Tensor:
        """``(high - low) / 2``, shape ``(act_dim,)``."""
        return (self.actor.high - self.actor.low) / 2


def critic_target(sample: ReplaySample, learner: Learner, config: DDPGConfig) -> torch.Tensor:
    """``y = r + gamma (1 - terminated) min_i Q_wi'(s', a')`` with ``a' = mu_theta'(s')``,
    smoothed and clipped to the bounds when ``target_policy_noise > 0``; shape ``(B,)``.

    Called without gradients.
    """
    next_actions = learner.actor_target(sample.next_obs)
    if config.target_policy_noise > 0:
        scale = learner.half_range
        noise = (torch.randn_like(next_actions) * config.target_policy_noise * scale)
        noise = torch.max(torch.min(noise, config.target_noise_clip * scale),
                          -config.target_noise_clip * scale)
        next_actions = torch.max(torch.min(next_actions + noise, learner.actor.high),
                                 learner.actor.low)
    next_q = torch.stack([critic(sample.next_obs, next_actions)
                          for critic in learner.critic_targets]).min(dim=0).values
    return sample.rewards + config.gamma * (1.0 - sample.terminated) * next_q


def actor_loss(learner: Learner, obs: torch.Tensor) -> torch.Tensor:
    """``-mean Q_w1(s, mu_theta(s))``: its gradient is the deterministic policy gradient. Only
    the actor's optimiser steps on it, so the critic does not move with it."""
    return -learner.critics[0](obs, learner.actor(obs)).mean()


UpdateFn = Callable[[ReplaySample, Learner, torch.optim.Optimizer, torch.optim.Optimizer,
                     "DDPGConfig", bool], dict[str, float]]
"""``metrics = update_fn(sample, learner, actor_optimizer, critic_optimizer, config,
update_actor)``: one update (the signature of ``ddpg_update``)."""


def ddpg_update(sample: ReplaySample, learner: Learner, actor_optimizer: torch.optim.Optimizer,
                critic_optimizer: torch.optim.Optimizer, config: DDPGConfig,
                update_actor: bool) -> dict[str, float]:
    """One critic step; with ``update_actor``, also one actor step and the Polyak averaging of
    every target network.

    Returns:
        ``critic_loss`` and ``q`` (the mean of ``Q_w1(s, a)`` over the minibatch), and, when the
        actor moved, ``actor_loss``.
    """
    with torch.no_grad():
        targets = critic_target(sample, learner, config)
    q_values = [critic(sample.obs, sample.actions) for critic in learner.critics]
    # One or two critics, so the sum is a tensor (never sum's start value 0).
    critic_loss = cast(torch.Tensor, sum(nn.functional.mse_loss(q, targets) for q in q_values))
    critic_optimizer.zero_grad(set_to_none=True)
    critic_loss.backward()
    critic_optimizer.step()
    metrics = {"critic_loss": critic_loss.item(), "q": q_values[0].mean().item()}
    if update_actor:
        loss = actor_loss(learner, sample.obs)
        actor_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        actor_optimizer.step()
        soft_update(learner.actor_target, learner.actor, config.tau)
        soft_update(learner.critic_targets, learner.critics, config.tau)
        metrics["actor_loss"] = loss.item()
    return metrics


# --- exploration -------------------------------------------------------------------------------


class ExplorationNoise:
    """Gaussian or Ornstein-Uhlenbeck noise for ``N`` environments, in action units."""

    def __init__(self, kind: str, sigma: float, theta: float, half_range: np.ndarray,
                 num_envs: int, rng: np.random.Generator) -> None:
        self.kind, self.theta, self.rng = kind, theta, rng
        self.half_range = np.asarray(half_range)
        self.scale = sigma * self.half_range
        self.state = np.zeros((num_envs, len(half_range)))

    def set_sigma(self, sigma: float) -> None:
        """Change the noise scale (a fraction of half the range) from the next sample on."""
        self.scale = sigma * self.half_range

    def state_dict(self) -> dict[str, Any]:
        """The OU process's state and the scale (the random stream is the trainer's)."""
        return {"state": self.state.copy(), "scale": np.array(self.scale, copy=True)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state_dict()``."""
        self.state = np.array(state["state"], dtype=np.float64, copy=True)
        self.scale = np.array(state["scale"], copy=True)

    def sample(self, starting: np.ndarray) -> np.ndarray:
        """Noise ``(N, act_dim)``; the OU process restarts at 0 where ``starting`` is True."""
        white = self.rng.standard_normal(self.state.shape)
        if self.kind == "gaussian":
            return white * self.scale
        self.state[starting] = 0.0
        self.state += -self.theta * self.state + white * self.scale
        return self.state.copy()


# --- training --------------------------------------------------------------------------------


@dataclass(kw_only=True)
class TrainResult(RunOutcome):
    """What training returns: the actor (and critics), their logs and settings."""

    learner: Learner
    log: EpisodeLog
    config: DDPGConfig
    updates: UpdateLog
    gradient_steps: int
    """Critic updates made (actor updates: one every ``policy_delay``)."""
    algo: str = "ddpg"

    @property
    def actor(self) -> DeterministicActor:
        """The deterministic policy ``mu_theta``."""
        return self.learner.actor

    def checkpoint(self) -> dict:
        """A ``weights_only``-safe checkpoint dict (see ``rlcourse.algos.base``)."""
        return actor_checkpoint(self.learner, self.learner.actor.state_dict(), self.config,
                                self.selected_step, self.algo)


def actor_spec(learner: Learner, config: DDPGConfig) -> DeterministicActorSpec:
    """What rebuilds the actor: its input size, bounds and hidden sizes."""
    return DeterministicActorSpec(cast(QCritic, learner.critics[0]).obs_dim,
                                  learner.actor.low.tolist(), learner.actor.high.tolist(),
                                  list(config.actor_hidden_sizes))


def actor_checkpoint(learner: Learner, actor_state: dict[str, torch.Tensor], config: DDPGConfig,
                     selected_step: int | None, algo: str) -> dict:
    """The checkpoint of a deterministic actor (DDPG's or TD3's)."""
    return make_checkpoint(algo, asdict(config),
                           {"actor": (actor_spec(learner, config).to_dict(), actor_state)},
                           selected_step)


def deterministic_act_fn(actor: DeterministicActor) -> ActFn:
    """``actions = act_fn(observations)``: ``mu_theta(s)``, always inside the bounds."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).numpy()

    return act


def deterministic_evaluation(actor: DeterministicActor, config: DDPGConfig) -> EvaluationResult:
    """``config.eval_episodes`` episodes of ``mu_theta(s)``, seeded from ``eval_seed``."""
    return evaluate(deterministic_act_fn(actor), config.env_id, config.eval_episodes,
                    config.eval_seed)


def build_learner(obs_dim: int, low: np.ndarray, high: np.ndarray, config: DDPGConfig,
                  algo: str) -> tuple[Learner, torch.optim.Optimizer, torch.optim.Optimizer]:
    """The actor, critics and targets (the actor and its target from ``config.init_from``'s
    actor where it names one; the critics always fresh), and Adam for the actor and for the
    critics."""
    learner = Learner(obs_dim, low, high, config)
    if config.init_from:
        state = initial_weights(config.init_from, algo, "actor",
                                actor_spec(learner, config).to_dict())
        learner.actor.load_state_dict(state)
        learner.actor_target.load_state_dict(state)
    actor_optimizer = torch.optim.Adam(learner.actor.parameters(), lr=config.actor_learning_rate)
    critic_optimizer = torch.optim.Adam(learner.critics.parameters(),
                                        lr=config.critic_learning_rate)
    return learner, actor_optimizer, critic_optimizer


def remember_flat(step: VectorStep, replay: ReplayBuffer) -> None:
    """Store a vector step's transitions with flat observations (the critic's input); the
    vector env's reset-only rows are left out."""
    if step.valid.any():
        transitions = valid_transitions(step)
        count = len(transitions)
        replay.add(replace(transitions, obs=transitions.obs.reshape(count, -1),
                           next_obs=transitions.next_obs.reshape(count, -1)))


def exploratory_actions(learner: Learner, obs: np.ndarray, steps: int, config: DDPGConfig,
                        noise: ExplorationNoise, starting: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
    """Actions ``(N, act_dim)`` for observations ``(N, obs_dim)``: uniform in the bounds for
    the first ``learning_starts`` steps (unless the actor was loaded by ``init_from``), then
    ``clip(mu_theta(s) + noise, low, high)`` with the noise's scale on its schedule."""
    low, high = learner.actor.low.numpy(), learner.actor.high.numpy()
    if steps < config.learning_starts and not config.init_from:
        return rng.uniform(low, high, size=(len(obs), len(low)))
    if config.exploration_final_sigma is not None:
        noise.set_sigma(linear_schedule(steps, config.total_steps, config.exploration_sigma,
                                        config.exploration_final_sigma,
                                        config.exploration_fraction))
    with torch.no_grad():
        actions = learner.actor(torch.from_numpy(obs)).numpy()
    return np.clip(actions + noise.sample(starting), low, high)


def train(config: DDPGConfig, progress: bool | None = None, callbacks: Callbacks | None = None,
          update_fn: UpdateFn | None = None, algo: str = "ddpg") -> TrainResult:
    """Train a deterministic actor with DDPG (TD3 with its switches on: ``rlcourse.algos.td3``).

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``rlcourse.training.Callbacks``).
        update_fn: replaces ``ddpg_update`` (a student's update step); see ``UpdateFn``.
        algo: the name written into the checkpoint (``ddpg`` or ``td3``).
    """
    update = update_fn or ddpg_update
    with TrainingSession(f"{algo} {config.env_id}", config, progress, callbacks) as session:
        rng = np.random.default_rng(config.seed)
        envs = session.closing(make_vector_env(config.env_id, config.num_envs))
        action_space = envs.single_action_space
        if not (isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1):
            raise ValueError(f"{algo} needs a 1-D Box action space, got {action_space}")
        low, high = action_space.low.astype(np.float32), action_space.high.astype(np.float32)
        obs_dim = observation_dim(envs.single_observation_space)
        learner, actor_optimizer, critic_optimizer = build_learner(obs_dim, low, high, config,
                                                                   algo)
        replay = ReplayBuffer(config.buffer_size, (obs_dim,), np.float32,
                              int(rng.integers(2**31)), action_shape=(len(low),),
                              action_dtype=np.float32)
        noise = ExplorationNoise(config.exploration_noise, config.exploration_sigma,
                                 config.ou_theta, (high - low) / 2, config.num_envs, rng)
        stepper = VectorStepper(envs, config.seed, obs_dtype=np.float32)
        session.keep_best(evaluate=lambda: deterministic_evaluation(learner.actor, config),
                          state=learner.actor.state_dict,
                          checkpoint=lambda steps, state: actor_checkpoint(learner, state, config,
                                                                           steps, algo))
        updates = UpdateLog(every=100)
        session.track({"learner": learner, "actor_optimizer": actor_optimizer,
                       "critic_optimizer": critic_optimizer, "rng": rng, "noise": noise,
                       "stepper": stepper, "updates": updates},
                      values=lambda: {"critic_updates": critic_updates,
                                      "round": steps_since_round, "starting": starting.copy()},
                      memories={"replay": replay})
        counters = session.restore() or {"critic_updates": 0, "round": 0,
                                         "starting": np.ones(config.num_envs, dtype=bool)}
        critic_updates, steps_since_round = counters["critic_updates"], counters["round"]
        starting = np.asarray(counters["starting"], dtype=bool)

        while stepper.steps < config.total_steps:
            # 1. Act: uniformly at first, then mu(s) plus exploration noise, in the bounds.
            obs = stepper.obs.reshape(config.num_envs, -1)
            actions = exploratory_actions(learner, obs, stepper.steps, config, noise, starting,
                                          rng)
            step = stepper.step(actions.astype(np.float32))
            remember_flat(step, replay)
            starting = ~step.valid | step.ended  # an env that just reset starts anew
            steps_since_round += int(step.valid.sum())

            # 2. Learn: critic every time, actor and targets every policy_delay-th time
            # (during the critics' warm-up only their targets, and not the actor, move).
            # (a run resumed without its memory waits until it holds a minibatch again)
            if stepper.steps >= config.learning_starts and len(replay) >= config.batch_size:
                warming_up = stepper.steps < config.learning_starts + config.critic_warmup_steps
                while steps_since_round >= config.train_freq:
                    steps_since_round -= config.train_freq
                    for _ in range(config.gradient_steps):
                        critic_updates += 1
                        delayed_turn = critic_updates % config.policy_delay == 0
                        metrics = update(replay.sample(config.batch_size), learner,
                                         actor_optimizer, critic_optimizer, config,
                                         delayed_turn and not warming_up)
                        if warming_up and delayed_turn:
                            soft_update(learner.critic_targets, learner.critics, config.tau)
                        updates.add(stepper.steps, metrics)
            else:
                steps_since_round = 0

            # 3. Report, and now and then evaluate the deterministic policy.
            if session.report(stepper.steps, stepper.log):
                break
        session.finish(stepper.steps, restore=learner.actor.load_state_dict)
    return TrainResult(learner=learner, log=stepper.log, config=config, updates=updates,
                       gradient_steps=critic_updates, algo=algo, **session.outcome())


# --- rebuilding a trained agent --------------------------------------------------------------


def actor_from_checkpoint(checkpoint: dict[str, Any], algo: str = "ddpg") -> DeterministicActor:
    """The actor saved by ``TrainResult.checkpoint()``, in eval mode."""
    spec, state = network_entry(checkpoint, "actor", algo)
    actor = DeterministicActor(spec)
    actor.load_state_dict(state)
    return actor.eval()


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained policy as ``actions = act_fn(observations)``. A deterministic policy has
    nothing to sample, so ``deterministic=False`` acts the same."""
    return deterministic_act_fn(actor_from_checkpoint(checkpoint, checkpoint.get("algo", "ddpg")))
