"""One way to train into a run directory, with Python values: ``train_run``, and to continue
one that stopped: ``resume_run``.

``rlcourse train`` (``rlcourse.cli``) parses its arguments (``add_train_arguments``) into a
``TrainRequest`` and calls ``train_run``; the sweeps (``rlcourse reproduce learning-curves``)
build their requests directly. Quick mode is a value here (``TrainRequest.quick``); only the
command line reads it from the environment (``RLCOURSE_QUICK``).

Every run writes its resumable state into its directory every ``checkpoint_minutes``
(``rlcourse.resumable``); ``rlcourse train --resume DIR`` (``resume_run``) continues it with the
command it recorded, from that state: the same budget (or a longer one), the logs continued,
``config.json``'s ``resumes`` saying when and from which step.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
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
    spent; 130: Ctrl-C (or SIGTERM) stopped it early, the run directory is complete and
    resumable; 1: the training failed, the best network so far is kept).

    The run directory is written as the README describes (``config.json`` first, the best
    network and the evaluations as they come, the episodes every minute, the resumable state
    every ``checkpoint_minutes``, everything at the end), atomically. Raises
    ``TrainRequestError`` before anything is written when the request cannot be trained, and
    when the folder already holds a run (without ``overwrite``) or another training is writing
    to it.
    """
    from rlcourse.runs import RunDirectory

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
    return _train_into(run, algorithm, config, request.algo, request.env_id, request.progress)


def resume_run(run_dir: str | Path, total_steps: int | None = None,
               progress: bool | None = None) -> int:
    """Continue the run in ``run_dir`` from its resumable state, with the command it recorded
    (``total_steps``: a longer budget); the exit code, as ``train_run``'s.

    Raises ``TrainRequestError`` (one line, nothing changed) when ``run_dir`` is no run
    directory, holds no resumable state or a corrupt one (the previous state is kept), a state
    of another algorithm or version, when today's settings for its command differ from the
    saved run's in anything but the budget, or when ``total_steps`` is below the steps done.
    """
    from rlcourse.resumable import ResumeError, read_state
    from rlcourse.runs import RunDirectory, read_config

    run_dir = Path(run_dir)
    try:
        recorded = read_config(run_dir)
        state = read_state(run_dir)
    except (FileNotFoundError, ValueError) as error:
        raise TrainRequestError(str(error)) from None
    if state.get("algo") != recorded["algo"]:
        raise TrainRequestError(f"{run_dir}'s resumable state was written by "
                                f"{state.get('algo')!r}, its run by {recorded['algo']!r}: "
                                "it belongs to another run")
    request = request_from_command(recorded.get("command") or "", quick=bool(recorded["quick"]))
    if request.algo != recorded["algo"]:
        raise TrainRequestError(f"{run_dir}'s recorded command trains {request.algo!r}, its "
                                f"run is {recorded['algo']!r}")
    algorithm, config = build_request_config(request)
    config.total_steps = int(state["config"]["total_steps"] if total_steps is None
                             else total_steps)
    if total_steps is not None and total_steps < state["steps"]:
        raise TrainRequestError(f"--total-steps {config.total_steps} is below the "
                                f"{state['steps']} steps the run has taken; give a larger "
                                "budget, or leave it out to keep the run's own")
    today, saved = dataclasses.asdict(config), dict(state["config"])
    changed = sorted(key for key in set(today) | set(saved)
                     if key != "total_steps" and today.get(key) != saved.get(key))
    if changed:
        raise TrainRequestError(
            f"the settings of {run_dir}'s command differ from those it was trained with in "
            f"{changed} (saved: {[saved.get(k) for k in changed]}, now: "
            f"{[today.get(k) for k in changed]}); only the budget may change with --resume")
    state["memory_files"] = {
        name: run_dir / file for name, file in state.get("memory_files", {}).items()
        if (run_dir / file).is_file()}
    lost = sorted(set(state.get("memories", [])) - set(state["memory_files"]))
    if lost:
        print(f"rlcourse train: the saved run has no {', '.join(lost)} memory "
              "(save_replay was off, or its file is gone): it starts empty", file=sys.stderr)
    try:
        run = RunDirectory.reopen(run_dir, {"utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                 time.gmtime()),
                                            "at_step": int(state["steps"]),
                                            "total_steps": config.total_steps})
    except ValueError as error:
        raise TrainRequestError(str(error)) from None
    try:
        return _train_into(run, algorithm, config, request.algo, request.env_id, progress,
                           resume_from=state)
    except ResumeError as error:
        raise TrainRequestError(str(error)) from None


def _train_into(run: Any, algorithm: Any, config: Any, algo: str, env_id: str,
                progress: bool | None, resume_from: dict[str, Any] | None = None) -> int:
    """Train ``config`` into the open run directory ``run``; the exit code."""
    from rlcourse.algos.base import InitFromError, TrainingFailed
    from rlcourse.training import Callbacks

    out = run.path
    try:
        callbacks = Callbacks(on_episodes=run.episode_writer(), on_best=run.save_best,
                              on_evaluation=run.save_evaluations, stop_on_interrupt=True,
                              on_checkpoint=checkpoint_writer(out, algo, config),
                              resume_from=resume_from)
        try:
            result = algorithm.train()(config, progress=progress, callbacks=callbacks)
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
        run.finish(result, f"{algo} on {env_id}")
    finally:
        run.close()  # the folder is free for the next training
    steps = result.log.steps[-1] if result.log.steps else 0
    print(f"trained {algo} on {env_id} for {steps} steps in "
          f"{result.wall_s:.1f} s; mean return of the last 100 episodes "
          f"{result.log.recent_mean():.2f}; wrote {out}")
    if result.stopped_early_at_step is not None:
        print(f"rlcourse train: stopped by Ctrl-C or SIGTERM at step "
              f"{result.stopped_early_at_step} of {config.total_steps}; the run directory "
              f"{out} is complete (continue it with rlcourse train --resume {out})",
              file=sys.stderr)
        return 130  # the shell's code for Ctrl-C: the budget was not spent (a sweep stops too)
    return 0


