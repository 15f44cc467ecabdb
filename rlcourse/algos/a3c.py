"""A3C: asynchronous advantage actor-critic (Mnih et al. 2016, "Asynchronous Methods for Deep
Reinforcement Learning", Algorithm S3), with real worker processes.

``workers`` processes each own an environment (seeded ``seed + rank``) and a local copy of the
actor-critic; the global actor-critic and the optimiser's statistics live in shared memory.
Each worker repeats, without any lock (Hogwild, Recht et al. 2011):

  1. copy the global parameters into its local network, ``theta' <- theta``;
  2. roll out ``t_max`` steps, or up to the end of the episode;
  3. compute the n-step returns of the rollout, bootstrapped from ``V(s_{t_max})`` (from the
     final observation where a time limit truncated the episode; 0 where it terminated),

         R_t = r_t + gamma r_{t+1} + ... + gamma^{k-1} r_{t+k-1} + gamma^k V(s_{t+k}),

     the forward view of the n-step return (``gae_lambda = 1``; below 1, GAE(lambda));
  4. backpropagate lesson 05's loss ``-log pi(a_t|s_t) A_t + c_v (V(s_t) - R_t)^2 - c_H H`` in
     the local network, and apply the local gradients to the shared parameters with the shared
     optimiser (RMSProp with shared statistics, as in the paper, or a shared Adam), with a
     step size that can decay linearly to 0 along the shared step counter (``anneal_lr``, the
     paper's schedule).

A shared counter of environment steps stops every worker at ``total_steps``. The main process
reads the workers' episodes and update metrics from a queue, shows one progress bar, evaluates
a frozen copy of the shared network now and then (keep-best: the workers go on writing into
the shared one meanwhile, so the copy is what is kept) and returns what every trainer
returns, so the run directory, ``rlcourse evaluate`` and ``rlcourse video`` are the same as
for A2C.

Processes start with the ``fork`` method: a worker begins as a copy of the main process, so a
function defined in a notebook cell (a student's ``update_fn``) reaches it unchanged, and the
shared tensors are inherited without pickling. Each worker uses one torch thread. A worker that
raises or dies stops the whole run within a second with its error; Ctrl-C stops every worker
and returns what was learnt (the command line then saves it).
"""

from __future__ import annotations

import copy
import dataclasses
import multiprocessing as mp
import os
import queue as queue_module
import signal
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, cast

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rlcourse.advantages import generalized_advantages
from rlcourse.algos.a2c import a2c_loss
from rlcourse.algos.base import TrainingFailed
from rlcourse.algos.on_policy import (
    OnPolicyConfig,
    Rollout,
    RolloutRows,
    TrainResult,
    actor_critic_act_fn_from_checkpoint,
    actor_critic_checkpoint,
    actor_critic_from_checkpoint,
    actor_critic_spec,
    build_actor_critic,
    greedy_evaluation,
)
from rlcourse.envs.vector import check_env_id, make_vector_env
from rlcourse.evaluation import ActFn
from rlcourse.hyperparameters import defaults
from rlcourse.networks import ActorCritic, ActorCriticSpec
from rlcourse.runs import EpisodeLog
from rlcourse.seeding import seed_everything
from rlcourse.training import (
    Callbacks,
    TrainingSession,
    UpdateLog,
    VectorStepper,
    annealed,
    explained_variance,
    set_learning_rate,
)

START_METHOD: Final = "fork"
"""Workers are forked: they inherit the shared tensors and every function of the main process
(also one defined in a notebook). Available on Linux and macOS."""


