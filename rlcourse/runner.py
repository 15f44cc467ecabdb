"""One way to train into a run directory, with Python values: ``train_run``.

``rlcourse train`` (``rlcourse.cli``) parses its arguments into a ``TrainRequest`` and calls
``train_run``; the sweeps (``rlcourse reproduce learning-curves``) build their requests directly.
Quick mode is a value here (``TrainRequest.quick``); only the command line reads it from the
environment (``RLCOURSE_QUICK``).
"""

from __future__ import annotations

import dataclasses
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class TrainRequestError(ValueError):
    """A training that cannot start as asked: the one-line message says what was wrong and
    what is accepted; nothing was trained or written."""


@dataclass(frozen=True)
class TrainRequest:
    """What to train and where: the values behind ``rlcourse train``.

    Attributes:
        algo: a registry name (``dqn``, ``ppo``, ...).
        env_id: the Gymnasium id.
        out: the run directory (default ``runs/ALGO-ENV-seedN``).
        seed, total_steps, workers, backend, address: the options of the same names (None:
            the algorithm's tuned default for the environment).
        assignments: ``--set key=value`` overrides, as typed (``"hidden_sizes=64,64"``).
        quick: scale the budget down to a twentieth (at least 1,000 steps) unless
            ``total_steps`` is given: what ``RLCOURSE_QUICK=1`` does on the command line.
        overwrite: replace a run the folder already holds.
        progress: show the progress bar (None: only in notebooks and terminals).
        command: the command recorded in ``config.json`` (default: ``command_line()``).
    """

    algo: str
    env_id: str
    out: str | Path | None = None
    seed: int | None = None
    total_steps: int | None = None
    workers: int | None = None
    backend: str | None = None
    address: str | None = None
    assignments: tuple[str, ...] = ()
    quick: bool = False
    overwrite: bool = False
    progress: bool | None = None
    command: str | None = None

    def command_line(self) -> list[str]:
        """The ``rlcourse train`` words that ask for this request (``--overwrite`` aside: it
        says where to write, not how to train)."""
        words = ["rlcourse", "train", self.algo, "--env", self.env_id]
        if self.seed is not None:
            words += ["--seed", str(self.seed)]
        if self.out is not None:
            words += ["--out", str(self.out)]
        if self.progress is False:
            words.append("--no-progress")
        for option in ("workers", "backend", "address", "total_steps"):
            value = getattr(self, option)
            if value is not None:
                words += [f"--{option.replace('_', '-')}", str(value)]
        for assignment in self.assignments:
            words += ["--set", assignment]
        return words


def build_request_config(request: TrainRequest) -> tuple[Any, Any]:
    """``(algorithm, config)`` for a request; a ``TrainRequestError`` for an unknown
    algorithm or environment, an action space the algorithm cannot act in, or a setting it
    does not accept."""
    import rlcourse  # noqa: F401  (registers the course's environments)
    from rlcourse.algos.registry import (
        build_config,
        check_action_space,
        get_algorithm,
        parse_overrides,
    )
    from rlcourse.envs.vector import check_env_id

    try:
        algorithm = get_algorithm(request.algo)
        check_env_id(request.env_id)  # a clear error for an unknown id, before anything else
        check_action_space(algorithm, request.env_id, _action_space(request.env_id))
        accepted = {f.name for f in dataclasses.fields(algorithm.config_type())}
        overrides = parse_overrides(algorithm.config_type(), list(request.assignments))
        if request.seed is not None:
            overrides["seed"] = request.seed
        if request.total_steps is not None:
            overrides["total_steps"] = request.total_steps
        if request.workers is not None:
            if "workers" not in accepted:
                raise ValueError(f"--workers applies to asynchronous algorithms (a3c), not "
                                 f"{request.algo}")
            if request.workers < 1:
                raise ValueError(f"--workers must be at least 1, got {request.workers} (leave "
                                 "it out for one worker per core)")
            overrides["workers"] = request.workers
        for option in ("backend", "address"):
            value = getattr(request, option)
            if value is None:
                continue
            if option not in accepted:
                raise ValueError(f"--{option} applies to a3c, not {request.algo}")
            overrides[option] = value
        config = build_config(algorithm, request.env_id, overrides)
    except ValueError as error:
        raise TrainRequestError(str(error)) from None
    if request.quick and request.total_steps is None:
        config.total_steps = max(config.total_steps // 20, 1_000)
    return algorithm, config


def train_run(request: TrainRequest) -> int:
    """Train as ``request`` says into its run directory; the exit code (0: the budget was
    spent; 130: Ctrl-C stopped it early, the run directory is complete; 1: the training
    failed, the best network so far is kept).

    The run directory is written as the README describes (``config.json`` first, the best
    network and the evaluations as they come, the episodes every minute, everything at the
    end), atomically. Raises ``TrainRequestError`` before anything is written when the
    request cannot be trained, and when the folder already holds a run (without
    ``overwrite``) or another training is writing to it.
    """
    from rlcourse.algos.base import InitFromError, TrainingFailed
    from rlcourse.runs import RunDirectory
    from rlcourse.training import Callbacks

    algorithm, config = build_request_config(request)
    out = Path(request.out or
               f"runs/{request.algo}-{request.env_id.replace('/', '-')}-seed{config.seed}")
    command = request.command or shlex.join(request.command_line())
    try:
        run = RunDirectory(out, {"algo": request.algo, "env_id": request.env_id,
                                 "seed": config.seed, "quick": request.quick,
                                 "config": dataclasses.asdict(config), "command": command},
                           overwrite=request.overwrite)
    except ValueError as error:
        raise TrainRequestError(str(error)) from None
    try:
        callbacks = Callbacks(on_episodes=run.episode_writer(), on_best=run.save_best,
                              on_evaluation=run.save_evaluations, stop_on_interrupt=True)
        try:
            result = algorithm.train()(config, progress=request.progress, callbacks=callbacks)
        except InitFromError as error:  # raised before any training: nothing to keep
            run.discard()
            raise TrainRequestError(str(error)) from None
        except TrainingFailed as error:
            kept = (f"; the best network so far is in {out / 'model.pt'}"
                    if (out / "model.pt").exists() else "")
            print(f"rlcourse train: error: {error}{kept}", file=sys.stderr)
            return 1
        if result.stopped_early_at_step is not None:
            run.config["stopped_early_at_step"] = result.stopped_early_at_step
        run.finish(result, f"{request.algo} on {request.env_id}")
    finally:
        run.close()  # the folder is free for the next training
    steps = result.log.steps[-1] if result.log.steps else 0
    print(f"trained {request.algo} on {request.env_id} for {steps} steps in "
          f"{result.wall_s:.1f} s; mean return of the last 100 episodes "
          f"{result.log.recent_mean():.2f}; wrote {out}")
    if result.stopped_early_at_step is not None:
        print(f"rlcourse train: stopped by Ctrl-C at step {result.stopped_early_at_step} of "
              f"{config.total_steps}; the run directory {out} is complete", file=sys.stderr)
        return 130  # the shell's code for Ctrl-C: the budget was not spent (a sweep stops too)
    return 0


def _action_space(env_id: str) -> Any:
    """The action space of ``env_id``, from an instance made and closed."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        return env.action_space
    finally:
        env.close()
