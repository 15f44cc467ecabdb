"""DQN: deep Q-learning with experience replay and a target network (Mnih et al. 2015).

The action-value function ``Q_theta(s, a)`` is fitted to the one-step TD target

    y_j = r_j + gamma * (1 - terminated_j) * max_a' Q_theta'(s_{j+1}, a'),

where ``theta'`` is a periodically refreshed copy of ``theta`` (the target network). Only
termination stops the bootstrap: a time limit (truncation) ends the episode, not the return, so
a truncated transition still bootstraps from ``s_{j+1}``. The loss is the Huber loss
``L_delta(y_j - Q_theta(s_j, a_j))`` averaged over a minibatch (quadratic within ``delta = 1``,
linear outside: the paper's "error clipping").

One iteration, top to bottom:
  1. epsilon-greedy: with probability ``epsilon_t`` a uniform action, else
     ``argmax_a Q_theta(s_t, a)``; ``epsilon_t`` falls linearly from ``exploration_initial_eps``
     to ``exploration_final_eps`` over the first ``exploration_fraction * total_steps`` steps;
  2. step ``num_envs`` environments in lockstep and store their transitions in the replay
     memory ``D`` (capacity ``buffer_size``);
  3. after ``learning_starts`` steps, every ``train_freq`` steps: ``gradient_steps`` times, sample
     a minibatch of ``batch_size`` from ``D``, compute ``y``, take one Adam step on the loss with
     the gradient's norm clipped to ``max_grad_norm``;
  4. every ``target_update_interval`` steps copy ``theta' <- theta`` (or, with ``tau < 1``, after
     every gradient step ``theta' <- tau theta + (1 - tau) theta'``).

Options, each one line of the target or the network:
  * ``double`` (van Hasselt et al. 2016): the online network chooses, the target network rates,
    ``y = r + gamma (1 - terminated) Q_theta'(s', argmax_a Q_theta(s', a))``;
  * ``dueling`` (Wang et al. 2016): ``Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')``;
  * ``n_step``: ``y = sum_{k<m} gamma^k r_{j+k} + gamma^m (1 - terminated) max_a Q'(s_{j+m}, a)``
    with ``m = n`` or fewer at an episode's end (``rlcourse.replay.NStepAccumulator``).

Keeping the best network: with ``eval_interval > 0`` the greedy policy is played every
``eval_interval`` steps and at the end on the same ``eval_episodes`` episodes, and ``train``
returns the network with the best mean return (a greedy policy can get worse with training).

Pixel observations (``(4, 84, 84)`` uint8, e.g. ``rlcourse/FlappyBirdPixels-v0``) select the
convolutional network of the Nature paper and the frame-efficient replay memory.

Steps are environment steps summed over the vector's copies. Gymnasium's vector environments
reset a finished copy on the *next* call to ``step`` (that call's action is ignored); those
reset-only steps are not transitions, so they are neither stored nor counted.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import rlcourse.envs.flappy  # noqa: F401  (registers the course's Flappy Bird ids)
from rlcourse.algos.base import initial_weights, make_checkpoint, network_entry
from rlcourse.algos.off_policy import OffPolicyConfig
from rlcourse.envs.vector import make_vector_env
from rlcourse.evaluation import ActFn, EvaluationResult, evaluate
from rlcourse.hyperparameters import defaults
from rlcourse.networks import QNetwork, QNetworkSpec, q_network_spec_for
from rlcourse.replay import (
    FrameStackReplay,
    NStepAccumulator,
    ReplayBuffer,
    ReplaySample,
    valid_transitions,
)
from rlcourse.runs import EpisodeLog
from rlcourse.training import (
    Callbacks,
    RunOutcome,
    TrainingSession,
    UpdateLog,
    VectorStep,
    VectorStepper,
    annealed,
    linear_schedule,
    set_learning_rate,
    soft_update,
)


@dataclass
class DQNConfig(OffPolicyConfig):
    """Hyperparameters of DQN.

    Names follow Stable-Baselines3, with the paper's name in the field's note (the replay
    learner's settings are ``OffPolicyConfig``'s, those of every run ``RunConfig``'s). The
    defaults are the DQN of the DQN/A3C/DDPG comparison report (learning rate 1e-4, minibatch
    32, gamma 0.99, a replay memory of 50,000) and Mnih et al. 2015's update frequency of 4;
    ``DEFAULTS`` holds what is tuned per environment.

    The paper's names of the replay learner's settings: ``buffer_size`` is N, the replay
    memory's capacity (one environment for pixel input); ``learning_starts`` the replay start
    size, steps of uniform-random play; ``train_freq`` the update frequency.
    """

    total_steps: int = 100_000
    learning_rate: float = 1e-4
    """Adam step size (the paper's alpha)."""
    adam_eps: float = 1e-8
    batch_size: int = 32
    buffer_size: int = 50_000
    learning_starts: int = 1_000
    train_freq: int = 4
    target_update_interval: int = 1_000
    """C: environment steps between hard copies theta' <- theta (ignored when tau < 1)."""
    tau: float = 1.0
    """1 = hard updates every ``target_update_interval`` steps; below 1, a soft update after
    every gradient step."""
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    exploration_fraction: float = 0.1
    """Fraction of ``total_steps`` over which epsilon falls linearly."""
    max_grad_norm: float = 10.0
    """Clip the gradient's norm to this value (0 = no clipping)."""
    loss: str = "huber"
    """``huber`` (smooth L1, delta 1) or ``mse``."""
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    """Widths of the MLP's hidden layers (vector observations)."""
    double: bool = False
    dueling: bool = False
    n_step: int = 1
    anneal_lr: bool = False
    """Decay the learning rate linearly to 0 over ``total_steps`` (settles the final Q)."""

    def checks(self) -> list[tuple[bool, str]]:
        """DQN's own settings' ranges, after the shared ones."""
        return [
            *super().checks(),
            (self.learning_rate > 0, "learning_rate must be positive"),
            (self.adam_eps > 0, "adam_eps must be positive"),
            (self.buffer_size >= self.num_envs * self.n_step,
             "buffer_size must hold at least one step of every copy"),
            (self.target_update_interval >= 1, "target_update_interval must be at least 1"),
            (0.0 <= self.exploration_final_eps <= 1.0, "exploration_final_eps must lie in [0, 1]"),
            (0.0 <= self.exploration_initial_eps <= 1.0,
             "exploration_initial_eps must lie in [0, 1]"),
            (0.0 <= self.exploration_fraction <= 1.0, "exploration_fraction must lie in [0, 1]"),
            (self.max_grad_norm >= 0, "max_grad_norm must be non-negative"),
            (self.loss in ("huber", "mse"), "loss must be 'huber' or 'mse'"),
            (len(self.hidden_sizes) >= 1 and all(h > 0 for h in self.hidden_sizes),
             "hidden_sizes must list at least one positive width"),
            (self.n_step >= 1, "n_step must be at least 1"),
        ]


ACTION_SPACES = ("discrete",)
"""DQN picks ``argmax_a Q(s, a)`` over a finite set of actions."""

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/dqn.py.

DEFAULTS: dict[str, dict] = defaults("dqn")


# --- the pieces of one update --------------------------------------------------------------


TargetFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor,
                     torch.Tensor, float], torch.Tensor]
