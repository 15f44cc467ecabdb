"""Retrain the shipped agents of a reproduction with the commands their run directories recorded.

``rlcourse train`` writes the command it was started with into ``DIR/config.json`` (key
``command``). ``retrain`` runs that command again for each run directory a table reads, with
its ``--out`` pointed at a fresh folder, and only when the training succeeds swaps the new run
directory in for the old one. A failed or interrupted training therefore leaves the shipped
agent as it was. The trainings run one after another here (``backend="processes"``) or as Ray
tasks (``backend="ray"``), each asking for as many CPUs as the command's ``--workers``. A
training that starts from another one's run directory (``--set init_from=DIR``: a later stage of
a curriculum) waits until that one is retrained and installed, on either backend. A run
recorded in quick mode (``config.json``'s ``quick``) is retrained in quick mode, any other in
full mode, whatever ``RLCOURSE_QUICK`` says in the calling shell.

Every training runs as ``python -m rlcourse.cli train ...`` (what the ``rlcourse`` console
script calls) in a temporary folder of the machine that runs it; the files come back to this
process, which writes them beside the run directory and renames them into place. On a Ray
cluster every node therefore needs this package installed, but no shared file system.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from rlcourse.quick import QUICK_ENV_VAR

STDERR_TAIL_LINES = 20


class RetrainError(Exception):
    """A run directory whose recorded command cannot be retrained (named in the message)."""


@dataclass(frozen=True)
class Retrain:
    """One run directory and the training that regenerates it (``argv`` None: skipped)."""

    run_dir: Path
    argv: tuple[str, ...] | None
    """``("rlcourse", "train", ...)`` with ``--out`` set to ``run_dir``."""
    quick: bool = False
    """Whether the recorded run was trained in quick mode (it is retrained the same way)."""
    skip_reason: str = ""

    @property
    def name(self) -> str:
        return self.run_dir.name

    @property
    def command(self) -> str:
        """The command as a shell line (what ``--dry-run`` prints)."""
        assert self.argv is not None
        prefix = f"{QUICK_ENV_VAR}=1 " if self.quick else ""
        return prefix + shlex.join(self.argv)

    @property
    def starts_from(self) -> Path | None:
        """The run directory this training starts from (its ``--set init_from=...``), resolved
        as ``rlcourse.algos.base.initial_weights`` resolves it; None for a fresh start."""
        from rlcourse.algos.base import init_from_checkpoint_path

        assert self.argv is not None
        init_from = set_value(self.argv, "init_from")
        if not init_from:
            return None
        path = init_from_checkpoint_path(init_from)
        return (path.parent if path.name == "model.pt" else path).resolve()

    @property
    def cpus(self) -> int:
        """CPUs the training uses: its ``--workers`` (``--set workers=N``), else 1."""
        assert self.argv is not None
        workers = set_value(self.argv, "workers") or option_value(self.argv, "--workers")
        try:
            return max(int(workers), 1) if workers is not None else 1
        except ValueError:
            return 1


@dataclass
class Outcome:
    """What one training left: its exit code, output, and on success its run directory's files."""

    returncode: int
    stdout: str
    stderr: str
    wall_s: float
    files: dict[str, bytes] = field(default_factory=dict)


def option_value(argv: Sequence[str], option: str) -> str | None:
    """The last value given to ``option`` (``--opt V`` or ``--opt=V``) in ``argv``, or None."""
    value = None
    for i, arg in enumerate(argv):
        if arg == option and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith(option + "="):
            value = arg.split("=", 1)[1]
    return value


def set_value(argv: Sequence[str], key: str) -> str | None:
    """The last value given to setting ``key`` with ``--set key=V`` in ``argv``, or None."""
    value = None
    for i, arg in enumerate(argv[:-1]):
        if arg == "--set" and argv[i + 1].startswith(f"{key}="):
            value = argv[i + 1].split("=", 1)[1]
    return value


def with_out(argv: Sequence[str], out: str | os.PathLike) -> list[str]:
    """``argv`` with every ``--out`` removed and one ``--out out`` put in their place."""
    result: list[str] = []
    skip = False
    position = None
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg == "--out":
            skip = True
            position = len(result) if position is None else position
            continue
        if arg.startswith("--out="):
            position = len(result) if position is None else position
            continue
        result.append(arg)
    position = len(result) if position is None else position
    return result[:position] + ["--out", str(out)] + result[position:]


