"""What every trainer needs: the settings every run has (``RunConfig``), the training session
that owns a run's bookkeeping (``TrainingSession``), stepping a vector env, schedules, target
networks, keep-best evaluation and a log of updates.

Each algorithm file (``rlcourse/algos/*.py``) reads top to bottom as its setup and then the
numbered steps of its pseudocode; the pieces here are the ones that would otherwise be copied
into every one of them. A trainer is written as::

    with TrainingSession("dqn", config, progress, callbacks) as session:
        stepper = session.closing(VectorStepper(envs, config.seed))
        session.keep_best(evaluate, state, checkpoint)
        while stepper.steps < config.total_steps:
            ...one iteration of the algorithm...
            if session.report(stepper.steps, stepper.log):
                break
        session.finish(stepper.steps, restore=q_net.load_state_dict)
    return TrainResult(q_net, ..., **session.outcome())

Gymnasium's vector environments reset a finished copy on the *next* call to ``step``
("next-step autoreset"): the step that ends an episode returns the episode's final observation,
and the following call ignores that copy's action, resets it and returns its first observation.
``VectorStepper`` marks those reset-only steps invalid, so a trainer never mistakes them for
transitions, and counts only real steps. A transition ``t`` of copy ``i`` is then always
``(obs[i], action[i], reward[i], next_obs[i])`` with ``next_obs`` the true next state, also at
the end of an episode: a truncated episode can bootstrap from its final observation.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import io
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rlcourse.progress import progress_bar
from rlcourse.runs import EpisodeLog
from rlcourse.seed_ranges import EVALUATION_SEED, TEST_SEEDS
from rlcourse.seeding import seed_everything
from rlcourse.threads import torch_threads

# --- the settings of every run -----------------------------------------------------------------


def check_settings(config: Any, checks: Iterable[tuple[bool, str]]) -> None:
    """Raise a one-line ``ValueError`` with the first message whose condition is false.

    A message starts with the setting it is about (``"total_steps must be positive"``); the
    error adds the value that was given (``... (got total_steps=-5)``).
    """
    for ok, message in checks:
        if not ok:
            name = message.split()[0] if message else ""
            given = (f" (got {name}={getattr(config, name)!r})"
                     if name.isidentifier() and hasattr(config, name) else "")
            raise ValueError(f"{message}{given}")


@dataclass
class RunConfig:
    """What every algorithm's hyperparameters have; each ``XConfig`` derives from it.

    The checks of these settings are here, once (``validate``); an algorithm adds its own in
    ``checks``. Every error is one line that names the setting and what is accepted.
    """

    env_id: str = "CartPole-v1"
    """A Gymnasium environment id (the course's own are ``rlcourse/...``)."""
    seed: int = 0
    """Seeds Python, NumPy, torch and the environments: the same seed, the same run."""
    total_steps: int = 100_000
    """Environment steps to train for, over all copies."""
    eval_interval: int = 0
    """Every this many steps (and at the end), evaluate the greedy policy and keep the best
    network; 0 = no evaluation, the last network is returned."""
    eval_episodes: int = 10
    """Episodes per evaluation during training."""
    eval_seed: int = EVALUATION_SEED
    """Evaluation episode ``i`` is seeded ``eval_seed + i``, the same each time, so that
    networks are compared on the same episodes; never one of the test seeds
    (``rlcourse.evaluation.TEST_SEEDS``), so the network kept is not chosen on its test."""
    stop_return: float = math.inf
    """Stop once a greedy evaluation's mean reaches this (inf: never). The earliest of tied
    evaluations is kept anyway, so at the task's best score this only saves time."""
    torch_threads: int = 1
    """Threads torch may use while training: small networks gain nothing from more but pay
    for their synchronisation."""
    init_from: str = ""
    """A run directory (or its ``model.pt``) of an agent of the same algorithm whose networks
    this run starts from (a curriculum); empty: a random initialisation."""
    checkpoint_minutes: float = 10.0
    """Minutes of wall time between resumable states (``rlcourse train --resume DIR``)."""
    save_replay: bool = True
    """Save the replay memory with the resumable state (off-policy algorithms); False: a
    resumed run starts with an empty memory, and says so."""

    def checks(self) -> list[tuple[bool, str]]:
        """The algorithm's own ``(condition, message)`` pairs (none here)."""
        return []

    def validate(self) -> None:
        """Raise a one-line ``ValueError`` naming the first setting that is out of range."""
        check_settings(self, [
            (isinstance(self.env_id, str) and bool(self.env_id),
             "env_id must name an environment, e.g. CartPole-v1"),
            (isinstance(self.seed, int) and self.seed >= 0,
             "seed must be a non-negative integer"),
            (self.total_steps > 0, "total_steps must be positive"),
            (self.eval_interval >= 0, "eval_interval must be non-negative (0 = none)"),
            (self.eval_episodes >= 1, "eval_episodes must be at least 1"),
            (self.eval_seed >= 0, "eval_seed must be non-negative"),
            (_apart_from_tests(self.eval_seed, self.eval_episodes),
             f"eval_seed's episodes must not use the test seeds {TEST_SEEDS.start}-"
             f"{TEST_SEEDS.stop - 1} (the default is {EVALUATION_SEED})"),
            (not isinstance(self.seed, int) or self.seed not in TEST_SEEDS,
             f"seed must not be one of the test seeds {TEST_SEEDS.start}-{TEST_SEEDS.stop - 1}"),
            (not math.isnan(self.stop_return), "stop_return must be a number (inf: never)"),
            (self.torch_threads >= 1, "torch_threads must be at least 1"),
            (self.checkpoint_minutes > 0, "checkpoint_minutes must be positive"),
            *self.checks(),
        ])


def _apart_from_tests(first_seed: int, episodes: int) -> bool:
    """Whether episodes seeded ``first_seed + i``, ``i < episodes``, miss every test seed."""
    return first_seed + episodes <= TEST_SEEDS.start or first_seed >= TEST_SEEDS.stop


def setting_names(config_type: type) -> list[str]:
    """The names of a config dataclass's settings, in order."""
    return [f.name for f in fields(config_type)]


# --- the training session ----------------------------------------------------------------------


@dataclass
class Callbacks:
    """The runtime hooks of a training (what watches it; the teaching hooks that change the
    algorithm, such as ``update_fn`` or ``loss_fn``, are arguments of ``train`` itself).

    Attributes:
        on_episodes: called as ``on_episodes(steps, log)`` whenever episodes have finished
            since the last report; return True to stop (the CLI writes ``metrics.csv`` here).
        on_best: called as ``on_best(steps, checkpoint)`` at every new best evaluation (the
            CLI writes ``model.pt``, so a run that is stopped keeps its best network).
        on_evaluation: called after every evaluation with the list of all so far
            (``{"steps", "mean", "std"}`` each; the CLI stores it in ``config.json``).
        stop_on_interrupt: while training, the first Ctrl-C asks the run to stop at its next
            report where its state can be saved, as if its budget were spent (the result's
            ``stopped_early_at_step`` says where); a second Ctrl-C interrupts at once.
        on_checkpoint: called as ``on_checkpoint(state, memories)`` every
            ``config.checkpoint_minutes`` and when the loop ends, at a moment when the state
            can be restored exactly: ``state`` is everything the run's next step depends on
            (``rlcourse.resumable``), ``memories`` the replay memories to save beside it (empty
            with ``config.save_replay`` off). The CLI writes them to the run directory.
        resume_from: a state that ``on_checkpoint`` received (read back by
            ``rlcourse.resumable.read_state``, with ``"memory_files"`` naming the saved
            memories): the run continues from it instead of starting anew.
    """

    on_episodes: Callable[[int, EpisodeLog], bool] | None = None
    on_best: Callable[[int, dict[str, Any]], None] | None = None
    on_evaluation: Callable[[list[dict[str, float]]], None] | None = None
    stop_on_interrupt: bool = False
    on_checkpoint: Callable[[dict[str, Any], dict[str, Any]], None] | None = None
    resume_from: dict[str, Any] | None = None


class StopOnInterrupt:
    """While entered, the first Ctrl-C (SIGINT) or SIGTERM (``kill PID``, a session or a
    scheduler ending) sets ``requested`` instead of ending the process, so a training stops at
    its next report with its run and resumable state written whole; a second one of the same
    signal acts at once. A background job ignores SIGINT and keeps ignoring it (SIGTERM is how
    to stop one), and outside the main thread (where signals cannot be handled) it does
    nothing. A process forked meanwhile (A3C's workers) inherits the handlers but not the
    request: there SIGTERM still ends the process, so its parent can stop it."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}
        self._owner = os.getpid()

    def _handle(self, signum: int, frame: Any) -> None:
        if os.getpid() != self._owner:  # a forked worker: do what the signal did before
            signal.signal(signum, self._previous.get(signum, signal.SIG_DFL))
            os.kill(os.getpid(), signum)
            return
        self.requested = True
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        print(f"rlcourse train: {name}: stopping at the next moment its state can be saved "
              f"({name} again to interrupt)", file=sys.stderr)
        signal.signal(signum, self._previous[signum])

    def __enter__(self) -> StopOnInterrupt:
        self._owner = os.getpid()
        try:
            for signum in self.SIGNALS:
                previous = signal.getsignal(signum)
                if previous is not signal.SIG_IGN:
                    signal.signal(signum, self._handle)
                    self._previous[signum] = previous
        except ValueError:  # not the main thread
            pass
        return self

    def __exit__(self, *exc: Any) -> None:
        for signum, previous in self._previous.items():
            if signal.getsignal(signum) == self._handle:
                signal.signal(signum, previous)
        self._previous = {}


Closable = TypeVar("Closable")


class TrainingSession:
    """What every trainer shares, owned in one place: validating the config, torch's threads,
    seeding, the progress bar, keep-best evaluation, the callbacks, Ctrl-C and
    ``stop_return``, restoring the best network and the common fields of the result.

    Used as a context manager around a trainer's loop (see this module's docstring). Entering
    validates ``config``, sets ``torch.set_num_threads(config.torch_threads)`` and seeds
    Python, NumPy and torch with ``config.seed``; leaving closes what ``closing`` registered,
    the progress bar and the thread setting, whatever happened.

    Args:
        label: the progress bar's title (``"dqn CartPole-v1"``).
        config: the run's settings, a ``RunConfig``.
        progress: show a progress bar (None: only in notebooks and terminals).
        callbacks: the runtime hooks (``Callbacks``; None: none).
    """

    def __init__(self, label: str, config: RunConfig, progress: bool | None = None,
                 callbacks: Callbacks | None = None) -> None:
        if callbacks is not None and not isinstance(callbacks, Callbacks):
            raise TypeError("callbacks must be an rlcourse.training.Callbacks, got "
                            f"{type(callbacks).__name__}")
        self.label, self.config, self.progress = label, config, progress
        self.callbacks = callbacks or Callbacks()
        self.best = KeepBest(0, config.total_steps, evaluate=lambda: None, state=dict)
        self.start = time.perf_counter()
        self.stopped_early_at_step: int | None = None
        self.resumed_at_step: int | None = None
        self._reported_episodes = 0
        self._stack = contextlib.ExitStack()
        self._interrupt = StopOnInterrupt()
        self.bar: Any = None
        self._tracked: dict[str, Any] = {}
        self._memories: dict[str, Any] = {}
        self._values: Callable[[], dict[str, Any]] = dict
        self._last_checkpoint = time.monotonic()

    def __enter__(self) -> TrainingSession:
        self.config.validate()
        with self._stack as stack:
            stack.enter_context(torch_threads(self.config.torch_threads))
            seed_everything(self.config.seed)
            self.bar = progress_bar(self.config.total_steps, self.label, self.progress)
            stack.callback(self.bar.close)
            if self.callbacks.stop_on_interrupt:
                stack.enter_context(self._interrupt)
            self._stack = stack.pop_all()
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stack.close()

    def closing(self, resource: Closable) -> Closable:
        """Register ``resource`` (an env, a stepper) to be closed when the session ends."""
        self._stack.callback(resource.close)  # type: ignore[attr-defined]
        return resource

    def keep_best(self, evaluate: Callable[[], Any], state: Callable[[], dict[str, Any]],
                  checkpoint: Callable[[int, dict[str, Any]], dict[str, Any]]) -> KeepBest:
        """Evaluate every ``config.eval_interval`` steps and keep the best network.

        Args:
            evaluate: plays ``config.eval_episodes`` greedy episodes, returns their
                ``EvaluationResult`` (it must draw nothing from training's random streams).
            state: the networks' current state (copied when kept).
            checkpoint: ``checkpoint(steps, kept_state)``, the checkpoint dict that
                ``callbacks.on_best`` receives.
        """
        on_best = self.callbacks.on_best
        config = self.config
        self.best = KeepBest(
            config.eval_interval, config.total_steps, evaluate=evaluate, state=state,
            on_best=None if on_best is None else (
                lambda steps, kept: on_best(steps, checkpoint(steps, kept))),
            stop_return=config.stop_return, on_evaluation=self.callbacks.on_evaluation)
        return self.best

    # --- resumable state ------------------------------------------------------------------------

    def track(self, objects: dict[str, Any], values: Callable[[], dict[str, Any]] | None = None,
              memories: dict[str, Any] | None = None) -> None:
        """Name what the run's resumable state holds: ``objects`` (networks, optimisers, NumPy
        generators, and anything with ``state_dict`` / ``load_state_dict``: the stepper, the
        update log, normalisers), ``memories`` (replay memories, saved apart and compressed)
        and ``values``, a function returning the loop's own counters (read at each
        checkpoint, so it sees their current values)."""
        self._tracked.update(objects)
        self._memories.update(memories or {})
        if values is not None:
            self._values = values

    def restore(self) -> dict[str, Any] | None:
        """Continue from ``callbacks.resume_from``, if given: every tracked object, the replay
        memories, keep-best's record, the clock and the random states are put back as they
        were; returns the loop's counters as ``values`` gave them (None for a new run).
        Called once, after the trainer's setup and ``track``, before its loop."""
        state = self.callbacks.resume_from
        if state is None:
            return None
        from rlcourse.replay import load_memory
        from rlcourse.resumable import ResumeError, set_global_random_states

        saved = state["objects"]
        if sorted(saved) != sorted(self._tracked):
            raise ResumeError(f"the resumable state holds {sorted(saved)}, this training "
                              f"tracks {sorted(self._tracked)}: it was written by another "
                              "algorithm or version")
        for name, obj in self._tracked.items():
            _load_state(obj, saved[name])
        for name, memory in self._memories.items():
            path = state.get("memory_files", {}).get(name)
            if path is not None:
                load_memory(path, memory)
        self.best.load_state_dict(state["keep_best"])
        self._reported_episodes = int(state["reported_episodes"])
        self.start = time.perf_counter() - float(state["wall_s"])
        self.resumed_at_step = int(state["steps"])
        set_global_random_states(state["random"])  # last: setup drew from them
        return dict(state["values"])

    def _ready_to_save(self) -> bool:
        return all(getattr(obj, "ready_to_save", lambda: True)() for obj in self._tracked.values())

    def checkpoint(self, steps: int) -> bool:
        """Hand the resumable state at ``steps`` to ``callbacks.on_checkpoint`` (when it is
        set and the state can be restored exactly now); True when it was written."""
        from rlcourse.resumable import FORMAT, global_random_states

        if (self.callbacks.on_checkpoint is None or not self._tracked
                or not self._ready_to_save()):
            return False
        state = {"format": FORMAT, "steps": int(steps), "wall_s": self.wall_s,
                 "objects": {name: _save_state(obj) for name, obj in self._tracked.items()},
                 "values": self._values(), "keep_best": self.best.state_dict(),
                 "reported_episodes": self._reported_episodes,
                 "random": global_random_states()}
        memories = self._memories if self.config.save_replay else {}
        self.callbacks.on_checkpoint(state, memories)
        self._last_checkpoint = time.monotonic()
        return True

    def _checkpoint_due(self) -> bool:
        return time.monotonic() - self._last_checkpoint >= 60.0 * self.config.checkpoint_minutes

    def advance(self, steps: int) -> None:
        """Move the progress bar to ``steps`` (capped at the budget)."""
        self.bar.update(max(min(steps, self.config.total_steps) - self.bar.n, 0))

    def report(self, steps: int, log: EpisodeLog, **postfix: Any) -> bool:
        """After an iteration: advance the bar, evaluate when one is due, hand finished
        episodes to ``callbacks.on_episodes``. True when the run should stop: the callback
        asked, an evaluation reached ``stop_return``, or Ctrl-C was pressed (with
        ``stop_on_interrupt``)."""
        self.advance(steps)
        finished = len(log) > self._reported_episodes
        self._reported_episodes = len(log)
        if finished:
            self.bar.set_postfix(mean_return=f"{log.recent_mean():.1f}", **postfix)
        if self.best.maybe_evaluate(steps):
            self.bar.set_postfix(greedy=f"{self.best.evaluations[-1]['mean']:.1f}",
                                 best=f"{self.best.best_mean:.1f}")
        asked = (finished and self.callbacks.on_episodes is not None
                 and self.callbacks.on_episodes(steps, log))
        if self._interrupt.requested and (self._ready_to_save() if self._tracked else finished):
            self.stopped_early_at_step = steps
            return True
        stop = bool(asked) or self.best.should_stop
        if not stop and self._checkpoint_due():
            self.checkpoint(steps)
        return stop

    def finish(self, steps: int, restore: Callable[[dict[str, Any]], Any] | None = None
               ) -> dict[str, Any] | None:
        """The resumable state at the end of the loop (for a longer budget with ``--resume``),
        the evaluation at the end (with ``eval_interval``), then ``restore(best_state)``
        where a network was kept; returns the kept state (None without evaluations)."""
        self.checkpoint(steps)
        best_state = self.best.finish(steps)
        if best_state is not None and restore is not None:
            restore(best_state)
        return best_state

    @property
    def wall_s(self) -> float:
        """Seconds since the session started."""
        return time.perf_counter() - self.start

    def outcome(self) -> dict[str, Any]:
        """The fields every ``TrainResult`` has from the session: ``wall_s``,
        ``evaluations``, ``selected_step`` and ``stopped_early_at_step``."""
        return {"wall_s": self.wall_s, "evaluations": self.best.evaluations,
                "selected_step": self.best.best_step,
                "stopped_early_at_step": self.stopped_early_at_step}