"""``targets (B,) = target_fn(rewards, next_q_target, next_q_online, terminated, n_steps,
gamma)``: the signature of ``bootstrapped_target`` and of ``train``'s ``target_fn``."""


def dqn_target(rewards: torch.Tensor, next_q_values: torch.Tensor, terminated: torch.Tensor,
               gamma: float | torch.Tensor) -> torch.Tensor:
    """The DQN target ``y_j = r_j + gamma (1 - terminated_j) max_a Q_theta'(s_{j+1}, a)``.

    Only termination stops the bootstrap; a truncated transition (a time limit) is passed in
    with ``terminated`` False and bootstraps like any other.

    Args:
        rewards: ``(B,)`` float.
        next_q_values: ``(B, A)``: the target network's ``Q_theta'(s_{j+1}, .)``.
        terminated: ``(B,)`` bool (or 0/1 float): ``s_{j+1}`` is terminal.
        gamma: the discount, a float or a ``(B,)`` tensor (``gamma^n`` for n-step transitions).

    Returns:
        ``(B,)``, the dtype of ``rewards``.
    """
    not_terminal = 1.0 - terminated.to(rewards.dtype)
    return rewards + gamma * not_terminal * next_q_values.max(dim=1).values


def double_dqn_target(rewards: torch.Tensor, next_q_online: torch.Tensor,
                      next_q_target: torch.Tensor, terminated: torch.Tensor,
                      gamma: float | torch.Tensor) -> torch.Tensor:
    """The Double DQN target: the online network chooses, the target network rates,

        a*_j = argmax_a Q_theta(s_{j+1}, a),
        y_j = r_j + gamma (1 - terminated_j) Q_theta'(s_{j+1}, a*_j).

    Args:
        rewards, terminated, gamma: as in ``dqn_target``.
        next_q_online: ``(B, A)``: the online network's ``Q_theta(s_{j+1}, .)``.
        next_q_target: ``(B, A)``: the target network's ``Q_theta'(s_{j+1}, .)``.

    Returns:
        ``(B,)``, the dtype of ``rewards``.
    """
    best = next_q_online.argmax(dim=1, keepdim=True)  # (B, 1)
    not_terminal = 1.0 - terminated.to(rewards.dtype)
    return rewards + gamma * not_terminal * next_q_target.gather(1, best).squeeze(1)