@dataclass
class A3CConfig(OnPolicyConfig):
    """Hyperparameters of A3C (the paper's names in the notes); the settings every
    actor-critic has are ``OnPolicyConfig``'s, those of every run ``RunConfig``'s."""

    total_steps: int = 500_000
    """Environment steps to train for, over all workers (the paper's T_max)."""
    workers: int = 0
    """Actor-learner processes; 0 = one per CPU core."""
    t_max: int = 5
    """Steps per rollout (fewer where an episode ends first)."""
    optimizer: str = "rmsprop"
    """``rmsprop`` (shared statistics, the paper's) or ``adam`` (shared moments)."""
    rmsprop_alpha: float = 0.99
    rmsprop_eps: float = 1e-5
    ent_coef: float = 0.01
    """c_H, the weight of the entropy bonus (the paper's beta = 0.01)."""
    max_grad_norm: float = 40.0
    """Clip each worker's gradient norm to this (0 = no clipping)."""
    backend: str = "processes"
    """``processes`` (forked workers on this machine, Hogwild) or ``ray`` (Ray actors with a
    parameter server, on a local Ray instance or the cluster at ``address``)."""
    address: str = ""
    """With ``backend="ray"``: the cluster to join (``HOST:PORT``, or ``auto``); empty starts a
    local Ray instance with one CPU per worker."""

    def checks(self) -> list[tuple[bool, str]]:
        """A3C's own settings' ranges, after the shared ones. With ``anneal_lr`` a worker sets
        ``lr (1 - T / T_max)`` from the shared step counter ``T`` before each update (the
        paper's schedule)."""
        return [
            *super().checks(),
            (self.workers >= 0, "workers must be non-negative (0 = one per core)"),
            (self.t_max >= 1, "t_max must be at least 1"),
            (self.optimizer in ("rmsprop", "adam"), "optimizer must be 'rmsprop' or 'adam'"),
            (self.backend in ("processes", "ray"), "backend must be 'processes' or 'ray'"),
            (not self.address or self.backend == "ray", "address needs backend='ray'"),
        ]

    @property
    def worker_count(self) -> int:
        """The number of workers: ``workers``, or one per CPU core where it is 0."""
        return self.workers or os.cpu_count() or 1


ACTION_SPACES = ("discrete", "box")

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/a3c.py.

DEFAULTS: dict[str, dict] = defaults("a3c")


# --- shared optimisers ---------------------------------------------------------------------------


def share_optimizer_state(optimizer: torch.optim.Optimizer,
                          names: tuple[str, ...]) -> torch.optim.Optimizer:
    """Create the optimiser's per-parameter statistics now, in shared memory, so that every
    forked worker updates the same ones (PyTorch would create them lazily, per process)."""
    for group in optimizer.param_groups:
        for parameter in group["params"]:
            state = optimizer.state[parameter]
            state["step"] = torch.zeros(()).share_memory_()
            for name in names:
                state[name] = torch.zeros_like(parameter).share_memory_()
    return optimizer


def make_shared_optimizer(model: nn.Module, config: A3CConfig,
                          share: Callable[[torch.optim.Optimizer, tuple[str, ...]],
                                          torch.optim.Optimizer] | None = None
                          ) -> torch.optim.Optimizer:
    """Shared RMSProp (``g <- alpha g + (1 - alpha) grad^2``, ``theta <- theta - lr grad /
    sqrt(g + eps)``, with ``g`` shared by all workers: the paper's choice) or shared Adam.

    ``share(optimizer, names)`` puts the statistics in shared memory (default
    ``share_optimizer_state``; lesson 06's exercise passes the student's own).
    """
    share = share or share_optimizer_state
    optimizer: torch.optim.Optimizer
    if config.optimizer == "rmsprop":
        optimizer = torch.optim.RMSprop(model.parameters(), lr=config.learning_rate,
                                        alpha=config.rmsprop_alpha, eps=config.rmsprop_eps,
                                        foreach=False)
        return share(optimizer, ("square_avg",))
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate, foreach=False)
    return share(optimizer, ("exp_avg", "exp_avg_sq"))


# --- one worker's rollout and update -------------------------------------------------------------


def collect_worker_rollout(stepper: VectorStepper, model: ActorCritic, t_max: int,
                           action_space: gym.Space) -> Rollout:
    """Step one environment (a vector of one) until ``t_max`` transitions or an episode's end.

    The rollout may start with the reset-only step that follows an episode's end (its row is
    not valid), exactly as lesson 05's ``collect_rollout``.
    """
    rows = RolloutRows(stepper, model, action_space)
    transitions = 0
    while transitions < t_max:
        step = rows.play(torch.as_tensor(stepper.obs.reshape(1, -1)))
        transitions += int(step.valid.sum())
        if step.ended.any():
            break
    return rows.rollout(torch.as_tensor(stepper.obs.reshape(1, -1)))