def plan(run_dir: str | os.PathLike) -> Retrain:
    """The retraining of one run directory, from the command its ``config.json`` recorded.

    A run directory that does not exist, or whose config has no ``command`` (agents trained
    before commands were recorded), is skipped with the reason; a command that is not an
    ``rlcourse train`` line raises ``RetrainError``.
    """
    from rlcourse.runs import read_config

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").is_file():
        return Retrain(run_dir, None, skip_reason="not shipped, so there is no recorded "
                       "command to retrain it with")
    try:
        config = read_config(run_dir)
    except ValueError as error:
        raise RetrainError(f"{run_dir.name}: {error}") from None
    command = config.get("command")
    if not command:
        return Retrain(run_dir, None, skip_reason="its config.json records no command (it was "
                       "trained before `rlcourse train` recorded them)")
    try:
        argv = shlex.split(command)
    except ValueError as error:
        raise RetrainError(f"{run_dir.name}: the recorded command {command!r} cannot be "
                           f"parsed ({error})") from None
    if argv[:2] != ["rlcourse", "train"]:
        raise RetrainError(f"{run_dir.name}: the recorded command {command!r} is not an "
                           "`rlcourse train ...` command")
    return Retrain(run_dir, tuple(with_out(argv, run_dir)), quick=bool(config.get("quick")))


WORK_DIR = Path("runs") / ".retrain"
"""Where a local retraining trains (``--train`` with the processes backend): a folder per
command, kept until its run is installed, so an interrupted ``--train`` resumes it."""


def work_dir_for(argv: Sequence[str]) -> Path:
    """The folder a local retraining of ``argv`` trains in (the same command, the same one)."""
    digest = hashlib.sha1(shlex.join(argv).encode()).hexdigest()[:12]
    name = Path(option_value(argv, "--out") or "run").name
    return WORK_DIR / f"{name}-{digest}"


def train_in_temp_dir(argv: Sequence[str], quick: bool = False,
                      work_dir: Path | None = None) -> Outcome:
    """Run ``rlcourse train ...`` (``argv`` as ``plan`` gives it) with its ``--out`` in a
    folder of its own: a fresh temporary one, or ``work_dir``, where a run that was stopped
    before is resumed from its resumable state (``rlcourse train --resume``) rather than
    trained again; on success the outcome holds that run directory's files (its resumable
    state left out) and ``work_dir`` is removed."""
    from rlcourse.resumable import STATE_FILE

    environment = dict(os.environ)
    environment.pop(QUICK_ENV_VAR, None)
    if quick:
        environment[QUICK_ENV_VAR] = "1"
    with contextlib.ExitStack() as stack:
        if work_dir is None:
            work_dir = Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix="rlcourse-retrain-")))
        out = work_dir / "run"
        if (out / STATE_FILE).is_file():
            command = [sys.executable, "-m", "rlcourse.cli", "train", "--resume", str(out),
                       "--no-progress"]
        else:
            shutil.rmtree(out, ignore_errors=True)
            command = [sys.executable, "-m", "rlcourse.cli", *with_out(argv, out)[1:]]
        start = time.perf_counter()
        completed = subprocess.run(command, capture_output=True, text=True, env=environment,
                                   stdin=subprocess.DEVNULL, check=False)
        wall_s = time.perf_counter() - start
        files: dict[str, bytes] = {}
        if completed.returncode == 0:
            files = {path.relative_to(out).as_posix(): path.read_bytes()
                     for path in sorted(out.rglob("*"))
                     if path.is_file() and not _resumable_file(path.name)}
            shutil.rmtree(work_dir, ignore_errors=True)
    return Outcome(completed.returncode, completed.stdout, completed.stderr, wall_s, files)


def _resumable_file(name: str) -> bool:
    """Whether a run directory's file is part of its resumable state (not shipped)."""
    from rlcourse.resumable import RESUME_FILES

    return name in RESUME_FILES or (name.startswith("resume-") and name.endswith(".npz"))