def bootstrapped_target(rewards: torch.Tensor, next_q_target: torch.Tensor,
                        next_q_online: torch.Tensor | None, terminated: torch.Tensor,
                        n_steps: torch.Tensor, gamma: float) -> torch.Tensor:
    """The package's ``target_fn``: ``y = r + gamma^n (1 - terminated) Q_theta'(s', a*)``.

    ``a*`` is chosen by ``next_q_target`` itself (DQN) or, when ``next_q_online`` is given, by
    the online network (Double DQN). An n-step transition's discount is ``gamma^n``.

    Args:
        rewards, n_steps: ``(B,)`` float; terminated: ``(B,)`` bool.
        next_q_target, next_q_online: ``(B, A)`` (``next_q_online`` None for plain DQN).

    Returns:
        ``(B,)`` float32.
    """
    discount = gamma**n_steps  # (B,)
    if next_q_online is None:
        return dqn_target(rewards, next_q_target, terminated, discount)
    return double_dqn_target(rewards, next_q_online, next_q_target, terminated, discount)


def td_target(rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor,
              n_steps: torch.Tensor, gamma: float, target_net: nn.Module,
              online_net: nn.Module | None = None,
              target_fn: TargetFn | None = None) -> torch.Tensor:
    """The TD target ``y`` for a minibatch, with no gradient.

    ``y = r + gamma^n (1 - terminated) Q_theta'(s', a*)`` with
    ``a* = argmax_a Q_theta'(s', a)`` (DQN) or, given ``online_net``,
    ``a* = argmax_a Q_theta(s', a)`` (Double DQN). Truncation is not an argument: a truncated
    transition bootstraps like any other.

    Args:
        rewards, terminated, n_steps: ``(B,)`` float32.
        next_obs: ``(B, *obs_shape)``.
        target_fn: computes ``y`` from the next states' Q-values in place of
            ``bootstrapped_target`` (an exercise's function, say); see ``TargetFn``.

    Returns:
        ``(B,)`` float32.
    """
    with torch.no_grad():
        next_q_target = target_net(next_obs)  # (B, A)
        next_q_online = None if online_net is None else online_net(next_obs)  # (B, A)
        targets = (target_fn or bootstrapped_target)(rewards, next_q_target, next_q_online,
                                                    terminated.bool(), n_steps, gamma)
    if not isinstance(targets, torch.Tensor) or targets.shape != rewards.shape:
        shape = tuple(targets.shape) if isinstance(targets, torch.Tensor) else type(targets)
        raise ValueError(f"target_fn must return a tensor of shape {tuple(rewards.shape)} "
                         f"(one target per transition), got {shape}")
    return targets.to(rewards.dtype)