def _save_state(obj: Any) -> Any:
    """A tracked object's state: a NumPy generator's bit-generator state, else ``state_dict()``
    (networks and optimisers are deep-copied, so training on does not change it)."""
    if isinstance(obj, np.random.Generator):
        return dict(obj.bit_generator.state)
    if isinstance(obj, (nn.Module, torch.optim.Optimizer)):
        return copy.deepcopy(obj.state_dict())
    return obj.state_dict()


def _load_state(obj: Any, state: Any) -> None:
    """Put a saved state back into the tracked object (the same object keeps being used)."""
    if isinstance(obj, np.random.Generator):
        obj.bit_generator.state = state
    else:
        obj.load_state_dict(state)


@dataclass(kw_only=True)
class RunOutcome:
    """The fields every algorithm's ``TrainResult`` has (``TrainingSession.outcome()``)."""

    wall_s: float
    """Seconds the training took."""
    evaluations: list[dict[str, float]] = field(default_factory=list)
    """``{steps, mean, std}`` of each greedy evaluation during training (empty if none)."""
    selected_step: int | None = None
    """The step whose network the result holds (the best evaluation's), None if the last."""
    stopped_early_at_step: int | None = None
    """Where Ctrl-C stopped the run (``Callbacks.stop_on_interrupt``), None if it was not."""

    @property
    def interrupted(self) -> bool:
        """True where Ctrl-C stopped the run before its budget was spent."""
        return self.stopped_early_at_step is not None