def install(job: Retrain, outcome: Outcome) -> None:
    """Write the new run directory beside ``job.run_dir`` and swap it in.

    The new files go to a hidden sibling folder (same file system, so the renames are atomic);
    then the old run directory is renamed away, the new one renamed into its place, and the
    old one deleted, files the training does not write included. Its ``config.json`` records
    the command with ``--out`` set to the run directory, as ``--dry-run`` prints it, and its
    logs are gzipped (``metrics.csv.gz``, ``updates.csv.gz``) as the shipped agents' are.
    """
    from rlcourse.runs import compress_logs, read_config, write_json

    target = job.run_dir
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.new-", dir=target.parent))
    old = None
    try:
        for relative, data in outcome.files.items():
            path = staging / relative
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        if (staging / "config.json").is_file():
            config = read_config(staging)
            config["command"] = shlex.join(job.argv or ())
            write_json(staging / "config.json", config)
        compress_logs(staging)
        os.chmod(staging, 0o777 & ~_umask())
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
        try:
            if old is not None:
                os.replace(target, old / target.name)
            os.replace(staging, target)
        except BaseException:
            if old is not None and (old / target.name).exists() and not target.exists():
                os.replace(old / target.name, target)  # put the shipped agent back
            raise
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
        if old is not None and target.exists():
            shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def failure_message(job: Retrain, outcome: Outcome) -> str:
    """Which agent failed, its exit code and the tail of what it wrote to stderr."""
    tail = (outcome.stderr or outcome.stdout).strip().splitlines()[-STDERR_TAIL_LINES:]
    body = "\n".join(f"    {line}" for line in tail) or "    (no output)"
    return (f"retraining {job.name} failed with exit code {outcome.returncode}; the shipped "
            f"agent in {job.run_dir} is unchanged.\n  command: {job.command}\n"
            f"  its stderr ended with:\n{body}")


def earlier_stages(run_dir: str | os.PathLike) -> list[Path]:
    """The run directories ``run_dir``'s training started from, earliest first: its recorded
    command's ``init_from``, that run's ``init_from``, and so on, as long as each is a run
    directory with a ``config.json`` (a curriculum's earlier stages; empty for a fresh start)."""
    stages: list[Path] = []
    current = Path(run_dir).resolve()
    while True:
        try:
            job = plan(current)
        except RetrainError:
            break
        start = job.starts_from if job.argv is not None else None
        if start is None or start == current or start in stages or not (
                start / "config.json").is_file():
            break
        stages.insert(0, start)
        current = start
    return stages


def with_earlier_stages(run_dirs: Iterable[str | os.PathLike]) -> list[Path]:
    """``run_dirs`` in order, each after its ``earlier_stages`` (those not listed already), so
    that a retraining that follows the list trains every curriculum's stages in order."""
    listed: list[Path] = []
    seen: set[Path] = set()
    for run_dir in run_dirs:
        for path in [*earlier_stages(run_dir), Path(run_dir)]:
            if path.resolve() not in seen:
                seen.add(path.resolve())
                listed.append(path)
    return listed


def prerequisites(jobs: Sequence[Retrain]) -> dict[Path, Path]:
    """For each job that starts from another job's run directory (a curriculum's later stage,
    ``--set init_from=DIR``), that directory, keyed by the job's own run directory; such a job
    must wait until the earlier stage is retrained and installed."""
    run_dirs = {job.run_dir.resolve() for job in jobs}
    needs = {}
    for job in jobs:
        start = job.starts_from
        if start is not None and start in run_dirs and start != job.run_dir.resolve():
            needs[job.run_dir.resolve()] = start
    return needs


def in_curriculum_order(jobs: Sequence[Retrain]) -> list[Retrain]:
    """``jobs`` reordered so that each comes after the job whose run directory it starts from,
    otherwise in the order given. Raises ``RetrainError`` for a cycle."""
    needs = prerequisites(jobs)
    ordered: list[Retrain] = []
    placed: set[Path] = set()
    waiting = list(jobs)
    while waiting:
        ready = [job for job in waiting if needs.get(job.run_dir.resolve(), None) in
                 placed | {None}]
        if not ready:
            raise RetrainError("these runs start from one another in a cycle (init_from): "
                               + ", ".join(job.name for job in waiting))
        ordered.append(ready[0])
        placed.add(ready[0].run_dir.resolve())
        waiting.remove(ready[0])
    return ordered