def q_loss(q_net: nn.Module, batch: ReplaySample, targets: torch.Tensor,
           loss: str = "huber") -> torch.Tensor:
    """``mean_j L(y_j - Q_theta(s_j, a_j))`` with ``L`` Huber (delta 1) or squared; a scalar."""
    q_taken = q_net(batch.obs).gather(1, batch.actions.unsqueeze(1)).squeeze(1)  # (B,)
    return td_loss(q_taken, targets, loss)


def td_loss(q_taken: torch.Tensor, targets: torch.Tensor, loss: str = "huber") -> torch.Tensor:
    """``mean_j L(y_j - q_j)`` over ``(B,)`` tensors, ``L`` Huber (delta 1) or squared."""
    if loss == "huber":
        return nn.functional.smooth_l1_loss(q_taken, targets)
    return nn.functional.mse_loss(q_taken, targets)


def epsilon_greedy_actions(q_values: torch.Tensor, epsilon: float, uniform: torch.Tensor,
                           random_actions: torch.Tensor) -> torch.Tensor:
    """Epsilon-greedy given the random draws: ``a_i = random_actions_i`` if
    ``uniform_i < epsilon``, else ``argmax_a q_values[i, a]`` (the first of tied maxima).

    Args:
        q_values: ``(N, A)``; uniform: ``(N,)`` draws from U[0, 1);
        random_actions: ``(N,)`` int64 draws from U{0, ..., A-1}.

    Returns:
        ``(N,)`` int64.
    """
    greedy = q_values.argmax(dim=1)  # torch returns the first index of tied maxima
    return torch.where(uniform < epsilon, random_actions, greedy)


def epsilon_greedy(q_net: nn.Module, obs: np.ndarray, epsilon: float, num_actions: int,
                   rng: np.random.Generator) -> np.ndarray:
    """Actions ``(N,)`` for observations ``(N, *obs_shape)``: uniform with probability
    ``epsilon``, else ``argmax_a Q(s, a)`` (``epsilon_greedy_actions`` on ``rng``'s draws)."""
    uniform = rng.random(len(obs))
    actions = rng.integers(0, num_actions, size=len(obs))
    if (uniform < epsilon).all():  # during warm-up every action is random: skip the forward pass
        return actions
    with torch.no_grad():
        q_values = q_net(torch.as_tensor(obs))
    return epsilon_greedy_actions(q_values, epsilon, torch.from_numpy(uniform),
                                  torch.from_numpy(actions)).numpy()


# --- one update -----------------------------------------------------------------------------

ReplayMemory = ReplayBuffer | FrameStackReplay
UpdateFn = Callable[[ReplayMemory, QNetwork, QNetwork, torch.optim.Optimizer, "DQNConfig"],
                    dict[str, float]]
"""``metrics = update_fn(replay, q_net, target_net, optimizer, config)``: one gradient step
(the signature of ``dqn_update`` and of ``train``'s ``update_fn``)."""


