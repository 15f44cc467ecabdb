"""Summaries of test scores over several training runs: the interquartile mean and percentile
bootstrap confidence intervals (lesson 09).

The scores of ``n`` training runs (seeds), each tested on ``m`` episodes, form an array
``x[i, j]`` of shape ``(n, m)``: run ``i``, test episode ``j``.

**Interquartile mean** (Agarwal et al. 2021, "Deep Reinforcement Learning at the Edge of the
Statistical Precipice"). Sort all ``N = n m`` scores, ``x_(1) <= ... <= x_(N)``, drop the
``k = floor(N / 4)`` lowest and the ``k`` highest, and average the rest:

    IQM(x) = 1 / (N - 2k) * sum_{r = k+1}^{N-k} x_(r)

It pools every score of every run (not the runs' means), and equals SciPy's
``trim_mean(x, 0.25, axis=None)``. It is less sensitive than the mean to a few outlying
episodes and less wasteful than the median.

**Stratified percentile bootstrap.** One resample keeps the runs and redraws the episodes of
each run from that run's own scores, with replacement: ``x*[i, j] = x[i, u_ij]`` with
``u_ij`` uniform on ``{0, ..., m-1}``. Every run (a stratum) keeps its ``m`` episodes, so the
resamples vary only as the test episodes would. With ``B`` resamples and statistic ``T``
(mean or IQM) the ``c`` confidence interval is the percentile interval

    [ q_{(1 - c) / 2}(T(x*_1), ..., T(x*_B)),  q_{(1 + c) / 2}(T(x*_1), ..., T(x*_B)) ]

with ``q_p`` the ``p``-quantile (NumPy's ``percentile``, linear interpolation). The draw is
fixed so that the same seed gives the same interval anywhere: one array
``u = default_rng(seed).integers(0, m, size=(B, n, m))``.

This interval treats the ``n`` trained agents as given: it says how far the score could move
with other test episodes, not with other training seeds. ``resample="runs"`` resamples the
runs instead (each resample draws ``n`` runs with replacement, keeping all of a run's
episodes; the draw is ``integers(0, n, size=(B, n))``), which is the variability Agarwal et
al. bootstrap over; with 5 runs it is a rough interval, but it is the one that speaks of
training again.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

Statistic = Callable[[np.ndarray], np.ndarray]
"""Maps scores of shape ``(..., n, m)`` to one number per leading index, shape ``(...)``."""

RESAMPLE_MODES = ("episodes", "runs")


def as_scores(scores: Any) -> np.ndarray:
    """``scores`` as a finite float array of shape ``(runs, episodes)``, both at least 1.

    A 1-D sequence is one run. Raises ``ValueError`` saying what is wrong otherwise.
    """
    try:
        array = np.asarray(scores, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("scores must be numbers in a (runs, episodes) array; every run needs "
                         "the same number of episodes") from None
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2:
        raise ValueError(f"scores must have shape (runs, episodes), got shape {array.shape}")
    if array.shape[0] < 1 or array.shape[1] < 1:
        raise ValueError(f"scores need at least one run and one episode, got shape "
                         f"{array.shape}")
    if not np.isfinite(array).all():
        raise ValueError("scores must be finite (no NaN or inf)")
    return array


def iqm(scores: Any) -> float:
    """The interquartile mean of all scores pooled: sort, drop ``floor(N / 4)`` at each end,
    average the rest (see the module docstring)."""
    return float(_iqm_batched(as_scores(scores)[None])[0])


def _iqm_batched(scores: np.ndarray) -> np.ndarray:
    """IQM of each ``scores[b]`` (shape ``(B, n, m)``), pooled over runs and episodes."""
    flat = np.sort(scores.reshape(len(scores), -1), axis=1)
    total = flat.shape[1]
    cut = total // 4
    return flat[:, cut:total - cut].mean(axis=1)


def _mean_batched(scores: np.ndarray) -> np.ndarray:
    return scores.reshape(len(scores), -1).mean(axis=1)


STATISTICS: dict[str, Statistic] = {"mean": _mean_batched, "iqm": _iqm_batched}


def bootstrap_ci(scores: Any, statistic: str = "mean", n_resamples: int = 2_000,
                 confidence: float = 0.95, seed: int = 0,
                 resample: str = "episodes") -> tuple[float, float]:
    """The percentile bootstrap interval of ``statistic`` (``"mean"`` or ``"iqm"``).

    Args:
        scores: test scores, shape ``(runs, episodes)``.
        statistic: ``"mean"`` or ``"iqm"``, over all scores pooled.
        n_resamples: ``B``, at least 1.
        confidence: ``c`` in (0, 1).
        seed: seeds ``numpy.random.default_rng``; the same seed gives the same interval.
        resample: ``"episodes"`` (stratified: each run's episodes redrawn from its own, the
            default) or ``"runs"`` (whole runs redrawn).

    Returns:
        ``(low, high)``.
    """
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {', '.join(STATISTICS)}, got {statistic!r}")
    copies = resampled(scores, n_resamples, seed, resample)
    return _percentile_interval(STATISTICS[statistic](copies), confidence)


def _percentile_interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    if not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence!r}")
    low, high = np.percentile(values, [100 * (1 - confidence) / 2, 100 * (1 + confidence) / 2])
    return float(low), float(high)


def resampled(scores: Any, n_resamples: int, seed: int,
              resample: str = "episodes") -> np.ndarray:
    """``n_resamples`` bootstrap copies of ``scores`` (shape ``(n, m)``), shape ``(B, n, m)``,
    drawn as the module docstring fixes."""
    scores = as_scores(scores)
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)) \
            or n_resamples < 1:
        raise ValueError(f"n_resamples must be a positive integer, got {n_resamples!r}")
    if resample not in RESAMPLE_MODES:
        raise ValueError(f"resample must be one of {', '.join(RESAMPLE_MODES)}, got "
                         f"{resample!r}")
    rng = np.random.default_rng(seed)
    runs, episodes = scores.shape
    if resample == "runs":
        return scores[rng.integers(0, runs, size=(int(n_resamples), runs))]
    index = rng.integers(0, episodes, size=(int(n_resamples), runs, episodes))
    return scores[np.arange(runs)[None, :, None], index]


def score_summary(scores: Any, n_resamples: int = 2_000, confidence: float = 0.95,
                  seed: int = 0, resample: str = "episodes") -> dict[str, list[float]]:
    """``{"mean": [mean, low, high], "iqm": [iqm, low, high]}``: each point estimate with its
    bootstrap interval (``bootstrap_ci``). Both intervals come from the same resamples."""
    array = as_scores(scores)
    copies = resampled(array, n_resamples, seed, resample)
    return {name: [float(statistic(array[None])[0]),
                   *_percentile_interval(statistic(copies), confidence)]
            for name, statistic in STATISTICS.items()}


def first_crossing(x: Sequence[float], y: Sequence[float], threshold: float,
                   window: int = 1) -> float | None:
    """The first ``x`` at which the mean of the last ``window`` values of ``y`` reaches
    ``threshold`` (None if it never does); e.g. steps or seconds until a training curve's
    rolling mean scores 475."""
    from rlcourse.plotting import rolling_mean

    if len(x) != len(y):
        raise ValueError(f"x and y must have the same length, got {len(x)} and {len(y)}")
    if not len(y):
        return None
    smooth = rolling_mean(y, window)
    full = np.arange(len(smooth)) >= window - 1  # only complete windows count
    hits = np.flatnonzero((smooth >= threshold) & full)
    return float(x[hits[0]]) if len(hits) else None