def checkpoint_writer(run_dir: Path, algo: str, config: Any) -> Any:
    """``Callbacks.on_checkpoint`` for a run directory: each replay memory to
    ``resume-NAME-STEPS.npz`` (compressed), then the state to ``resume.pt`` (the one before
    kept as ``resume.prev.pt``), then the memory files neither state names are removed."""
    from rlcourse.replay import save_memory
    from rlcourse.resumable import PREVIOUS_STATE_FILE, STATE_FILE, write_state
    from rlcourse.runs import MEMORY_FILE_PATTERN

    settings = dataclasses.asdict(config)

    def write(state: dict[str, Any], memories: dict[str, Any]) -> None:
        files = {}
        for name, memory in memories.items():
            files[name] = f"resume-{name}-{state['steps']}.npz"
            save_memory(run_dir / files[name], memory)
        write_state(run_dir, {**state, "algo": algo, "config": settings,
                              "memory_files": files, "memories": sorted(memories)})
        keep = set(files.values()) | _memory_files_of(run_dir / PREVIOUS_STATE_FILE)
        keep |= _memory_files_of(run_dir / STATE_FILE)
        for path in run_dir.glob(MEMORY_FILE_PATTERN):
            if path.name not in keep:
                path.unlink()

    return write


def _memory_files_of(state_file: Path) -> set[str]:
    """The memory files a state names (none if it cannot be read)."""
    import torch

    try:
        state = torch.load(state_file, weights_only=True)
        return set(state.get("memory_files", {}).values())
    except Exception:  # noqa: BLE001  (no state, or a damaged one: it names nothing to keep)
        return set()


def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``rlcourse train`` (the command line and ``request_from_command`` read
    a command with them)."""
    parser.add_argument("algo", nargs="?", help="algorithm, e.g. reinforce")
    parser.add_argument("--env", help="Gymnasium id, e.g. CartPole-v1")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--total-steps", type=int)
    parser.add_argument("--workers", type=int,
                        help="worker processes of an asynchronous algorithm (a3c; default: "
                        "one per core)")
    parser.add_argument("--backend", choices=["processes", "ray"],
                        help="where a3c's workers run: forked processes (default) or Ray actors")
    parser.add_argument("--address", help="with --backend ray: the Ray cluster to join "
                        "(HOST:PORT or auto; default: start a local Ray instance)")
    parser.add_argument("--out", help="run directory (default runs/ALGO-ENV-seedN)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the run that --out already holds (refused otherwise)")
    parser.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a hyperparameter (repeatable)")
    parser.add_argument("--no-progress", dest="progress", action="store_false",
                        help="hide the progress bar")
    parser.add_argument("--resume", metavar="DIR",
                        help="continue the run in DIR from its resumable state, with its "
                        "recorded command (only --total-steps, a longer budget, may be added)")


def request_from_arguments(args: argparse.Namespace, quick: bool,
                           command: str | None = None) -> TrainRequest:
    """The ``TrainRequest`` of parsed ``rlcourse train`` options."""
    if args.algo is None or args.env is None:
        raise TrainRequestError("rlcourse train needs ALGO and --env ENV_ID (or --resume DIR)")
    return TrainRequest(
        algo=args.algo, env_id=args.env, out=args.out, seed=args.seed,
        total_steps=args.total_steps, workers=args.workers, backend=args.backend,
        address=args.address, assignments=tuple(args.set or ()), quick=quick,
        overwrite=args.overwrite, progress=None if args.progress else False, command=command)


def request_from_command(command: str, quick: bool) -> TrainRequest:
    """The ``TrainRequest`` of a recorded ``rlcourse train ...`` command (``config.json``'s
    ``command``); a ``TrainRequestError`` when it is not one."""
    words = shlex.split(command)
    if words[:2] != ["rlcourse", "train"]:
        raise TrainRequestError(f"the recorded command {command!r} is not an `rlcourse train` "
                                "command: this run cannot be resumed")
    parser = argparse.ArgumentParser(prog="rlcourse train", exit_on_error=False)
    add_train_arguments(parser)
    try:
        args = parser.parse_args(words[2:])
    except (argparse.ArgumentError, SystemExit):
        raise TrainRequestError(f"the recorded command {command!r} cannot be read") from None
    if args.resume:
        raise TrainRequestError(f"the recorded command {command!r} is itself a resume")
    return dataclasses.replace(request_from_arguments(args, quick, command), overwrite=False)


def _action_space(env_id: str) -> Any:
    """The action space of ``env_id``, from an instance made and closed."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        return env.action_space
    finally:
        env.close()