def dqn_update(replay: ReplayMemory, q_net: QNetwork, target_net: QNetwork,
               optimizer: torch.optim.Optimizer, config: DQNConfig,
               target_fn: TargetFn | None = None) -> dict[str, float]:
    """One gradient step of DQN on a minibatch from ``replay``:

        sample B transitions ~ U(D);  y_j = r_j + gamma^n_j (1 - terminated_j) Q_theta'(s'_j, a*_j)
        theta <- theta - alpha grad_theta mean_j L(y_j - Q_theta(s_j, a_j))
        theta' <- tau theta + (1 - tau) theta'   (only when tau < 1; hard copies are the loop's)

    with ``a*`` chosen by the online network when ``config.double``, the gradient's norm
    clipped to ``config.max_grad_norm`` and ``L`` the Huber or squared loss.

    Returns:
        ``{"loss", "mean_q", "grad_norm"}``: the loss, the mean of ``Q_theta(s_j, a_j)``
        (which a diverging or overestimating Q shows first) and the gradient's norm before
        clipping (NaN without clipping).
    """
    batch = replay.sample(config.batch_size)
    targets = td_target(batch.rewards, batch.next_obs, batch.terminated, batch.n_steps,
                        config.gamma, target_net, q_net if config.double else None, target_fn)
    q_taken = q_net(batch.obs).gather(1, batch.actions.unsqueeze(1)).squeeze(1)  # (B,)
    loss = td_loss(q_taken, targets, config.loss)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = float("nan")
    if config.max_grad_norm > 0:
        grad_norm = float(nn.utils.clip_grad_norm_(q_net.parameters(), config.max_grad_norm))
    optimizer.step()
    if config.tau < 1.0:
        soft_update(target_net, q_net, config.tau)
    return {"loss": loss.item(), "mean_q": q_taken.detach().mean().item(),
            "grad_norm": grad_norm}


# --- training ------------------------------------------------------------------------------


@dataclass(kw_only=True)
class TrainResult(RunOutcome):
    """What training returns: the online Q-network, its logs and its reproducible spec."""

    q_net: QNetwork
    log: EpisodeLog
    config: DQNConfig
    network_spec: QNetworkSpec
    updates: UpdateLog = field(default_factory=UpdateLog)
    """The mean loss, Q and gradient norm of every 100 gradient steps."""

    def checkpoint(self) -> dict:
        """A ``weights_only``-safe checkpoint dict (see ``rlcourse.algos.base``)."""
        return dqn_checkpoint(self.network_spec, self.q_net.state_dict(), self.config,
                              self.selected_step)


def dqn_checkpoint(network_spec: QNetworkSpec, q_state: dict[str, torch.Tensor],
                   config: DQNConfig, selected_step: int | None) -> dict:
    """The checkpoint dict that ``q_network_from_checkpoint`` reads (``weights_only``-safe)."""
    return make_checkpoint("dqn", asdict(config), {"q": (network_spec.to_dict(), q_state)},
                           selected_step)


def greedy_evaluation(q_net: QNetwork, config: DQNConfig) -> EvaluationResult:
    """``config.eval_episodes`` episodes of ``argmax_a Q(s, a)`` seeded from ``eval_seed``."""
    return evaluate(q_network_act_fn(q_net), config.env_id, config.eval_episodes,
                    config.eval_seed)


