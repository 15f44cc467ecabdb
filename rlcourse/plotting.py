"""Learning-curve plots: rolling means, and mean +- std over seeds."""

from __future__ import annotations

import os
from collections.abc import Sequence

import matplotlib.pyplot as plt  # matplotlib itself falls back to Agg on a headless machine
import numpy as np


def rolling_mean(values: Sequence[float] | np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at each index (fewer at the start), shape ``(len,)``."""
    if window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    values = np.asarray(values, dtype=float)
    if values.ndim != 1:
        raise ValueError(f"values must be 1-D, got shape {values.shape}")
    cumsum = np.concatenate([[0.0], np.cumsum(values)])
    index = np.arange(1, len(values) + 1)
    start = np.maximum(index - window, 0)
    return (cumsum[index] - cumsum[start]) / (index - start)


def mean_and_std_on_grid(curves: Sequence[tuple[Sequence[float] | np.ndarray,
                                                Sequence[float] | np.ndarray]],
                         grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate several ``(x, y)`` curves (one per seed) onto ``grid``; mean and std there."""
    if not curves:
        raise ValueError("need at least one curve")
    ys = np.stack([np.interp(grid, np.asarray(x, float), np.asarray(y, float))
                   for x, y in curves])
    return ys.mean(axis=0), ys.std(axis=0)


def plot_learning_curve(ax: plt.Axes, steps: Sequence[float], returns: Sequence[float],
                        window: int = 100, label: str | None = None,
                        raw: bool = True) -> None:
    """Episode returns against environment steps: faint raw returns, bold rolling mean."""
    if raw:
        ax.plot(steps, returns, alpha=0.2, linewidth=0.8)
        color = ax.lines[-1].get_color()
    else:
        color = None
    ax.plot(steps, rolling_mean(returns, window), color=color, linewidth=2,
            label=label or f"mean of last {window} episodes")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.grid(alpha=0.3)


def plot_mean_std(ax: plt.Axes, curves: Sequence[tuple[Sequence[float], Sequence[float]]],
                  label: str, points: int = 200, window: int = 1) -> None:
    """Mean +- one std over seeds of ``(steps, returns)`` curves, after an optional rolling mean."""
    smoothed = [(x, rolling_mean(y, window)) for x, y in curves]
    end = min(max(x) for x, _ in smoothed)
    start = max(min(x) for x, _ in smoothed)
    grid = np.linspace(start, end, points)
    mean, std = mean_and_std_on_grid(smoothed, grid)
    ax.plot(grid, mean, label=f"{label} ({len(curves)} seeds)")
    ax.fill_between(grid, mean - std, mean + std, alpha=0.2, color=ax.lines[-1].get_color())
    ax.grid(alpha=0.3)


def save_learning_curve(steps: Sequence[float], returns: Sequence[float], path: str | os.PathLike,
                        title: str, window: int = 100) -> None:
    """Write a learning-curve PNG for one run."""
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    if len(returns):
        plot_learning_curve(ax, steps, returns, window=window)
        ax.legend(loc="lower right")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_updates(updates_csv: str | os.PathLike, metrics: Sequence[str] | None = None,
                 window: int = 20) -> plt.Figure:
    """One panel per metric of a run's ``updates.csv`` (or its ``updates.csv.gz``,
    ``rlcourse.runs.compress_log``) against environment steps (rolling mean over ``window``
    rows); ``metrics`` picks columns (default: all but ``update`` and ``step``).
    """
    import csv

    from rlcourse.runs import open_log

    with open_log(updates_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{updates_csv} has no rows: the run made no updates")
    available = [c for c in rows[0] if c not in ("update", "step")]
    chosen = list(metrics) if metrics is not None else available
    unknown = [m for m in chosen if m not in available]
    if unknown:
        raise ValueError(f"{updates_csv} has no column {unknown[0]!r}; it has: "
                         f"{', '.join(available)}")
    steps = np.array([float(row["step"]) for row in rows])
    fig, axes = plt.subplots(1, len(chosen), figsize=(3.2 * len(chosen), 2.8), dpi=100,
                             squeeze=False)
    for ax, name in zip(axes[0], chosen, strict=True):
        values = np.array([float(row[name]) if row[name] != "" else np.nan for row in rows])
        keep = ~np.isnan(values)
        if keep.any():
            ax.plot(steps[keep], rolling_mean(values[keep], window), linewidth=1.5)
        ax.set_title(name)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
