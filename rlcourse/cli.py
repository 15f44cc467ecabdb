"""The ``rlcourse`` command line: train, evaluate, video, reproduce, release and grade.

    rlcourse train ALGO --env ENV_ID [--seed N] [--total-steps N] [--out DIR [--overwrite]]
                   [--set k=v ...]
    rlcourse evaluate DIR [--episodes 100] [--seed 10000] [--json] [--env ENV_ID]
    rlcourse video DIR --out FILE.mp4
    rlcourse reproduce --list | ID [--quick] [--json] [--out DIR]
                       [--train [--dry-run] [--backend processes|ray] [--address ADDRESS]]
    rlcourse reproduce comparison-table-1 --json --cells ALGO:TASK [...]
    rlcourse reproduce learning-curves --env ENV_ID --out DIR [--seeds 0 1 2 3 4]
                       [--algos ALGO[:key=value,...] ...] [--episodes N] [--slim] [--quick]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from rlcourse.quick import is_quick
from rlcourse.seed_ranges import TEST_SEED


class UsageError(Exception):
    """A mistake in what the user typed: printed as one line, exit code 2."""


def _train(args: argparse.Namespace) -> int:
    from rlcourse.runner import (
        TrainRequestError,
        request_from_arguments,
        resume_run,
        train_run,
    )

    try:
        if args.resume:
            given = [f"--{name.replace('_', '-')}" for name in
                     ("algo", "env", "seed", "workers", "backend", "address", "out", "set")
                     if getattr(args, name)] + (["--overwrite"] if args.overwrite else [])
            if given:
                raise TrainRequestError(
                    f"--resume continues the run's recorded command: {', '.join(given)} "
                    "cannot be given with it (only --total-steps, a longer budget, and "
                    "--no-progress)")
            return resume_run(args.resume, args.total_steps,
                              progress=None if args.progress else False)
        # --overwrite is left out of the recorded command: it says where to write, not how.
        command = ["rlcourse", *(arg for arg in args.argv if arg != "--overwrite")]
        return train_run(request_from_arguments(args, is_quick(), shlex.join(command)))
    except TrainRequestError as error:
        raise UsageError(str(error)) from None


def _spaces(env_id: str) -> tuple[Any, Any]:
    """``(observation_space, action_space)`` of ``env_id``, from an instance made and closed."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def _same_spaces(trained: Any, other: Any) -> bool:
    """Whether an agent of one pair of spaces can act in the other: equal shapes, and equal
    action sets (a Discrete's n, a Box's bounds)."""
    import gymnasium as gym

    (trained_obs, trained_act), (other_obs, other_act) = trained, other
    if trained_obs.shape != other_obs.shape or type(trained_act) is not type(other_act):
        return False
    if isinstance(trained_act, gym.spaces.Box):
        return bool(trained_act.shape == other_act.shape
                    and (trained_act.low == other_act.low).all()
                    and (trained_act.high == other_act.high).all())
    return trained_act == other_act


def _load_agent(run_dir: str, deterministic: bool = True,
                env_id: str | None = None) -> tuple[Any, str]:
    """The run's greedy (or sampling) ``act_fn`` and the environment it plays: the one it was
    trained on, or ``env_id``, which must have the same observation and action spaces."""
    import rlcourse  # noqa: F401
    from rlcourse.algos.registry import act_fn_from_checkpoint
    from rlcourse.checkpoints import load_checkpoint
    from rlcourse.runs import read_config

    try:
        config = read_config(run_dir)
        checkpoint = load_checkpoint(Path(run_dir) / "model.pt")
        if env_id is not None and env_id != config["env_id"]:
            from rlcourse.envs.vector import check_env_id

            check_env_id(env_id)  # a ValueError naming close matches, reported as usage
            other = _spaces(env_id)
            if not _same_spaces(_spaces(config["env_id"]), other):
                raise UsageError(
                    f"--env {env_id}: its observation and action spaces {other} differ from "
                    f"those of {config['env_id']}, which the agent in {run_dir} was trained "
                    "on; name an environment with the same spaces")
        env_id = env_id or config["env_id"]
        return act_fn_from_checkpoint(checkpoint, env_id, deterministic), env_id
    except (FileNotFoundError, ValueError, KeyError) as error:
        raise UsageError(str(error)) from None


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from rlcourse.evaluation import evaluate

    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    act_fn, env_id = _load_agent(args.dir, deterministic=not args.stochastic, env_id=args.env)
    result = evaluate(act_fn, env_id, episodes=args.episodes, seed=args.seed,
                      info_key=args.info)
    summary: dict[str, Any] = result.summary()
    if args.info is not None:
        values = np.array(result.info)
        if np.isnan(values).any():
            raise UsageError(f"{env_id} does not report {args.info!r} in its info at the end "
                             "of every episode; leave --info out or name a key it reports")
        summary[args.info] = {"mean": float(values.mean()), "std": float(values.std()),
                              "min": float(values.min()), "max": float(values.max())}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{env_id}: {result}")
        if args.info is not None:
            stats = summary[args.info]
            print(f"{args.info}: mean {stats['mean']:.2f} +- {stats['std']:.2f} "
                  f"(min {stats['min']:.2f}, max {stats['max']:.2f})")
    return 0