def train(config: DQNConfig, progress: bool | None = None, callbacks: Callbacks | None = None,
          target_fn: TargetFn | None = None, update_fn: UpdateFn | None = None) -> TrainResult:
    """Train a Q-network with DQN (and its Double / Dueling / n-step options).

    With ``config.eval_interval``, the greedy policy ``argmax_a Q_theta(s, a)`` is evaluated
    every ``eval_interval`` steps and at the end, on the same ``eval_episodes`` episodes each
    time, and the network with the best mean return is returned (``rlcourse.training.KeepBest``).

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``rlcourse.training.Callbacks``).
        target_fn: ``targets (B,) = target_fn(rewards, next_q_target, next_q_online,
            terminated, n_steps, gamma)`` replaces ``bootstrapped_target`` (an exercise plugs a
            student's target in here); see ``TargetFn``. Called without gradients.
        update_fn: replaces ``dqn_update`` (a student's whole update step); see ``UpdateFn``.
    """
    if update_fn is not None and target_fn is not None:
        raise ValueError("pass update_fn or target_fn, not both: update_fn computes its own "
                         "targets")
    update: UpdateFn = update_fn or partial(dqn_update, target_fn=target_fn)
    with TrainingSession(f"dqn {config.env_id}", config, progress, callbacks) as session:
        rng = np.random.default_rng(config.seed)
        envs = session.closing(make_vector_env(config.env_id, config.num_envs))
        spec = q_network_spec_for(envs.single_observation_space, envs.single_action_space,
                                  config.hidden_sizes, config.dueling)
        q_net, target_net, optimizer = build_q_networks(spec, config)
        replay = _replay_memory(config, spec, seed=int(rng.integers(2**31)))
        n_step = (NStepAccumulator(config.n_step, config.gamma, config.num_envs)
                  if config.n_step > 1 else None)
        stepper = VectorStepper(envs, config.seed,
                                obs_dtype=None if spec.kind == "conv" else np.float32)
        session.keep_best(evaluate=lambda: greedy_evaluation(q_net, config),
                          state=q_net.state_dict,
                          checkpoint=lambda steps, state: dqn_checkpoint(spec, state, config,
                                                                         steps))
        updates = UpdateLog(every=100)
        session.track({"q": q_net, "target": target_net, "optimizer": optimizer, "rng": rng,
                       "stepper": stepper, "updates": updates,
                       **({} if n_step is None else {"n_step": n_step})},
                      values=lambda: {"round": steps_since_round, "sync": steps_since_sync},
                      memories={"replay": replay})
        counters = session.restore() or {"round": 0, "sync": 0}
        steps_since_round, steps_since_sync = counters["round"], counters["sync"]

        while stepper.steps < config.total_steps:
            # 1. Act epsilon-greedily and remember the transitions.
            epsilon = linear_schedule(stepper.steps, config.total_steps,
                                      config.exploration_initial_eps,
                                      config.exploration_final_eps, config.exploration_fraction)
            actions = epsilon_greedy(q_net, stepper.obs, epsilon, spec.num_actions, rng)
            step = stepper.step(actions)
            remember(step, replay, n_step)
            new_steps = int(step.valid.sum())
            steps_since_round += new_steps
            steps_since_sync += new_steps

            # 2. Learn every train_freq steps after warm-up and once the memory holds a minibatch.
            if stepper.steps >= config.learning_starts and len(replay) >= config.batch_size:
                if config.anneal_lr:
                    set_learning_rate(optimizer, annealed(config.learning_rate, stepper.steps,
                                                          config.total_steps))
                while steps_since_round >= config.train_freq:
                    steps_since_round -= config.train_freq
                    for _ in range(config.gradient_steps):
                        updates.add(stepper.steps,
                                    update(replay, q_net, target_net, optimizer, config))
            else:
                steps_since_round = 0  # the first round comes train_freq steps after it
            # 3. Hard target updates every C steps (soft ones are part of the update).
            if config.tau == 1.0 and steps_since_sync >= config.target_update_interval:
                steps_since_sync = 0
                target_net.load_state_dict(q_net.state_dict())

            # 4. Report, and now and then evaluate the greedy policy.
            if session.report(stepper.steps, stepper.log, eps=f"{epsilon:.2f}"):
                break
        session.finish(stepper.steps, restore=q_net.load_state_dict)
    return TrainResult(q_net=q_net, log=stepper.log, config=config, network_spec=spec,
                       updates=updates, **session.outcome())


