"""Run directories: what one training run leaves behind.

    DIR/config.json   algorithm, environment, seed, every hyperparameter, the command
    DIR/metrics.csv   one row per finished episode: step,episode,return,length,wall_s
    DIR/updates.csv   one row per update: update,step and the algorithm's losses and diagnostics
                      (shipped agents keep both logs as metrics.csv.gz and updates.csv.gz,
                      where ``compress_log`` put them; ``open_log`` reads either form)
    DIR/model.pt      the checkpoint (see ``rlcourse.checkpoints``, ``rlcourse.algos.base``)
    DIR/curve.png     the learning curve

``RunDirectory`` is the one place that writes them. It refuses a folder that already holds a
run unless told to replace it, and a folder that another live training is writing to (it holds
an advisory lock on the folder while it trains; the lock goes with the process, even a killed
one, and is not taken on Windows, which lacks ``fcntl``).
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rlcourse.checkpoints import atomic_write_bytes

METRIC_COLUMNS = ("step", "episode", "return", "length", "wall_s")
RUN_FILES = ("config.json", "metrics.csv", "metrics.csv.gz", "updates.csv", "updates.csv.gz",
             "model.pt", "curve.png", "weights.json", "resume.pt", "resume.prev.pt")
"""A run's own files: what a training writes, its resumable state (``rlcourse.resumable``;
the replay memories beside it are ``resume-*.npz``) and ``rlcourse.tools.half_precision``'s
record of its ``model.pt`` (``--overwrite`` removes them all)."""
MEMORY_FILE_PATTERN = "resume-*.npz"


@dataclass
class EpisodeLog:
    """Finished training episodes, in the order they finished."""

    steps: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    workers: list[int] = field(default_factory=list)
    """The worker that played each episode (A3C); empty for single-process trainers."""

    def add(self, step: int, episode_return: float, length: int, wall_s: float,
            worker: int | None = None) -> None:
        """Record one finished episode (``step`` = environment steps taken so far in total;
        ``worker``: the process that played it, for asynchronous trainers)."""
        self.steps.append(int(step))
        self.returns.append(float(episode_return))
        self.lengths.append(int(length))
        self.wall_s.append(float(wall_s))
        if worker is not None:
            self.workers.append(int(worker))

    def __len__(self) -> int:
        return len(self.returns)

    def state_dict(self) -> dict[str, list]:
        """The log as plain lists."""
        return {"steps": list(self.steps), "returns": list(self.returns),
                "lengths": list(self.lengths), "wall_s": list(self.wall_s),
                "workers": list(self.workers)}

    def load_state_dict(self, state: dict[str, list]) -> None:
        """Continue from ``state_dict()``'s log (in place: the trainer's reference stays)."""
        for name in ("steps", "returns", "lengths", "wall_s", "workers"):
            getattr(self, name)[:] = list(state[name])

    def recent_mean(self, window: int = 100) -> float:
        """Mean return of the last ``window`` episodes (nan before the first one)."""
        recent = self.returns[-window:]
        return sum(recent) / len(recent) if recent else float("nan")

    def to_csv(self) -> str:
        """The log as CSV text with the columns ``step,episode,return,length,wall_s`` (and
        ``worker`` where the episodes were played by several workers)."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        with_workers = len(self.workers) == len(self.returns) and bool(self.workers)
        writer.writerow(METRIC_COLUMNS + (("worker",) if with_workers else ()))
        for i, (s, r, n, w) in enumerate(
            zip(self.steps, self.returns, self.lengths, self.wall_s, strict=True)
        ):
            row = [s, i + 1, f"{r:.6g}", n, f"{w:.3f}"]
            writer.writerow(row + [self.workers[i]] if with_workers else row)
        return buffer.getvalue()