def _video(args: argparse.Namespace) -> int:
    from rlcourse.video import record_frames, write_mp4

    if not args.out.endswith(".mp4"):
        raise UsageError(f"--out must name an .mp4 file, got {args.out!r}")
    act_fn, env_id = _load_agent(args.dir)
    frames, total = record_frames(act_fn, env_id, seed=args.seed, max_steps=args.max_steps,
                                  width=args.width)
    write_mp4(frames, args.out, fps=args.fps)
    print(f"wrote {args.out}: {len(frames)} frames, episode return {total:.2f}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from rlcourse.reproduce import REPRODUCTIONS, get_reproduction, run_reproduction

    if args.list or args.id is None:
        for reproduction in REPRODUCTIONS.values():
            print(f"{reproduction.id:24s} {reproduction.title}")
        return 0
    try:
        reproduction = get_reproduction(args.id)
    except KeyError as error:
        raise UsageError(error.args[0]) from None
    options = {name: getattr(args, name) for name in ("env", "seeds", "algos", "episodes",
                                                      "slim", "cells")
               if getattr(args, name) is not None and getattr(args, name) is not False}
    unknown = [name for name in options if name not in reproduction.options]
    if unknown:
        owner = "comparison-table-1" if unknown[0] == "cells" else "learning-curves"
        raise UsageError(f"--{unknown[0]} applies to {owner}, not {args.id}")
    if "env" in reproduction.options:
        if args.train or args.dry_run or args.backend or args.address:
            raise UsageError(f"{args.id} trains its agents itself: --train, --dry-run, "
                             "--backend and --address do not apply")
        from rlcourse.reproduce.learning_curves import check_options

        if args.env is None:
            raise UsageError(f"{args.id} needs --env, e.g. --env CartPole-v1")
        if args.out is None:
            raise UsageError(f"{args.id} needs --out DIR, the folder for the run directories "
                             "and summary.json")
        try:
            check_options(args.env, args.seeds or (0, 1, 2, 3, 4), args.algos, args.episodes,
                          args.quick or is_quick())
        except ValueError as error:
            raise UsageError(str(error)) from None
    if args.address and args.backend != "ray":
        raise UsageError("--address applies to --backend ray")
    if (args.backend or args.address) and not (args.train or args.dry_run):
        raise UsageError("--backend and --address choose where --train retrains the agents")
    if args.train or args.dry_run:
        from rlcourse.reproduce.retrain import RetrainError, retrain

        if not reproduction.agent_dirs():
            raise UsageError(f"{args.id} tests no trained agents, so --train has nothing to "
                             "retrain")
        try:
            failures = retrain(reproduction.agent_dirs(), backend=args.backend or "processes",
                               address=args.address, dry_run=args.dry_run)
        except RetrainError as error:
            print(f"rlcourse reproduce: error: {error}", file=sys.stderr)
            return 1
        if args.dry_run:
            return 0
        if failures:
            print(f"rlcourse reproduce: error: {failures} retraining(s) failed (see above); "
                  "the table was not built", file=sys.stderr)
            return 1
    try:
        results = run_reproduction(args.id, quick=args.quick or is_quick(), out_dir=args.out,
                                   **options)
    except (FileNotFoundError, ValueError, RuntimeError) as error:
        print(f"rlcourse reproduce: error: {error}", file=sys.stderr)
        return 1
    table = reproduction.format(results)
    if args.json:
        print(json.dumps(results))
    elif table is not None:
        print(table, end="")
    else:
        print(json.dumps(results, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    from rlcourse.runner import add_train_arguments

    parser = argparse.ArgumentParser(prog="rlcourse", description="The rlcourse command line.")
    commands = parser.add_subparsers(dest="command", required=True)

    train = commands.add_parser("train", help="train an agent and write a run directory")
    add_train_arguments(train)
    train.set_defaults(func=_train)

    evaluate = commands.add_parser("evaluate", help="evaluate a trained agent")
    evaluate.add_argument("dir", help="run directory")
    evaluate.add_argument("--episodes", type=int, default=100)
    evaluate.add_argument("--seed", type=int, default=TEST_SEED,
                          help=f"episode i is seeded SEED + i (default {TEST_SEED}: the "
                               "course's test seeds, on which nothing was chosen)")
    evaluate.add_argument("--json", action="store_true")
    evaluate.add_argument("--env", metavar="ENV_ID",
                          help="play another environment with the same observation and "
                               "action spaces (default: the one trained on), e.g. the plain "
                               "walker's agent on the hardcore course")
    evaluate.add_argument("--info", metavar="KEY",
                          help="also summarise this entry of each episode's final info (Flappy "
                               "Bird: score, the pipes passed)")
    evaluate.add_argument("--stochastic", action="store_true",
                          help="sample actions instead of taking the most likely one")
    evaluate.set_defaults(func=_evaluate)

    video = commands.add_parser("video", help="record the trained agent as an MP4")
    video.add_argument("dir", help="run directory")
    video.add_argument("--out", required=True, help="FILE.mp4")
    video.add_argument("--seed", type=int, default=0)
    video.add_argument("--max-steps", type=int, default=500)
    video.add_argument("--width", type=int, default=320)
    video.add_argument("--fps", type=int, default=30)
    video.set_defaults(func=_video)

    reproduce = commands.add_parser("reproduce", help="regenerate a published figure or table")
    reproduce.add_argument("id", nargs="?")
    reproduce.add_argument("--list", action="store_true")
    reproduce.add_argument("--quick", action="store_true")
    reproduce.add_argument("--json", action="store_true")
    reproduce.add_argument("--out", help="folder for the figure (learning-curves: for the run "
                           "directories and summary.json)")
    reproduce.add_argument("--env", help="learning-curves: the Gymnasium id to train on")
    reproduce.add_argument("--seeds", type=int, nargs="+",
                           help="learning-curves: the training seeds (default 0 1 2 3 4)")
    reproduce.add_argument("--algos", nargs="+", metavar="ALGO[:key=value,...]",
                           help="learning-curves: the algorithms (default: every one with tuned "
                           "defaults for --env), each optionally with --set overrides")
    reproduce.add_argument("--episodes", type=int,
                           help="learning-curves: greedy test episodes per run (default 100)")
    reproduce.add_argument("--slim", action="store_true",
                           help="learning-curves: keep only config.json, metrics.csv (gzipped) "
                           "and model.pt of each run")
    reproduce.add_argument("--cells", nargs="+", metavar="ALGO:TASK",
                           help="comparison-table-1: test only these cells again (e.g. "
                           "a3c:flappy-bird) and take the others from the stored table")
    reproduce.add_argument("--train", action="store_true",
                           help="first retrain the table's agents with the commands their run "
                           "directories recorded (a failed training keeps the shipped agent)")
    reproduce.add_argument("--dry-run", action="store_true",
                           help="print the commands --train would run, and stop")
    reproduce.add_argument("--backend", choices=["processes", "ray"],
                           help="with --train: run the trainings one after another here "
                           "(default) or as Ray tasks")
    reproduce.add_argument("--address", help="with --backend ray: the Ray cluster to join "
                           "(HOST:PORT or auto; default: start a local Ray instance)")
    reproduce.set_defaults(func=_reproduce)

    try:
        from rlcourse.grading.cli import register_commands
    except ModuleNotFoundError as error:  # the grading package is optional while it is built
        if error.name not in ("rlcourse.grading", "rlcourse.grading.cli"):
            raise
    else:
        register_commands(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rlcourse`` command."""
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return int(args.func(args) or 0)
    except UsageError as error:
        print(f"rlcourse {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
