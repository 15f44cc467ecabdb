"""rlcourse.statistics: the interquartile mean, the stratified bootstrap and their errors."""

import numpy as np
import pytest

from rlcourse.statistics import (
    as_scores,
    bootstrap_ci,
    first_crossing,
    iqm,
    resampled,
    score_summary,
)


def scipy_trim_mean(x):
    """SciPy's trim_mean(x, 0.25, axis=None), written out (SciPy is not a dependency)."""
    flat = np.sort(np.ravel(x))
    cut = int(0.25 * len(flat))
    return flat[cut:len(flat) - cut].mean()


@pytest.mark.parametrize("shape", [(1, 1), (1, 4), (3, 5), (5, 100), (2, 3), (4, 1), (7, 9)])
def test_iqm_is_the_25_percent_trimmed_mean_of_all_scores(shape):
    x = np.random.default_rng(sum(shape)).normal(size=shape)
    assert iqm(x) == pytest.approx(scipy_trim_mean(x))


def test_iqm_by_hand():
    assert iqm([[1, 2, 3, 4, 100, 1000, 5, 6]]) == pytest.approx(np.mean([3, 4, 5, 6]))
    assert iqm([[7.0]]) == 7.0
    assert iqm([1.0, 2.0, 3.0]) == 2.0  # a 1-D sequence is one run; N = 3 drops nothing
    # Pooled, not the IQM of the per-run means:
    x = np.array([[500.0] * 4, [10.0, 11.0, 12.0, 13.0], [20.0, 30.0, 25.0, 500.0]])
    assert iqm(x) == pytest.approx(scipy_trim_mean(x))
    assert iqm(x) != pytest.approx(iqm(x.mean(axis=1)))


def test_iqm_resists_outliers_more_than_the_mean():
    x = np.full((5, 100), 500.0)
    x[0, :3] = -1000.0
    assert iqm(x) == 500.0 and x.mean() < 500.0


def test_stratified_resamples_keep_each_run_s_own_scores():
    x = np.array([[1.0, 2.0, 3.0], [10.0, 20.0, 30.0]])
    copies = resampled(x, 500, seed=0)
    assert copies.shape == (500, 2, 3)
    assert set(np.unique(copies[:, 0])) <= {1.0, 2.0, 3.0}
    assert set(np.unique(copies[:, 1])) <= {10.0, 20.0, 30.0}
    rng = np.random.default_rng(0)
    index = rng.integers(0, 3, size=(500, 2, 3))
    assert np.array_equal(copies[:, 1], x[1][index[:, 1]])  # the documented draw
    whole = resampled(x, 200, seed=0, resample="runs")
    assert all(row.tolist() in x.tolist() for copy in whole for row in copy)


def test_bootstrap_ci_is_reproducible_and_contains_the_estimate():
    x = np.random.default_rng(1).normal(200, 50, size=(5, 100))
    low, high = bootstrap_ci(x, "mean", 1000, 0.95, seed=3)
    assert (low, high) == bootstrap_ci(x, "mean", 1000, 0.95, seed=3)
    assert low < x.mean() < high
    # about 1.96 standard errors each side (the runs' scores here are i.i.d.)
    se = x.std() / np.sqrt(x.size)
    assert high - low == pytest.approx(2 * 1.96 * se, rel=0.15)
    narrow = bootstrap_ci(x, "iqm", 1000, 0.5, seed=3)
    assert low < narrow[0] < narrow[1] < high or narrow[1] - narrow[0] < high - low


def test_bootstrap_of_constant_scores_has_zero_width():
    assert bootstrap_ci(np.full((5, 100), 500.0), "iqm") == (500.0, 500.0)


def test_one_episode_per_run_has_zero_width_but_resampling_runs_does_not():
    x = np.array([[1.0], [5.0], [9.0]])
    assert bootstrap_ci(x, "mean", 200) == (5.0, 5.0)
    low, high = bootstrap_ci(x, "mean", 200, resample="runs")
    assert low < 5.0 < high


def test_score_summary_matches_bootstrap_ci():
    x = np.random.default_rng(2).normal(size=(3, 7))
    summary = score_summary(x, 300, 0.9, seed=5)
    assert summary["mean"] == pytest.approx([x.mean(), *bootstrap_ci(x, "mean", 300, 0.9, 5)])
    assert summary["iqm"] == pytest.approx([iqm(x), *bootstrap_ci(x, "iqm", 300, 0.9, 5)])


@pytest.mark.parametrize("call, message", [
    (lambda: iqm([]), "at least one run and one episode"),
    (lambda: iqm([[1.0, np.nan]]), "finite"),
    (lambda: iqm(np.zeros((2, 2, 2))), "shape (runs, episodes)"),
    (lambda: iqm([[1.0, 2.0], [3.0]]), "same number of episodes"),
    (lambda: bootstrap_ci([[1.0]], "median"), "statistic must be one of mean, iqm"),
    (lambda: bootstrap_ci([[1.0]], n_resamples=0), "n_resamples must be a positive integer"),
    (lambda: bootstrap_ci([[1.0]], n_resamples=2.5), "n_resamples must be a positive integer"),
    (lambda: bootstrap_ci([[1.0]], confidence=95), "strictly between 0 and 1"),
    (lambda: bootstrap_ci([[1.0]], resample="seeds"), "resample must be one of episodes, runs"),
    (lambda: first_crossing([1, 2], [3.0], 1.0), "same length"),
])
def test_bad_inputs_get_clear_errors(call, message):
    with pytest.raises(ValueError, match=None) as error:
        call()
    assert message in str(error.value)


def test_as_scores_makes_one_run_of_a_sequence():
    assert as_scores([1, 2, 3]).shape == (1, 3)


def test_first_crossing_counts_only_full_windows():
    steps, returns = [10, 20, 30, 40], [500.0, 100.0, 500.0, 500.0]
    assert first_crossing(steps, returns, 475.0) == 10
    assert first_crossing(steps, returns, 475.0, window=2) == 40
    assert first_crossing(steps, returns, 501.0) is None
    assert first_crossing([], [], 1.0) is None