def read_metrics(run_dir: str | os.PathLike) -> dict[str, list[float]]:
    """Read ``DIR/metrics.csv`` (or the ``metrics.csv.gz`` in its place) into columns of
    numbers."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file() and not path.with_name("metrics.csv.gz").is_file():
        raise FileNotFoundError(f"no metrics.csv in {run_dir}: is it a run directory?")
    with open_log(path) as f:
        rows = list(csv.DictReader(f))
    return {column: [float(row[column]) for row in rows] for column in METRIC_COLUMNS}


def open_log(path: str | os.PathLike) -> io.TextIOBase:
    """Open a run's ``metrics.csv`` or ``updates.csv`` for reading, or the ``.gz`` that
    ``compress_log`` left in its place (a path ending in ``.gz`` is read as gzip)."""
    path = Path(path)
    compressed = path.with_name(path.name + ".gz")
    if not path.exists() and compressed.exists():
        path = compressed
    if path.suffix == ".gz":
        return gzip.open(path, "rt", newline="")
    return open(path, newline="")


LOG_FILES = ("metrics.csv", "updates.csv")


def compress_log(run_dir: str | os.PathLike, name: str = "updates.csv") -> int:
    """Replace ``DIR/NAME`` (``metrics.csv`` or ``updates.csv``) by ``DIR/NAME.gz`` (gzip level
    9, no timestamp, so the same log gives the same bytes), written atomically before the CSV
    is removed; the bytes saved. Shipped agents keep their logs this way, a third of the size
    or less, and everything that reads a log (``read_metrics``, ``open_log``) reads either."""
    if name not in LOG_FILES:
        raise ValueError(f"compress_log compresses a run's {' or '.join(LOG_FILES)}, not {name!r}")
    source = Path(run_dir) / name
    if not source.is_file():
        raise FileNotFoundError(f"no {name} in {run_dir}")
    data = source.read_bytes()
    packed = gzip.compress(data, compresslevel=9, mtime=0)
    atomic_write_bytes(source.with_name(name + ".gz"), packed)
    source.unlink()
    return len(data) - len(packed)


def compress_logs(run_dir: str | os.PathLike) -> dict[str, int]:
    """``compress_log`` for each of ``LOG_FILES`` that ``run_dir`` holds: the bytes saved by
    name (empty where there was nothing to compress)."""
    return {name: compress_log(run_dir, name) for name in LOG_FILES
            if (Path(run_dir) / name).is_file()}


def write_json(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    atomic_write_bytes(path, (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


def read_config(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Read ``DIR/config.json``; a clear error if ``run_dir`` is not a run directory."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{run_dir} is not a run directory: it has no config.json "
            "(run directories are made by `rlcourse train`)"
        )
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON ({error.msg} at line {error.lineno}, column "
                         f"{error.colno}); it should be the object `rlcourse train` wrote, "
                         "with the keys algo, env_id, seed and config") from None
    if not isinstance(config, dict):
        raise ValueError(f"{path} holds a JSON {type(config).__name__}, expected the object "
                         "`rlcourse train` wrote (keys algo, env_id, seed, config)")
    missing = [key for key in ("algo", "env_id") if key not in config]
    if missing:
        raise ValueError(f"{path} lacks the key {missing[0]!r}; a run directory's config.json "
                         "names at least algo and env_id")
    return config


class RunDirectory:
    """The folder one training run writes: see the module docstring for its files.

    ``config`` is written at once (so a stopped run still says what it was), the best network
    whenever a trainer finds one (``save_best``), the episodes so far every minute or so
    (``episode_writer``, so that a long run can be watched and a killed one keeps its history),
    and everything at the end (``finish``). Every file is written atomically.
    """

    def __init__(self, path: str | os.PathLike, config: dict[str, Any],
                 overwrite: bool = False) -> None:
        """Take the folder ``path`` (made if missing) for a new run and write its config.

        Raises:
            ValueError: another training is writing to ``path``; or ``path`` already holds a
                run (its ``config.json`` or ``model.pt``) and ``overwrite`` is False. With
                ``overwrite`` the old run's files (``RUN_FILES``) are removed first, so the
                two runs never mix; other files in the folder are left alone.
        """
        self.path = Path(path)
        self.config = dict(config)
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"{self.path} is a file; a run directory must be a folder")
        self._made_here = not self.path.exists()
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = _lock_folder(self.path)
        try:
            holds_a_run = any((self.path / name).exists() for name in ("config.json", "model.pt"))
            if holds_a_run and not overwrite:
                raise ValueError(
                    f"{self.path} already holds a run ({_describe_run(self.path)}); choose "
                    "another --out, or pass --overwrite to replace it")
            for name in RUN_FILES:
                (self.path / name).unlink(missing_ok=True)
            for memory in self.path.glob(MEMORY_FILE_PATTERN):
                memory.unlink()
            write_json(self.path / "config.json", self.config)
        except BaseException:
            self.close()
            raise

    @classmethod
    def reopen(cls, path: str | os.PathLike, record: dict[str, Any]) -> RunDirectory:
        """Take the folder of an existing run to continue it (``rlcourse train --resume``):
        its files are kept, ``record`` (``{"utc", "at_step", "total_steps"}``) is appended to
        ``config.json``'s ``resumes``, and what only a finished run has is cleared until it
        finishes again. A ValueError when another training is writing to it."""
        run = cls.__new__(cls)
        run.path, run._made_here = Path(path), False
        run._lock = _lock_folder(run.path)
        try:
            run.config = read_config(run.path)
            for key in ("train_wall_s", "stopped_early_at_step"):
                run.config.pop(key, None)
            run.config.setdefault("resumes", []).append(dict(record))
            run.config["config"]["total_steps"] = record["total_steps"]
            write_json(run.path / "config.json", run.config)
        except BaseException:
            run.close()
            raise
        return run

    def close(self) -> None:
        """Let another training take the folder (the process's exit does the same)."""
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None

    def discard(self) -> None:
        """Undo a run that could not start: remove its files, and the folder if this run made
        it and nothing else is in it, so the same ``--out`` can be used again."""
        for name in RUN_FILES:
            (self.path / name).unlink(missing_ok=True)
        if self._made_here and not any(self.path.iterdir()):
            self.path.rmdir()

    def save_best(self, steps: int, checkpoint: dict[str, Any]) -> None:
        """Keep the best network so far: ``model.pt``, and its step in ``config.json``."""
        from rlcourse.checkpoints import save_checkpoint

        self.config["selected_step"] = steps
        write_json(self.path / "config.json", self.config)
        save_checkpoint(self.path / "model.pt", checkpoint)

    def save_evaluations(self, evaluations: list[dict[str, float]]) -> None:
        """Record the evaluations so far in ``config.json`` as each one ends, so a run that is
        killed, not stopped, still says what its evaluations scored."""
        self.config["evaluations"] = list(evaluations)
        write_json(self.path / "config.json", self.config)

    def episode_writer(self, every_s: float = 60.0,
                       clock: Callable[[], float] = time.monotonic
                       ) -> Callable[[int, EpisodeLog], bool]:
        """A trainer ``callback`` that rewrites ``metrics.csv`` with the episodes finished so
        far, at most once every ``every_s`` seconds; it never asks the trainer to stop."""
        last_write = clock()

        def write_episodes(steps: int, log: EpisodeLog) -> bool:
            nonlocal last_write
            if clock() - last_write >= every_s:
                atomic_write_bytes(self.path / "metrics.csv", log.to_csv().encode())
                last_write = clock()
            return False

        return write_episodes

    def finish(self, result: Any, title: str) -> Path:
        """Write everything a finished ``train`` result holds (``rlcourse.algos.base``)."""
        from rlcourse.checkpoints import save_checkpoint
        from rlcourse.plotting import save_learning_curve

        self.config["train_wall_s"] = round(result.wall_s, 3)
        if getattr(result, "evaluations", None):
            self.config["selected_step"] = result.selected_step
            self.config["evaluations"] = result.evaluations
        write_json(self.path / "config.json", self.config)
        atomic_write_bytes(self.path / "metrics.csv", result.log.to_csv().encode())
        updates = getattr(result, "updates", None)
        if updates is not None:
            atomic_write_bytes(self.path / "updates.csv", updates.to_csv().encode())
        save_checkpoint(self.path / "model.pt", result.checkpoint())
        save_learning_curve(result.log.steps, result.log.returns, self.path / "curve.png",
                            title=title)
        return self.path


def _lock_folder(path: Path) -> int | None:
    """An exclusive advisory lock on the folder ``path``, held by the returned descriptor
    (None where ``fcntl`` is missing); a ValueError when another process holds it."""
    try:
        import fcntl
    except ImportError:  # Windows: no lock, as before
        return None
    descriptor = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(descriptor)
        raise ValueError(f"another training is writing to {path} right now; wait for it to "
                         "end (or stop it), or choose another --out") from None
    except OSError:  # a file system without locks (some network mounts): train unlocked
        os.close(descriptor)
        return None
    return descriptor


def _describe_run(path: Path) -> str:
    """``"dqn on CartPole-v1, seed 0, trained"``, or what can be said of a damaged run."""
    try:
        config = read_config(path)
    except (FileNotFoundError, ValueError):
        return "its model.pt"
    state = ("trained" if config.get("train_wall_s") is not None else
             "unfinished or still running elsewhere")
    return f"{config['algo']} on {config['env_id']}, seed {config.get('seed')}, {state}"
