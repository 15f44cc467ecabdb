"""What every trainer needs: stepping a vector env, schedules, target networks, keep-best
evaluation, a log of updates and one way to validate a config.

Each algorithm file (``rlcourse/algos/*.py``) reads top to bottom as one loop; the pieces here
are the ones that would otherwise be copied into every one of them.

Gymnasium's vector environments reset a finished copy on the *next* call to ``step``
("next-step autoreset"): the step that ends an episode returns the episode's final observation,
and the following call ignores that copy's action, resets it and returns its first observation.
``VectorStepper`` marks those reset-only steps invalid, so a trainer never mistakes them for
transitions, and counts only real steps. A transition ``t`` of copy ``i`` is then always
``(obs[i], action[i], reward[i], next_obs[i])`` with ``next_obs`` the true next state, also at
the end of an episode: a truncated episode can bootstrap from its final observation.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, is_dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rlcourse.runs import EpisodeLog

# --- validation ------------------------------------------------------------------------------


def check_settings(config: Any, checks: Iterable[tuple[bool, str]]) -> None:
    """Raise ``ValueError`` with the first message whose condition is false.

    Every algorithm's ``Config.validate`` is a list of ``(condition, message)`` pairs handed to
    this function; the error also shows the settings, so the user sees what they passed.
    """
    for ok, message in checks:
        if not ok:
            settings = asdict(config) if is_dataclass(config) else config
            raise ValueError(f"{message} (got {settings})")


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
    targets, online = list(target_net.parameters()), list(online_net.parameters())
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
        return {"mean": torch.from_numpy(self.mean.copy()),
                "var": torch.from_numpy(self.var.copy()), "count": float(self.count),
                "clip": self.clip}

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