# --- schedules -------------------------------------------------------------------------------


def linear_schedule(step: int, total_steps: int, initial: float, final: float,
                    fraction: float = 1.0) -> float:
    """``x_t = initial + (final - initial) * min(t / (fraction * T), 1)``.

    Epsilon in DQN falls this way over the first ``fraction`` of training; a learning rate
    annealed to zero is ``linear_schedule(t, T, lr, 0.0)``.
    """
    if fraction <= 0:
        return final
    progress = min(step / (fraction * total_steps), 1.0)
    return initial + (final - initial) * progress


def annealed(value: float, step: int, total_steps: int) -> float:
    """``value * max(1 - t / T, 0)``: a step size decayed linearly to zero over training."""
    return value * max(1.0 - step / total_steps, 0.0)


def set_learning_rate(optimizer: torch.optim.Optimizer, learning_rate: float) -> None:
    """Set the step size of every parameter group of ``optimizer``."""
    for group in optimizer.param_groups:
        group["lr"] = learning_rate


def soft_update(target_net: nn.Module, online_net: nn.Module, tau: float) -> None:
    """Polyak averaging ``theta' <- tau theta + (1 - tau) theta'`` (``tau = 1``: a copy).

    Args:
        target_net: the network ``theta'`` that is updated in place.
        online_net: the network ``theta`` it follows; both have the same architecture.
        tau: in ``(0, 1]``.
    """
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must lie in (0, 1], got {tau}")
    targets: list[torch.Tensor] = list(target_net.parameters())
    online: list[torch.Tensor] = list(online_net.parameters())
    if len(targets) != len(online):
        raise ValueError(f"the networks differ: {len(targets)} and {len(online)} parameters")
    with torch.no_grad():
        torch._foreach_lerp_(targets, online, tau)  # one call for all tensors, as optimisers do