def _run_processes(jobs: list[Retrain], bar: Any) -> Iterable[tuple[Retrain, Outcome]]:
    # The caller installs each new run directory before asking for the next one, so a later
    # stage of a curriculum starts from the retrained earlier stage.
    for job in jobs:
        bar.set_postfix_str(job.name)
        yield job, train_in_temp_dir(job.argv or (), job.quick, work_dir_for(job.argv or ()))


def _run_ray(jobs: list[Retrain], bar: Any,
             address: str | None) -> Iterable[tuple[Retrain, Outcome]]:
    try:
        import ray
    except ModuleNotFoundError:
        raise RetrainError("--backend ray needs Ray: pip install -e '.[distributed]'") from None
    from rlcourse.algos.a3c_ray import init_ray

    started_here = not ray.is_initialized()
    if started_here:
        try:
            init_ray(address)
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise RetrainError(f"cannot start or join Ray (address {address or 'local'}): "
                               f"{error}") from None
    try:
        available = int(ray.cluster_resources().get("CPU", 0))
        too_big = [job for job in jobs if job.cpus > available]
        if too_big:
            raise RetrainError(
                f"{too_big[0].name} asks for {too_big[0].cpus} CPUs (its --workers) but the Ray "
                f"cluster has {available}; join a larger cluster with --address")
        task = ray.remote(train_in_temp_dir)
        needs = prerequisites(jobs)
        waiting = list(jobs)
        pending: dict[Any, Retrain] = {}
        unfinished = {job.run_dir.resolve() for job in jobs}
        while waiting or pending:
            # A later stage of a curriculum is submitted once its earlier stage is installed
            # (the caller installs each outcome before this generator resumes).
            for job in [j for j in waiting if needs.get(j.run_dir.resolve()) not in unfinished]:
                waiting.remove(job)
                # Ray's overloads take train_in_temp_dir for one argument (quick has a default).
                reference = task.options(num_cpus=job.cpus).remote(  # type: ignore[call-arg]
                    list(job.argv or ()), job.quick)
                pending[reference] = job
            finished, _ = ray.wait(list(pending), num_returns=1)
            for reference in finished:
                job = pending.pop(reference)
                try:
                    outcome = ray.get(reference)
                except Exception as error:  # noqa: BLE001  (Ray wraps the task's error)
                    outcome = Outcome(-1, "", f"the Ray task failed: {error}", 0.0)
                yield job, outcome
                unfinished.discard(job.run_dir.resolve())
    finally:
        if started_here:
            ray.shutdown()


def retrain(run_dirs: Iterable[str | os.PathLike], backend: str = "processes",
            address: str | None = None, dry_run: bool = False, progress: bool | None = None,
            out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Retrain every run directory in ``run_dirs`` with its recorded command.

    Run directories without a recorded command are reported and skipped. With ``dry_run``, only
    prints each command (``--out`` set to its run directory). A run that starts from another's
    run directory (``init_from``) is trained after it, from the new agent, or from the shipped
    one if that retraining failed. Returns the number of trainings
    that failed; each failure is reported on ``err`` with the agent, its exit code and the tail
    of its stderr, and leaves that run directory untouched.
    """
    from rlcourse.progress import progress_bar

    out = out or sys.stdout
    err = err or sys.stderr
    if backend not in ("processes", "ray"):
        raise RetrainError(f"unknown backend {backend!r}; choose processes or ray")
    if address and backend != "ray":
        raise RetrainError("--address applies to --backend ray")
    jobs = [plan(run_dir) for run_dir in run_dirs]
    for job in jobs:
        if job.argv is None:  # a comment, so that a dry run's output is still a shell script
            print(f"# skipping {job.name}: {job.skip_reason}", file=out if dry_run else err)
    jobs = in_curriculum_order([job for job in jobs if job.argv is not None])
    if dry_run:
        for job in jobs:
            print(job.command, file=out)
        return 0
    failures = 0
    bar = progress_bar(len(jobs), f"retraining ({backend})", progress, unit="run")
    try:
        runs = (_run_ray(jobs, bar, address) if backend == "ray"
                else _run_processes(jobs, bar))
        for job, outcome in runs:
            if outcome.returncode == 0:
                install(job, outcome)
                bar.write(f"retrained {job.name} in {outcome.wall_s:.0f} s", file=err)
            else:
                failures += 1
                bar.write(failure_message(job, outcome), file=err)
            bar.update(1)
    finally:
        bar.close()
    return failures