UpdateFn = Callable[[ActorCritic, ActorCritic, torch.optim.Optimizer, Rollout, "A3CConfig"],
                    dict[str, float]]
"""``metrics = update_fn(local_model, global_model, optimizer, rollout, config)``: one
worker's update (the signature of ``a3c_update``)."""


OptimizerFn = Callable[[ActorCritic, "A3CConfig"], torch.optim.Optimizer]
"""``optimizer = optimizer_fn(global_model, config)``: the shared optimiser (the signature of
``make_shared_optimizer``)."""


def a3c_update(local_model: ActorCritic, global_model: ActorCritic,
               optimizer: torch.optim.Optimizer, rollout: Rollout,
               config: A3CConfig) -> dict[str, float]:
    """The loss of one rollout in the local network, its gradients applied to the shared one.

    ``optimizer`` holds the *global* parameters: the local gradients are handed to them
    (``global.grad = local.grad``) and the optimiser steps the shared tensors in place, with no
    lock.
    """
    steps = rollout.rewards.shape[0]
    flat_obs = rollout.obs.reshape(steps + 1, -1)
    distribution, all_values = local_model(flat_obs[:steps])
    with torch.no_grad():
        last_value = local_model.value(flat_obs[steps:])
    values = torch.cat([all_values.detach(), last_value]).reshape(steps + 1, 1)
    advantages = generalized_advantages(rollout.rewards, values, rollout.terminated,
                                        rollout.truncated, config.gamma, config.gae_lambda,
                                        rollout.valid)
    returns = advantages + values[:-1]
    valid = rollout.valid.reshape(-1)
    actions = rollout.actions.reshape(steps, *rollout.actions.shape[2:])
    loss, metrics = a2c_loss(distribution.log_prob(actions)[valid],
                             advantages.reshape(-1)[valid], all_values[valid],
                             returns.reshape(-1)[valid], distribution.entropy()[valid],
                             config.vf_coef, config.ent_coef)
    local_model.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = float("nan")
    if config.max_grad_norm > 0:
        grad_norm = float(nn.utils.clip_grad_norm_(local_model.parameters(),
                                                   config.max_grad_norm))
    for local, shared in zip(local_model.parameters(), global_model.parameters(), strict=True):
        shared.grad = local.grad  # this process's view of the shared parameter's gradient
    optimizer.step()
    metrics["explained_variance"] = explained_variance(all_values.detach()[valid],
                                                       returns.reshape(-1)[valid])
    metrics["grad_norm"] = grad_norm
    return metrics


def run_worker(rank: int, config: A3CConfig, spec: ActorCriticSpec, global_model: ActorCritic,
               optimizer: torch.optim.Optimizer, counter: Any, stop: Any, messages: Any,
               update_fn: UpdateFn | None = None) -> None:
    """One actor-learner: copy, roll out, update, until the shared counter reaches the budget.

    Sends ``("episode", rank, step, return, length)``, ``("update", rank, step, metrics)`` and,
    if anything raises, ``("error", rank, traceback)`` before exiting with code 1.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process handles Ctrl-C
    _die_with_parent()
    update = update_fn or a3c_update
    try:
        torch.set_num_threads(config.torch_threads)
        seed_everything(config.seed + rank)
        envs = make_vector_env(config.env_id, 1)
        stepper = VectorStepper(envs, config.seed + rank, obs_dtype=np.float32)
        local_model = ActorCritic(spec)
        reported = 0
        while not stop.is_set():
            local_model.load_state_dict(global_model.state_dict())
            before = stepper.steps
            rollout = collect_worker_rollout(stepper, local_model, config.t_max,
                                             envs.single_action_space)
            if config.anneal_lr:  # each process holds its own param_groups: set it here
                set_learning_rate(optimizer, annealed(config.learning_rate, counter.value,
                                                      config.total_steps))
            metrics = update(local_model, global_model, optimizer, rollout, config)
            with counter.get_lock():
                counter.value += stepper.steps - before
                total = counter.value
            log = stepper.log
            for i in range(reported, len(log)):
                messages.put(("episode", rank, total, log.returns[i], log.lengths[i]))
            reported = len(log)
            messages.put(("update", rank, total, metrics))
            if total >= config.total_steps:
                break
        stepper.close()
    except BaseException:  # noqa: BLE001  (report anything, then fail loudly)
        messages.put(("error", rank, traceback.format_exc()))
        messages.close()
        messages.join_thread()
        os._exit(1)


def _die_with_parent() -> None:
    """End this worker when the main process dies, even by SIGKILL (Linux): a worker left
    behind would keep training into shared memory nobody reads, and would hold the run
    directory's lock (inherited at the fork), so the run could not be resumed."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the daemon flag is all there is
        return
    if os.getppid() == 1:  # the main process died before the line above
        os._exit(1)