# --- the vector-env stepper --------------------------------------------------------------------


@dataclass(frozen=True)
class VectorStep:
    """One call to ``VectorStepper.step``: arrays with a leading axis of ``N`` copies.

    ``valid[i]`` is False where copy ``i`` only reset (its action was ignored): that row is not
    a transition. ``terminated`` and ``truncated`` are False on invalid rows.
    """

    obs: np.ndarray  # (N, *obs_shape): s_t
    actions: np.ndarray  # (N, ...)
    rewards: np.ndarray  # (N,)
    next_obs: np.ndarray  # (N, *obs_shape): s_{t+1}, the final observation where an episode ended
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool
    valid: np.ndarray  # (N,) bool

    @property
    def ended(self) -> np.ndarray:
        """``(N,)`` bool: an episode ended with this step (terminated or truncated)."""
        return self.terminated | self.truncated


class VectorStepper:
    """Steps ``N`` copies of an environment in lockstep and keeps the episode bookkeeping.

    It resets the vector once with ``seed``, then every ``step(actions)`` returns a
    ``VectorStep``, adds finished episodes to ``log`` (``step`` = valid environment steps so
    far, summed over copies) and counts ``steps``.

    Args:
        envs: a Gymnasium vector env in next-step autoreset mode (the default).
        seed: seeds the first reset (copy ``i`` gets ``seed + i``).
        log: where finished episodes go (a new ``EpisodeLog`` by default).
        obs_dtype: cast observations to this dtype (float32 for networks), None to keep them.
    """

    def __init__(self, envs: gym.vector.VectorEnv, seed: int, log: EpisodeLog | None = None,
                 obs_dtype: np.dtype | type | None = None) -> None:
        self.envs = envs
        self.num_envs = envs.num_envs
        self.obs_dtype = obs_dtype
        self.log = EpisodeLog() if log is None else log
        obs, _ = envs.reset(seed=seed)
        self.obs = self._cast(obs)
        self.resetting = np.zeros(self.num_envs, dtype=bool)
        self.episode_return = np.zeros(self.num_envs)
        self.episode_length = np.zeros(self.num_envs, dtype=np.int64)
        self.steps = 0
        self.start = time.perf_counter()

    def _cast(self, obs: np.ndarray) -> np.ndarray:
        return obs if self.obs_dtype is None else obs.astype(self.obs_dtype)

    def step(self, actions: np.ndarray) -> VectorStep:
        """Step every copy with ``actions`` ``(N, ...)`` and return what happened."""
        next_obs, rewards, terminated, truncated, _ = self.envs.step(actions)
        next_obs = self._cast(next_obs)
        valid = ~self.resetting
        terminated = np.asarray(terminated, dtype=bool) & valid
        truncated = np.asarray(truncated, dtype=bool) & valid
        step = VectorStep(self.obs, actions, rewards, next_obs, terminated, truncated, valid)

        self.steps += int(valid.sum())
        self.episode_return += np.where(valid, rewards, 0.0)
        self.episode_length += valid
        ended = step.ended
        if ended.any():
            elapsed = time.perf_counter() - self.start
            for env in np.flatnonzero(ended):
                self.log.add(self.steps, float(self.episode_return[env]),
                             int(self.episode_length[env]), elapsed)
            self.episode_return[ended], self.episode_length[ended] = 0.0, 0
        self.resetting = ended
        self.obs = next_obs
        return step

    def close(self) -> None:
        """Close the environments."""
        self.envs.close()

    def ready_to_save(self) -> bool:
        """True when no copy waits for its reset (no episode ended on the last step): the
        moment at which the environments' state can be saved and restored exactly."""
        return not self.resetting.any()

    def state_dict(self) -> dict[str, Any]:
        """What restores the stepper and its environments exactly (``ready_to_save`` first)."""
        from rlcourse.envs.vector import vector_env_state

        return {"obs": self.obs.copy(), "resetting": self.resetting.copy(),
                "episode_return": self.episode_return.copy(),
                "episode_length": self.episode_length.copy(), "steps": self.steps,
                "elapsed": time.perf_counter() - self.start, "log": self.log.state_dict(),
                "envs": vector_env_state(self.envs)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state_dict()``'s moment (the environments were made and reset as
        for a new run)."""
        from rlcourse.envs.vector import restore_vector_env

        restore_vector_env(self.envs, state["envs"])
        self.obs = np.asarray(state["obs"])
        self.resetting = np.asarray(state["resetting"], dtype=bool)
        self.episode_return = np.asarray(state["episode_return"], dtype=np.float64)
        self.episode_length = np.asarray(state["episode_length"], dtype=np.int64)
        self.steps = int(state["steps"])
        self.start = time.perf_counter() - float(state["elapsed"])
        self.log.load_state_dict(state["log"])


# --- keeping the best network -------------------------------------------------------------------


class KeepBest:
    """Evaluate the greedy policy every ``interval`` steps and at the end; keep the best.

    A greedy policy can get worse with more training (DQN's often does), so a trainer with
    ``interval > 0`` returns the network whose evaluation had the highest mean return (the
    earliest of ties). ``evaluate`` must draw nothing from training's random streams, so the
    training itself is the same with or without evaluations.

    Args:
        interval: environment steps between evaluations (0: never evaluate).
        total_steps: the run's budget; the evaluation at the end is ``finish``'s.
        evaluate: plays the evaluation episodes and returns their ``EvaluationResult``.
        state: returns the current networks' ``state_dict``s (copied when kept).
        on_best: called with ``(steps, state)`` at every new best (the CLI saves it).
        on_evaluation: called after every evaluation with ``evaluations``, the list of all
            so far (the CLI stores it, so a run that is killed keeps its history).
        stop_return: ``should_stop`` turns True once an evaluation's mean reaches this (the
            task's best possible score, say: 500 on CartPole). Since the earliest of tied
            evaluations is kept anyway, stopping there returns the same network, sooner.
    """

    def __init__(self, interval: int, total_steps: int, evaluate: Callable[[], Any],
                 state: Callable[[], dict[str, Any]],
                 on_best: Callable[[int, dict[str, Any]], None] | None = None,
                 stop_return: float = math.inf,
                 on_evaluation: Callable[[list[dict[str, float]]], None] | None = None
                 ) -> None:
        self.interval, self.total_steps = interval, total_steps
        self.evaluate, self.state, self.on_best = evaluate, state, on_best
        self.stop_return, self.on_evaluation = stop_return, on_evaluation
        self.next_evaluation = interval or None
        self.evaluations: list[dict[str, float]] = []
        self.best_mean: float | None = None
        self.best_step: int | None = None
        self.best_state: dict[str, Any] | None = None

    def maybe_evaluate(self, steps: int) -> bool:
        """Evaluate when ``steps`` has reached the next multiple of ``interval`` (not at the
        very end, which ``finish`` evaluates). True when an evaluation ran."""
        if self.next_evaluation is None or steps < self.next_evaluation:
            return False
        self.next_evaluation += self.interval
        if steps >= self.total_steps:
            return False
        self._evaluate(steps)
        return True

    @property
    def should_stop(self) -> bool:
        """True once an evaluation has reached ``stop_return``."""
        return self.best_mean is not None and self.best_mean >= self.stop_return

    def finish(self, steps: int) -> dict[str, Any] | None:
        """Evaluate the last network (with ``interval > 0``, unless it was just evaluated) and
        return the best state kept (None without evaluations)."""
        if self.interval and not (self.evaluations and self.evaluations[-1]["steps"] == steps):
            self._evaluate(steps)
        return self.best_state

    def state_dict(self) -> dict[str, Any]:
        """Its record: every evaluation, the best so far and its network, the next due."""
        return {"evaluations": [dict(e) for e in self.evaluations], "best_mean": self.best_mean,
                "best_step": self.best_step, "best_state": self.best_state,
                "next_evaluation": self.next_evaluation}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state_dict()``'s record."""
        self.evaluations = [dict(e) for e in state["evaluations"]]
        self.best_mean, self.best_step = state["best_mean"], state["best_step"]
        self.best_state, self.next_evaluation = state["best_state"], state["next_evaluation"]

    def _evaluate(self, steps: int) -> None:
        score = self.evaluate()
        self.evaluations.append({"steps": steps, "mean": score.mean, "std": score.std})
        if self.best_mean is None or score.mean > self.best_mean:
            self.best_mean, self.best_step = score.mean, steps
            self.best_state = copy.deepcopy(self.state())
            if self.on_best is not None:
                self.on_best(steps, self.best_state)
        if self.on_evaluation is not None:
            self.on_evaluation(list(self.evaluations))


# --- the log of updates ------------------------------------------------------------------------


@dataclass
class UpdateLog:
    """One row per update (or the mean of every ``every`` updates): what the algorithm watches.

    Every trainer records its losses, entropy, gradient norm and its own diagnostics (DQN: the
    mean Q; actor-critics: the value loss and explained variance); the run directory keeps them
    as ``updates.csv`` with the columns ``update,step`` and then the metrics in the order they
    first appeared.
    """

    every: int = 1
    rows: list[dict[str, float]] = field(default_factory=list)
    _pending: list[dict[str, float]] = field(default_factory=list, repr=False)
    _updates: int = 0

    def add(self, step: int, metrics: dict[str, float]) -> None:
        """Record the metrics of one update made after ``step`` environment steps."""
        self._updates += 1
        self._pending.append({key: float(value) for key, value in metrics.items()})
        if len(self._pending) >= self.every:
            self._flush(step)

    def _flush(self, step: int) -> None:
        keys = list(dict.fromkeys(key for row in self._pending for key in row))
        mean = {key: float(np.mean([row[key] for row in self._pending if key in row]))
                for key in keys}
        self.rows.append({"update": self._updates, "step": step, **mean})
        self._pending = []

    def state_dict(self) -> dict[str, Any]:
        """The rows, the updates not yet averaged into one and the count."""
        return {"every": self.every, "rows": [dict(r) for r in self.rows],
                "pending": [dict(r) for r in self._pending], "updates": self._updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state_dict()``'s log."""
        self.every, self._updates = int(state["every"]), int(state["updates"])
        self.rows = [dict(r) for r in state["rows"]]
        self._pending = [dict(r) for r in state["pending"]]

    def column(self, name: str) -> list[float]:
        """One metric across the rows (NaN where a row lacks it)."""
        return [row.get(name, float("nan")) for row in self.rows]

    def to_csv(self) -> str:
        """The rows as CSV text."""
        columns = list(dict.fromkeys(key for row in self.rows for key in row))
        columns = ["update", "step", *[c for c in columns if c not in ("update", "step")]]
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(columns)
        for row in self.rows:
            writer.writerow([_format_cell(row.get(column)) for column in columns])
        return buffer.getvalue()


def _format_cell(value: float | None) -> str:
    if value is None:
        return ""
    if float(value).is_integer() and abs(value) < 2**53:
        return str(int(value))
    return f"{value:.6g}"


def explained_variance(predictions: torch.Tensor, targets: torch.Tensor) -> float:
    """``1 - Var[y - v] / Var[y]``: 1 for a perfect critic, 0 for one that predicts the mean,
    negative when it is worse than that (NaN when the targets do not vary)."""
    if targets.numel() < 2:  # a variance needs two values
        return float("nan")
    variance = targets.var()
    if variance.item() == 0:
        return float("nan")
    return float(1.0 - (targets - predictions).var() / variance)


# --- observation normalisation ---------------------------------------------------------------


class RunningMeanStd:
    """Running mean and variance of a stream of batches, for normalising observations.

    Each ``update(batch)`` merges the batch's moments into the running ones (the parallel
    formula of Chan, Golub and LeVeque), so ``mean`` and ``var`` are those of everything seen:

        delta = mean_B - mean,  n' = n + B,  mean' = mean + delta B / n',
        var' = (var n + var_B B + delta^2 n B / n') / n'.

    ``normalize(x) = clip((x - mean) / sqrt(var + 1e-8), -clip, clip)``. The statistics belong
    to the trained agent: they are saved with it and frozen at evaluation.
    """

    def __init__(self, shape: tuple[int, ...], clip: float = 10.0) -> None:
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = 1e-4  # a tiny prior count: the first batch sets the moments
        self.clip = float(clip)

    def update(self, batch: np.ndarray) -> None:
        """Merge a batch ``(B, *shape)``."""
        batch = np.asarray(batch, dtype=np.float64)
        if batch.shape[1:] != self.mean.shape:
            raise ValueError(f"batch must have shape (B, {self.mean.shape}), got {batch.shape}")
        batch_mean, batch_var, batch_count = batch.mean(0), batch.var(0), len(batch)
        delta = batch_mean - self.mean
        total = self.count + batch_count
        self.mean = self.mean + delta * batch_count / total
        self.var = (self.var * self.count + batch_var * batch_count
                    + delta**2 * self.count * batch_count / total) / total
        self.count = total

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """``x`` standardised with the running moments and clipped, as float32."""
        scaled = (np.asarray(x, dtype=np.float64) - self.mean) / np.sqrt(self.var + 1e-8)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        """The statistics as tensors and numbers (``weights_only``-safe)."""
        return {"mean": torch.from_numpy(np.array(self.mean, dtype=np.float64)),
                "var": torch.from_numpy(np.array(self.var, dtype=np.float64)),
                "count": float(self.count),
                "clip": self.clip}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Take the statistics of ``state_dict()`` (in place)."""
        other = RunningMeanStd.from_state_dict(state)
        self.mean, self.var, self.count, self.clip = other.mean, other.var, other.count, other.clip

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> RunningMeanStd:
        """The inverse of ``state_dict``."""
        normalizer = cls(tuple(state["mean"].shape), state["clip"])
        normalizer.mean = state["mean"].double().numpy().copy()
        normalizer.var = state["var"].double().numpy().copy()
        normalizer.count = float(state["count"])
        return normalizer


class RewardScaler:
    """Divide rewards by a running standard deviation of the discounted return (PPO's reward
    normalisation, as Stable-Baselines3's ``VecNormalize`` and the "37 implementation details"
    give it).

    Each environment keeps ``G <- gamma G + r_t`` (reset to 0 after its episode ends); the
    running variance of ``G`` over all environments and steps scales every reward:
    ``r_t / sqrt(Var[G] + 1e-8)``, clipped to ``[-clip, clip]``. Only the learner sees scaled
    rewards; episode returns are logged unscaled. Nothing of it is needed to act, so it is not
    saved with the agent.
    """

    def __init__(self, num_envs: int, gamma: float, clip: float = 10.0) -> None:
        self.gamma = float(gamma)
        self.clip = float(clip)
        self.returns = np.zeros(num_envs, dtype=np.float64)
        self.statistics = RunningMeanStd(())

    def state_dict(self) -> dict[str, Any]:
        """The running returns and their statistics."""
        return {"returns": self.returns.copy(), "statistics": self.statistics.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state_dict()``."""
        self.returns = np.asarray(state["returns"], dtype=np.float64).copy()
        self.statistics = RunningMeanStd.from_state_dict(state["statistics"])

    def scale(self, rewards: torch.Tensor, terminated: torch.Tensor, truncated: torch.Tensor,
              valid: torch.Tensor) -> torch.Tensor:
        """Update the statistics with a rollout's ``(T, N)`` rewards and return them scaled.

        Rows where ``valid`` is False (a vector env's reset-only steps) are left out.
        """
        done = (terminated | truncated).numpy()
        rows = rewards.numpy().astype(np.float64)
        keep = valid.numpy()
        for t in range(len(rows)):
            self.returns = np.where(keep[t], self.returns * self.gamma + rows[t], self.returns)
            if keep[t].any():
                self.statistics.update(self.returns[keep[t]])
            self.returns = np.where(keep[t] & done[t], 0.0, self.returns)
        scaled = rows / np.sqrt(self.statistics.var + 1e-8)
        return torch.as_tensor(np.clip(scaled, -self.clip, self.clip), dtype=torch.float32)
