"""Run directories: what one training run leaves behind.

    DIR/config.json   algorithm, environment, seed and every hyperparameter
    DIR/metrics.csv   one row per finished episode: step,episode,return,length,wall_s
    DIR/model.pt      the checkpoint (see ``rlcourse.checkpoints``)
    DIR/curve.png     the learning curve
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rlcourse.checkpoints import atomic_write_bytes

METRIC_COLUMNS = ("step", "episode", "return", "length", "wall_s")


@dataclass
class EpisodeLog:
    """Finished training episodes, in the order they finished."""

    steps: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)

    def add(self, step: int, episode_return: float, length: int, wall_s: float) -> None:
        """Record one finished episode (``step`` = environment steps taken so far in total)."""
        self.steps.append(int(step))
        self.returns.append(float(episode_return))
        self.lengths.append(int(length))
        self.wall_s.append(float(wall_s))

    def __len__(self) -> int:
        return len(self.returns)

    def recent_mean(self, window: int = 100) -> float:
        """Mean return of the last ``window`` episodes (nan before the first one)."""
        recent = self.returns[-window:]
        return sum(recent) / len(recent) if recent else float("nan")

    def to_csv(self) -> str:
        """The log as CSV text with the columns ``step,episode,return,length,wall_s``."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(METRIC_COLUMNS)
        for i, (s, r, n, w) in enumerate(
            zip(self.steps, self.returns, self.lengths, self.wall_s, strict=True)
        ):
            writer.writerow([s, i + 1, f"{r:.6g}", n, f"{w:.3f}"])
        return buffer.getvalue()


def read_metrics(run_dir: str | os.PathLike) -> dict[str, list[float]]:
    """Read ``DIR/metrics.csv`` into columns of numbers."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no metrics.csv in {run_dir}: is it a run directory?")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {column: [float(row[column]) for row in rows] for column in METRIC_COLUMNS}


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
    return json.loads(path.read_text())


def save_run(run_dir: str | os.PathLike, config: dict[str, Any], log: EpisodeLog,
             checkpoint: dict[str, Any], title: str) -> Path:
    """Write config.json, metrics.csv, model.pt and curve.png into ``run_dir``."""
    from rlcourse.checkpoints import save_checkpoint
    from rlcourse.plotting import save_learning_curve

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json(run_dir / "config.json", config)
    atomic_write_bytes(run_dir / "metrics.csv", log.to_csv().encode())
    save_checkpoint(run_dir / "model.pt", checkpoint)
    save_learning_curve(log.steps, log.returns, run_dir / "curve.png", title=title)
    return run_dir