# --- training --------------------------------------------------------------------------------


class WorkerError(TrainingFailed):
    """A worker raised or was killed; the run was stopped."""


def train(config: A3CConfig, progress: bool | None = None, callbacks: Callbacks | None = None,
          update_fn: UpdateFn | None = None,
          optimizer_fn: OptimizerFn | None = None) -> TrainResult:
    """Train an actor-critic with ``config.worker_count`` asynchronous workers.

    Args:
        config: hyperparameters (validated first).
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``rlcourse.training.Callbacks``).
        update_fn: replaces ``a3c_update`` in every worker (a student's update); see
            ``UpdateFn``.
        optimizer_fn: ``optimizer = optimizer_fn(global_model, config)`` replaces
            ``make_shared_optimizer`` (a student's shared optimiser); its statistics must be in
            shared memory before the workers fork.

    Raises:
        WorkerError: a worker raised (its traceback is in the message) or was killed.

    With ``config.backend == "ray"`` the workers run as Ray actors instead
    (``rlcourse.algos.a3c_ray``); everything else is the same.
    """
    check_env_id(config.env_id)
    label = f"a3c {config.env_id} x{config.worker_count}" + (
        " (ray)" if config.backend == "ray" else "")
    with TrainingSession(label, config, progress, callbacks) as session:
        probe = gym.make(config.env_id)
        observation_space, action_space = probe.observation_space, probe.action_space
        probe.close()
        spec = actor_critic_spec(observation_space, action_space, config)
        global_model = build_actor_critic(spec, config, "a3c")
        # The workers keep writing into global_model while an evaluation plays (Hogwild), so
        # the evaluation plays a frozen copy, and that copy is what is kept when it is the best.
        evaluated_model = ActorCritic(spec)

        def evaluate_a_copy() -> Any:
            evaluated_model.load_state_dict(global_model.state_dict())
            return greedy_evaluation(evaluated_model, config, observation_space, action_space)

        session.keep_best(evaluate=evaluate_a_copy, state=evaluated_model.state_dict,
                          checkpoint=lambda steps, kept: actor_critic_checkpoint(
                              spec, kept, config, steps, None, "a3c"))
        log, updates = EpisodeLog(), UpdateLog(every=10 * config.worker_count)
        if config.backend == "ray":
            from rlcourse.algos.a3c_ray import run_on_ray as run_workers
        else:
            run_workers = run_worker_processes
        steps = run_workers(session, global_model, spec, log, updates, update_fn, optimizer_fn)
        session.finish(steps, restore=global_model.load_state_dict)
    return TrainResult(model=global_model, log=log, config=config, spec=spec, updates=updates,
                       algo="a3c", **session.outcome())