def build_q_networks(spec: QNetworkSpec, config: DQNConfig
                     ) -> tuple[QNetwork, QNetwork, torch.optim.Optimizer]:
    """The online network ``theta`` (from ``config.init_from``'s where it names one), its
    target copy ``theta'`` (no gradients) and Adam over ``theta``."""
    q_net = QNetwork(spec)
    if config.init_from:
        q_net.load_state_dict(initial_weights(config.init_from, "dqn", "q", spec.to_dict()))
    target_net = copy.deepcopy(q_net).requires_grad_(False)
    # fused: one kernel for the whole parameter update, measurably faster for small nets.
    optimizer = torch.optim.Adam(q_net.parameters(), lr=config.learning_rate,
                                 eps=config.adam_eps, fused=True)
    return q_net, target_net, optimizer


def remember(step: VectorStep, replay: ReplayMemory, n_step: NStepAccumulator | None) -> None:
    """Store a vector step's transitions (their n-step sums, with ``n_step``); the vector env's
    reset-only rows are not transitions and are left out."""
    if n_step is not None:
        transitions = n_step.add(step)
        if transitions is not None:
            replay.add(transitions)
    elif step.valid.any():
        replay.add(valid_transitions(step))


def _replay_memory(config: DQNConfig, spec: QNetworkSpec, seed: int) -> ReplayMemory:
    """Frames stored once for pixels (one environment, 1-step targets), whole observations
    otherwise."""
    if spec.kind == "conv":
        if config.num_envs != 1 or config.n_step != 1:
            raise ValueError("pixel input uses the frame-stack replay memory, which takes one "
                             f"environment and 1-step targets (got num_envs={config.num_envs}, "
                             f"n_step={config.n_step})")
        return FrameStackReplay(config.buffer_size, (spec.obs_shape[1], spec.obs_shape[2]),
                                spec.obs_shape[0], seed)
    return ReplayBuffer(config.buffer_size, tuple(spec.obs_shape), np.float32, seed)


# --- rebuilding a trained agent --------------------------------------------------------------


def q_network_from_checkpoint(checkpoint: dict[str, Any]) -> QNetwork:
    """The online Q-network saved by ``TrainResult.checkpoint()``, in eval mode."""
    spec, state = network_entry(checkpoint, "q", "dqn")
    q_net = QNetwork(spec)
    q_net.load_state_dict(state)
    return q_net.eval()


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained agent as ``actions (N,) = act_fn(observations (N, *obs_shape))``.

    Greedy, ``argmax_a Q(s, a)``, by default; with ``deterministic=False`` epsilon-greedy with
    the run's final epsilon (the behaviour policy at the end of training).
    """
    q_net = q_network_from_checkpoint(checkpoint)
    env = gym.make(env_id)
    try:
        expected = q_network_spec_for(env.observation_space, env.action_space,
                                      q_net.spec.hidden_sizes, q_net.spec.dueling)
    finally:
        env.close()
    if expected.obs_shape != q_net.spec.obs_shape:
        raise ValueError(f"the checkpoint's network takes observations of shape "
                         f"{q_net.spec.obs_shape}, but {env_id} gives {expected.obs_shape}")
    epsilon = 0.0 if deterministic else float(
        checkpoint.get("config", {}).get("exploration_final_eps", 0.05))
    return q_network_act_fn(q_net, epsilon)


def q_network_act_fn(q_net: QNetwork, epsilon: float = 0.0, seed: int = 0) -> ActFn:
    """``actions (N,) = act_fn(observations (N, *obs_shape))``: epsilon-greedy on ``q_net``
    (greedy, ``argmax_a Q(s, a)``, at the default ``epsilon = 0``), its draws seeded by
    ``seed``; observations are cast to the network's input dtype."""
    rng = np.random.default_rng(seed)
    dtype = np.uint8 if q_net.spec.kind == "conv" else np.float32

    def act(obs: np.ndarray) -> np.ndarray:
        return epsilon_greedy(q_net, np.asarray(obs, dtype=dtype), epsilon,
                              q_net.spec.num_actions, rng)

    return act