class SharedOptimizerState:
    """The shared optimiser's statistics for the resumable state: saved as its
    ``state_dict()``, and put back *into* the shared tensors (loading the optimiser's state
    the usual way would replace them with tensors the workers do not share)."""

    def __init__(self, optimizer: torch.optim.Optimizer) -> None:
        self.optimizer = optimizer

    def state_dict(self) -> dict[str, Any]:
        """A copy of the optimiser's state."""
        return copy.deepcopy(self.optimizer.state_dict())

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Copy the saved statistics into the shared tensors, in place."""
        parameters = [p for group in self.optimizer.param_groups for p in group["params"]]
        for index, saved in state["state"].items():
            for name, value in saved.items():
                target = self.optimizer.state[parameters[int(index)]][name]
                target.copy_(torch.as_tensor(value, dtype=target.dtype))
        for group, saved_group in zip(self.optimizer.param_groups, state["param_groups"],
                                      strict=True):
            group.update({k: v for k, v in saved_group.items() if k != "params"})


def run_worker_processes(session: TrainingSession, global_model: ActorCritic,
                         spec: ActorCriticSpec, log: EpisodeLog, updates: UpdateLog,
                         update_fn: UpdateFn | None, optimizer_fn: OptimizerFn | None) -> int:
    """Fork ``config.worker_count`` workers that train ``global_model`` in shared memory, and
    relay what they report (episodes into ``log``, metrics into ``updates``) to ``session``
    until the budget is spent or the session says stop; returns the steps taken.

    Raises:
        WorkerError: a worker raised or died; every worker is stopped first.
    """
    config = cast(A3CConfig, session.config)  # the session run_a3c opened
    context = mp.get_context(START_METHOD)
    global_model.share_memory()
    optimizer = (optimizer_fn or make_shared_optimizer)(global_model, config)
    counter, stop, messages = context.Value("q", 0), context.Event(), context.Queue()
    session.track({"model": global_model, "optimizer": SharedOptimizerState(optimizer),
                   "log": log, "updates": updates}, values=lambda: {"steps": counter.value})
    resumed = session.restore()
    if resumed is not None:  # the workers play new episodes, from seeds the run has not used
        counter.value = int(resumed["steps"])
        config = dataclasses.replace(config, seed=config.seed + 1_000 * config.worker_count
                                     + int(resumed["steps"]))
    workers = [context.Process(target=run_worker, daemon=True, name=f"a3c-worker-{rank}",
                               args=(rank, config, spec, global_model, optimizer, counter, stop,
                                     messages, update_fn))
               for rank in range(config.worker_count)]
    failure: str | None = None
    try:
        for worker in workers:
            worker.start()
        while True:
            try:
                message = messages.get(timeout=0.2)
            except queue_module.Empty:
                message = None
            if message is not None:
                kind, rank, steps = message[0], message[1], message[2]
                if kind == "episode":
                    log.add(steps, message[3], message[4], session.wall_s, rank)
                elif kind == "update":
                    updates.add(steps, message[3])
                elif kind == "error":
                    failure = f"worker {rank} raised:\n{steps}"
                    break
            dead = [w for w in workers if w.exitcode not in (None, 0)]
            if dead:
                failure = failure or _describe_death(dead[0], messages)
                break
            if (session.report(min(counter.value, config.total_steps), log)
                    or all(w.exitcode == 0 for w in workers)):
                break
    except KeyboardInterrupt:
        session.stopped_early_at_step = min(counter.value, config.total_steps)
    finally:
        stop.set()
        _stop_workers(workers)
    if failure is not None:
        raise WorkerError(f"A3C stopped: {failure}")
    return min(counter.value, config.total_steps)


def _describe_death(worker: Any, messages: Any) -> str:
    """The error a dead worker reported, or how it died."""
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:  # its last words may still be in the queue
        try:
            message = messages.get(timeout=0.1)
        except queue_module.Empty:
            continue
        if message[0] == "error":
            return f"worker {message[1]} raised:\n{message[2]}"
    code = worker.exitcode
    how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
    return f"{worker.name} {how}"


def _stop_workers(workers: list[Any], grace_s: float = 2.0) -> None:
    """Let the workers see the stop flag, then terminate and finally kill what is left."""
    deadline = time.monotonic() + grace_s
    for worker in workers:
        if worker.pid is not None:
            worker.join(max(deadline - time.monotonic(), 0.0))
    for worker in workers:
        if worker.is_alive():
            worker.terminate()
            worker.join(1.0)
        if worker.is_alive():
            worker.kill()
            worker.join()


# --- rebuilding a trained agent --------------------------------------------------------------


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained policy as ``actions = act_fn(observations)``: the most probable action by
    default, sampled with ``deterministic=False``."""
    return actor_critic_act_fn_from_checkpoint(checkpoint, env_id, deterministic, algo="a3c")


__all__ = ["A3CConfig", "ACTION_SPACES", "DEFAULTS", "START_METHOD", "TrainResult",
           "WorkerError", "a3c_update", "act_fn_from_checkpoint", "actor_critic_from_checkpoint",
           "collect_worker_rollout", "make_shared_optimizer", "run_worker", "train"]
