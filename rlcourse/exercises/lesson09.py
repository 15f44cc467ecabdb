"""Exercises of lesson 09 (every algorithm side by side).

The statistics the comparison rests on: the interquartile mean of the test scores of several
runs, the percentile bootstrap with the episodes resampled within runs that puts a confidence
interval on the mean and on the IQM, and the whole run-level statistic of Agarwal et al.
(2021): each run's mean test score, the IQM over the runs of all tasks, and its interval with
the runs resampled within each task. Then questions whose answers are read off the lesson's
own measurements (the stored sweep, ``notebooks/agents/comparison-CartPole-v1``). The
references are the package's ``rlcourse.statistics.iqm``, ``score_summary`` and
``run_summary``.

A wrong result is compared with what each usual mistake gives on the same inputs (the same
seed, so the same random numbers), and the mistake that reproduces the student's numbers is
the diagnosis.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rlcourse.exercises.questions import multiple_choice, numeric_answer
from rlcourse.exercises.spec import Case, Exercise, WrongOutput, compare_scalars
from rlcourse.statistics import iqm, resampled, run_summary, score_summary

LESSON = "09_comparison"
SWEEP_DIR = Path(__file__).resolve().parents[2] / "notebooks" / "agents" / "comparison-CartPole-v1"
"""The stored CartPole sweep the lesson shows and the numeric questions are computed from."""


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        if isinstance(value, np.ndarray) and value.size == 1:
            return float(value)
        raise WrongOutput(f"{what} should be a number (a float), got {type(value).__name__}")
    return float(value)


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


# --- interquartile_mean(scores) -> float ---------------------------------------------------


def _call_iqm(fn: Callable[..., Any], inputs: dict) -> float:
    scores = np.array(inputs["scores"], dtype=float)
    value = _number(fn(scores.copy()), "interquartile_mean(scores)")
    if not math.isfinite(value):
        raise WrongOutput(f"interquartile_mean(scores) should be finite, got {value}")
    return value


def _trim(values: np.ndarray, low: int, high: int) -> float:
    ordered = np.sort(values.reshape(-1))[low:values.size - high]
    return float(ordered.mean()) if len(ordered) else math.nan


def _iqm_slips() -> list[tuple[Callable[[np.ndarray], float], str]]:
    """``(wrong_iqm(scores), explanation)``; earlier ones are named first where two agree."""
    def total(x: np.ndarray) -> int:
        return x.size

    return [
        (lambda x: iqm(x.mean(axis=1)),
         "you took the IQM of the runs' means: pool all runs x episodes scores and trim those"),
        (lambda x: float(np.mean([iqm(row) for row in x])),
         "you averaged each run's own IQM: the IQM pools all runs x episodes scores, then trims "
         "a quarter of them"),
        (lambda x: float(x.mean()), "that is the plain mean of all scores: nothing was trimmed"),
        (lambda x: float(np.median(x)), "that is the median, not the mean of the middle half"),
        (lambda x: _trim(x, math.ceil(total(x) / 4), math.ceil(total(x) / 4)),
         "you dropped ceil(N / 4) scores at each end: drop floor(N / 4) = N // 4"),
        (lambda x: _trim(x, round(total(x) / 4), round(total(x) / 4)),
         "you dropped round(N / 4) scores at each end: drop floor(N / 4) = N // 4"),
        (lambda x: _trim(x, total(x) // 4, 0),
         "you trimmed only the lowest quarter: drop N // 4 at the bottom and N // 4 at the top"),
        (lambda x: _trim(x, 0, total(x) // 4),
         "you trimmed only the highest quarter: drop N // 4 at the bottom and N // 4 at the top"),
        (lambda x: _trim(x, total(x) // 2, total(x) // 2) if total(x) > 2 * (total(x) // 2)
         else math.nan,
         "you dropped half the scores at each end"),
        (lambda x: float(x[(x >= np.percentile(x, 25)) & (x <= np.percentile(x, 75))].mean()),
         "you averaged the scores between the 25th and 75th percentiles (np.percentile): with "
         "ties or interpolated quartiles that keeps a different number of scores; sort and drop "
         "exactly N // 4 at each end"),
        (lambda x: float(x.reshape(-1)[x.size // 4:x.size - x.size // 4].mean()),
         "you dropped N // 4 scores at each end without sorting them first"),
    ]


def _compare_iqm(case: Case, expected: float, got: float) -> str | None:
    message = compare_scalars("the IQM", expected, got)
    if message is None:
        return None
    scores = np.array(case.inputs["scores"], dtype=float)
    for slip, explanation in _iqm_slips():
        wrong = slip(scores)
        if math.isfinite(wrong) and not _close(wrong, expected) and _close(wrong, got):
            return f"{message} ({explanation})"
    return (f"{message}: flatten all runs x episodes scores, sort them, drop the "
            f"N // 4 = {scores.size // 4} lowest and the {scores.size // 4} highest, average "
            "the rest")


def _iqm_cases() -> list[Case]:
    return [
        Case("4 runs x 5 episodes (N = 20: drop 5 at each end)",
             {"scores": [[10.0, 200.0, 30.0, 500.0, 45.0], [500.0, 480.0, 12.0, 300.0, 9.0],
                         [120.0, 61.0, 500.0, 77.0, 250.0], [33.0, 18.0, 260.0, 140.0, 7.0]]},
             group="N divisible by 4"),
        Case("3 runs x 5 episodes (N = 15: drop 3 at each end)",
             {"scores": [[10.0, 200.0, 30.0, 500.0, 45.0], [500.0, 480.0, 12.0, 300.0, 9.0],
                         [120.0, 61.0, 500.0, 77.0, 250.0]]}, group="N not divisible by 4"),
        Case("2 runs x 3 episodes (N = 6: drop 1 at each end)",
             {"scores": [[1.0, 2.0, 9.0], [4.0, 100.0, 3.0]]}, group="N not divisible by 4"),
        Case("runs of very different levels (per-run means mislead)",
             {"scores": [[500.0, 500.0, 500.0, 500.0], [20.0, 30.0, 25.0, 500.0],
                         [10.0, 11.0, 12.0, 13.0]]}, group="runs of different levels"),
        Case("one run of one episode", {"scores": [[42.0]]}, "N = 1: nothing is dropped",
             "N < 4"),
        Case("one run of 7 episodes, negative returns",
             {"scores": [[-120.0, 35.5, -3.0, 260.0, 180.0, -45.0, 8.0]]},
             group="one run, negative returns"),
        Case("4 runs x 1 episode", {"scores": [[5.0], [1.0], [3.0], [100.0]]},
             group="one episode per run"),
        Case("ties at the quartiles", {"scores": [[500.0, 500.0, 500.0], [500.0, 9.0, 500.0],
                                                  [500.0, 500.0, 500.0]]}, group="ties"),
    ]


def _iqm_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(4):
        runs, episodes = int(rng.integers(1, 6)), int(rng.integers(1, 12))
        scores = np.round(rng.normal(200, 150, size=(runs, episodes)), 2)
        cases.append(Case(f"random scores {k + 1}", {"scores": scores.tolist()},
                          group="random cases"))
    return cases


# --- bootstrap_intervals(scores, n_resamples, confidence, seed) -> dict --------------------


STATISTIC_NAMES = ("mean", "iqm")


def _call_bootstrap(fn: Callable[..., Any], inputs: dict) -> dict[str, list[float]]:
    scores = np.array(inputs["scores"], dtype=float)
    got = fn(scores.copy(), inputs["n_resamples"], inputs["confidence"], inputs["seed"])
    if not isinstance(got, dict):
        raise WrongOutput(f"bootstrap_intervals should return a dict with the keys 'mean' and "
                          f"'iqm', got {type(got).__name__}")
    missing = [key for key in STATISTIC_NAMES if key not in got]
    if missing:
        raise WrongOutput(f"the dict should have the keys 'mean' and 'iqm'; yours lacks "
                          f"{missing[0]!r}")
    plain = {}
    for key in STATISTIC_NAMES:
        value = got[key]
        try:
            triple = [float(v) for v in value]
        except (TypeError, ValueError):
            raise WrongOutput(f"result[{key!r}] should be [estimate, low, high], got "
                              f"{type(value).__name__}") from None
        if len(triple) != 3:
            raise WrongOutput(f"result[{key!r}] should be [estimate, low, high] (3 numbers), "
                              f"got {len(triple)}")
        plain[key] = triple
    return plain


def _reference_bootstrap(scores: Any, n_resamples: int, confidence: float,
                         seed: int) -> dict[str, list[float]]:
    """The package's ``score_summary`` with the exercise's signature."""
    return score_summary(scores, n_resamples, confidence, seed)


def _percentiles(values: np.ndarray, c: float) -> list[float]:
    return [float(v) for v in np.percentile(values, [100 * (1 - c) / 2, 100 * (1 + c) / 2])]


def _mean_of(x: np.ndarray) -> np.ndarray:
    return x.reshape(len(x), -1).mean(axis=1)


def _iqm_of(x: np.ndarray) -> np.ndarray:
    return np.array([iqm(copy) for copy in x])


def _one_sided(values: np.ndarray, c: float) -> list[float]:
    """The slip of cutting (1 - c) from each tail."""
    return [float(v) for v in np.percentile(values, [100 * (1 - c), 100 * c])]


def _fractions(values: np.ndarray, c: float) -> list[float]:
    """The slip of passing np.percentile fractions instead of percents."""
    return [float(v) for v in np.percentile(values, [(1 - c) / 2, (1 + c) / 2])]


_ONE_SIDED_SLIP = ("your interval cuts (1 - c) from each tail, so it covers only 2c - 1: each "
                   "tail holds (1 - c) / 2, the percentiles 100 (1 - c) / 2 and 100 (1 + c) / 2")
_FRACTIONS_SLIP = ("np.percentile takes percents from 0 to 100: you passed the fractions "
                   "(1 - c) / 2 and (1 + c) / 2 (np.quantile takes fractions)")


def _summary_from(copies: np.ndarray, scores: np.ndarray, interval: Callable[..., list[float]],
                  c: float, estimate: str = "scores") -> dict[str, list[float]]:
    result = {}
    for name, statistic in (("mean", _mean_of), ("iqm", _iqm_of)):
        values = statistic(copies)
        point = (float(statistic(scores[None])[0]) if estimate == "scores"
                 else float(values.mean()))
        result[name] = [point, *interval(values, c)]
    return result


def _bootstrap_slips(scores: np.ndarray, b: int, c: float, seed: int
                     ) -> list[tuple[dict[str, list[float]], str]]:
    """What each usual mistake returns on this case, with its explanation."""
    n, m = scores.shape
    within_runs, whole_runs = resampled(scores, b, seed), resampled(scores, b, seed, "runs")
    pooled = resampled(scores.reshape(1, -1), b, seed).reshape(b, n, m)  # one stratum for all
    index = np.random.default_rng(seed).integers(0, m, size=(b, m, n))
    transposed = scores[np.arange(n)[None, None, :], index].transpose(0, 2, 1)

    def normal(values: np.ndarray, c: float) -> list[float]:
        z = {0.5: 0.674489750196, 0.8: 1.281551565545, 0.9: 1.644853626951,
             0.95: 1.959963984540, 0.99: 2.575829303549}.get(round(c, 6), math.nan)
        return [float(values.mean() - z * values.std()), float(values.mean() + z * values.std())]

    return [
        (_summary_from(pooled, scores, _percentiles, c),
         "you resampled the episodes across runs (from all runs x episodes scores pooled): "
         "here the episodes are resampled within runs, each run's redrawn from that run's own "
         "scores, index = rng.integers(0, episodes, size=(n_resamples, runs, episodes))"),
        (_summary_from(whole_runs, scores, _percentiles, c),
         "you resampled whole runs: this exercise keeps every run and redraws the episodes "
         "within each run"),
        (_summary_from(within_runs, scores, _one_sided, c), _ONE_SIDED_SLIP),
        (_summary_from(within_runs, scores, _fractions, c), _FRACTIONS_SLIP),
        (_summary_from(within_runs, scores, normal, c),
         "that is a normal-approximation interval (mean +- z std of the bootstrap values); "
         "the percentile interval takes the percentiles of the bootstrap values themselves"),
        (_summary_from(within_runs, scores, _percentiles, c, estimate="bootstrap"),
         "your estimate is the average of the bootstrap values: the estimate is the statistic "
         "of the scores themselves (the resamples give only the interval)"),
        (_summary_from(transposed, scores, _percentiles, c),
         "the index array has the shape (n_resamples, episodes, runs): draw it as "
         "(n_resamples, runs, episodes)"),
    ]


def _same_summary(a: dict[str, list[float]], b: dict[str, list[float]]) -> bool:
    return all(math.isclose(x, y, rel_tol=1e-6, abs_tol=1e-6)
               for key in STATISTIC_NAMES for x, y in zip(a[key], b[key], strict=True))


def _compare_bootstrap(case: Case, expected: dict, got: dict) -> str | None:
    names = ("the estimate", "the lower bound", "the upper bound")
    message = None
    for key in STATISTIC_NAMES:
        for name, want, have in zip(names, expected[key], got[key], strict=True):
            message = compare_scalars(f"{name} of the {key}", want, have, atol=1e-6, rtol=1e-6)
            if message is not None:
                break
        if message is not None:
            break
    if message is None:
        return None
    scores = np.array(case.inputs["scores"], dtype=float)
    if not _close(got["iqm"][0], expected["iqm"][0]) and _close(got["mean"][0],
                                                              expected["mean"][0]):
        return (f"{message}: the IQM of the scores themselves is already wrong; make "
                "interquartile_mean pass its check first, and use it here")
    for wrong, explanation in _bootstrap_slips(scores, case.inputs["n_resamples"],
                                               case.inputs["confidence"], case.inputs["seed"]):
        if not _same_summary(wrong, expected) and _same_summary(wrong, got):
            return f"{message} ({explanation})"
    return (f"{message}: rng = np.random.default_rng(seed); one index array "
            "rng.integers(0, episodes, size=(n_resamples, runs, episodes)); each resample "
            "takes scores[i, index[b, i, j]]; the interval is np.percentile of the resamples' "
            "statistic at 100 (1 - c) / 2 and 100 (1 + c) / 2")


def _bootstrap_case(name: str, scores: list[list[float]], n_resamples: int = 200,
                    confidence: float = 0.95, seed: int = 0, hint: str = "",
                    group: str = "") -> Case:
    return Case(name, {"scores": scores, "n_resamples": n_resamples, "confidence": confidence,
                       "seed": seed}, hint, group)


def _bootstrap_cases() -> list[Case]:
    return [
        _bootstrap_case("3 runs x 5 episodes, 95%",
                        [[10.0, 200.0, 30.0, 500.0, 45.0], [500.0, 480.0, 12.0, 300.0, 9.0],
                         [120.0, 61.0, 500.0, 77.0, 250.0]], group="several runs"),
        _bootstrap_case("runs of very different levels, 90%, seed 7",
                        [[500.0, 500.0, 480.0, 500.0], [20.0, 30.0, 25.0, 500.0],
                         [10.0, 11.0, 12.0, 13.0]], n_resamples=300, confidence=0.9, seed=7,
                        group="several runs"),
        _bootstrap_case("one run of 8 episodes, 50%",
                        [[-120.0, 35.5, -3.0, 260.0, 180.0, -45.0, 8.0, 99.0]], confidence=0.5,
                        seed=3, group="one run"),
        _bootstrap_case("one episode per run: every resample is the data", [[5.0], [1.0],
                                                                             [3.0], [100.0]],
                        hint="with one episode per run, resampling the episodes within runs "
                             "can only redraw that episode: the interval has width 0",
                        group="one episode per run"),
        _bootstrap_case("every score 500: an interval of width 0",
                        [[500.0, 500.0, 500.0], [500.0, 500.0, 500.0]], n_resamples=50,
                        group="constant scores"),
        _bootstrap_case("2 runs x 6 episodes, 1 resample", [[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                                                           [60.0, 50.0, 40.0, 30.0, 20.0, 10.0]],
                        n_resamples=1, seed=11, group="one resample"),
    ]


def _bootstrap_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(3):
        runs, episodes = int(rng.integers(1, 5)), int(rng.integers(2, 10))
        scores = np.round(rng.normal(250, 120, size=(runs, episodes))
                          + rng.normal(0, 100, size=(runs, 1)), 2)
        cases.append(_bootstrap_case(f"random scores {k + 1}", scores.tolist(),
                                     n_resamples=int(rng.integers(20, 300)),
                                     confidence=float(rng.choice([0.8, 0.9, 0.95])),
                                     seed=int(rng.integers(0, 2**31)), group="random cases"))
    return cases


# --- run_level_intervals(tasks, n_resamples, confidence, seed) -> dict ---------------------


def _call_run_level(fn: Callable[..., Any], inputs: dict) -> dict[str, list[float]]:
    tasks = [np.array(task, dtype=float) for task in inputs["tasks"]]
    got = fn([task.copy() for task in tasks], inputs["n_resamples"], inputs["confidence"],
             inputs["seed"])
    if not isinstance(got, dict):
        raise WrongOutput(f"run_level_intervals should return a dict with the keys 'iqm' and "
                          f"'mean', got {type(got).__name__}")
    plain = {}
    for key in STATISTIC_NAMES:
        if key not in got:
            raise WrongOutput(f"the dict should have the keys 'iqm' and 'mean'; yours lacks "
                              f"{key!r}")
        try:
            triple = [float(v) for v in got[key]]
        except (TypeError, ValueError):
            raise WrongOutput(f"result[{key!r}] should be [estimate, low, high], got "
                              f"{type(got[key]).__name__}") from None
        if len(triple) != 3:
            raise WrongOutput(f"result[{key!r}] should be [estimate, low, high] (3 numbers), "
                              f"got {len(triple)}")
        plain[key] = triple
    return plain


def _reference_run_level(tasks: Any, n_resamples: int, confidence: float,
                         seed: int) -> dict[str, list[float]]:
    """The package's ``run_summary`` with the exercise's signature (a list of tasks)."""
    return run_summary(list(tasks), n_resamples, confidence, seed)


def _trim_rows(values: np.ndarray) -> np.ndarray:
    ordered = np.sort(values, axis=1)
    cut = ordered.shape[1] // 4
    return ordered[:, cut:ordered.shape[1] - cut].mean(axis=1)


def _run_level_from(copies: np.ndarray, pooled: np.ndarray, interval: Callable[..., list[float]],
                    c: float, estimate: str = "scores") -> dict[str, list[float]]:
    """The summary that the resampled run scores ``copies`` (shape ``(B, N)``) give."""
    result = {}
    for name, statistic in (("iqm", _trim_rows), ("mean", lambda x: x.mean(axis=1))):
        values = statistic(copies)
        point = float(statistic(pooled[None])[0]) if estimate == "scores" else float(
            values.mean())
        result[name] = [point, *interval(values, c)]
    return result


def _run_level_slips(tasks: list[np.ndarray], b: int, c: float, seed: int
                     ) -> list[tuple[dict[str, list[float]], str]]:
    """What each usual mistake returns on this case, with its explanation."""
    means = [task.mean(axis=1) for task in tasks]
    pooled = np.concatenate(means)

    def draw(shape_of: Callable[[int], tuple[int, ...]], transpose: bool = False) -> np.ndarray:
        rng = np.random.default_rng(seed)
        parts = []
        for task_means in means:
            index = rng.integers(0, len(task_means), size=shape_of(len(task_means)))
            parts.append(task_means[index.T if transpose else index])
        return np.concatenate(parts, axis=1)

    right = draw(lambda n: (b, n))
    across = pooled[np.random.default_rng(seed).integers(0, len(pooled), size=(b, len(pooled)))]
    rng = np.random.default_rng(seed)
    episodes = np.concatenate(
        [task[np.arange(len(task))[None, :, None],
              rng.integers(0, task.shape[1], size=(b, *task.shape))].mean(axis=2)
         for task in tasks], axis=1)

    slips = [
        (_run_level_from(across, pooled, _percentiles, c),
         "you resampled the runs across tasks (from all tasks' runs pooled): the bootstrap is "
         "stratified by task, each task's runs are redrawn from that task's own, "
         "rng.integers(0, n_t, size=(n_resamples, n_t)) for each task in turn"),
        (_run_level_from(episodes, pooled, _percentiles, c),
         "you resampled the episodes within each run: the run-level interval keeps each run's "
         "mean score whole and redraws the runs, which is what another training seed would "
         "change"),
        (_run_level_from(right, pooled, _one_sided, c), _ONE_SIDED_SLIP),
        (_run_level_from(right, pooled, _fractions, c), _FRACTIONS_SLIP),
        (_run_level_from(right, pooled, _percentiles, c, estimate="bootstrap"),
         "your estimate is the average of the bootstrap values: the estimate is the statistic "
         "of the run scores themselves (the resamples give only the interval)"),
    ]
    if all(len(m) > 1 for m in means):
        slips.append((_run_level_from(draw(lambda n: (n, b), transpose=True), pooled,
                                      _percentiles, c),
                      "each task's index array has the shape (n_t, n_resamples): draw it as "
                      "(n_resamples, n_t)"))
    return slips


def _run_level_estimate_slip(tasks: list[np.ndarray], got: float) -> str | None:
    """Why the IQM estimate itself is wrong, where a usual mistake gives it."""
    means = [task.mean(axis=1) for task in tasks]
    pooled = np.concatenate(means)
    right = float(_trim_rows(pooled[None])[0])
    candidates = [
        (float(_trim_rows(np.concatenate([t.reshape(-1) for t in tasks])[None])[0]),
         "you took the IQM of all test episodes pooled: the run-level IQM trims the runs' "
         "mean scores, one number per run"),
        (float(np.mean([_trim_rows(m[None])[0] for m in means])),
         "you averaged each task's own IQM: pool the run scores of all tasks, then trim a "
         "quarter at each end"),
        (float(_trim_rows(np.array([[float(np.median(t[i])) for t in tasks
                                     for i in range(len(t))]]))[0]),
         "you scored each run by the median of its episodes: a run's score is its mean test "
         "score"),
        (float(pooled.mean()), "that is the plain mean of the run scores: nothing was trimmed"),
    ]
    for value, explanation in candidates:
        if not _close(value, right) and _close(value, got):
            return explanation
    return None


def _compare_run_level(case: Case, expected: dict, got: dict) -> str | None:
    names = ("the estimate", "the lower bound", "the upper bound")
    message = None
    for key in STATISTIC_NAMES[::-1]:  # the IQM first: it is the statistic of the exercise
        for name, want, have in zip(names, expected[key], got[key], strict=True):
            message = compare_scalars(f"{name} of the {key}", want, have, atol=1e-6, rtol=1e-6)
            if message is not None:
                break
        if message is not None:
            break
    if message is None:
        return None
    tasks = [np.array(task, dtype=float) for task in case.inputs["tasks"]]
    if not _close(got["iqm"][0], expected["iqm"][0]):
        explanation = _run_level_estimate_slip(tasks, got["iqm"][0])
        if explanation is not None:
            return f"{message} ({explanation})"
        if _close(got["mean"][0], expected["mean"][0]):
            return (f"{message}: the IQM of the run scores themselves is already wrong; make "
                    "interquartile_mean pass its check first, and use it on the pooled run "
                    "scores")
    for wrong, explanation in _run_level_slips(tasks, case.inputs["n_resamples"],
                                               case.inputs["confidence"], case.inputs["seed"]):
        if not _same_summary(wrong, expected) and _same_summary(wrong, got):
            return f"{message} ({explanation})"
    return (f"{message}: each run's score is its mean over its episodes; "
            "rng = np.random.default_rng(seed); for each task in turn, "
            "rng.integers(0, n_t, size=(n_resamples, n_t)) picks its resampled runs; the "
            "resamples of all tasks side by side, shape (n_resamples, runs of all tasks); the "
            "interval is np.percentile of the resamples' statistic at 100 (1 - c) / 2 and "
            "100 (1 + c) / 2")


def _run_level_case(name: str, tasks: list[list[list[float]]], n_resamples: int = 200,
                    confidence: float = 0.95, seed: int = 0, hint: str = "",
                    group: str = "") -> Case:
    return Case(name, {"tasks": tasks, "n_resamples": n_resamples, "confidence": confidence,
                       "seed": seed}, hint, group)


def _run_level_cases() -> list[Case]:
    lander = [[210.0, 250.0, 190.0], [-20.0, 10.0, -5.0], [150.0, 160.0, 140.0],
              [230.0, 20.0, 240.0], [200.0, 215.0, 205.0]]
    return [
        _run_level_case("one task, 5 runs x 3 episodes", [lander], group="one task"),
        _run_level_case("three tasks of different levels, 4 runs each",
                        [[[500.0, 480.0], [120.0, 300.0], [500.0, 500.0], [60.0, 90.0]],
                         [[-50.0, 10.0], [200.0, 250.0], [180.0, 30.0], [-120.0, -80.0]],
                         [[20.0, 25.0], [22.0, 18.0], [30.0, 35.0], [5.0, 40.0]]],
                        group="several tasks"),
        _run_level_case("two tasks, 3 and 5 episodes per run, 90%, seed 7",
                        [[[1.0, 2.0, 3.0], [10.0, 20.0, 30.0], [4.0, 4.0, 4.0]],
                         [[100.0, 90.0, 80.0, 70.0, 60.0], [0.0, 5.0, 10.0, 15.0, 20.0],
                          [50.0, 50.0, 50.0, 50.0, 51.0]]],
                        n_resamples=300, confidence=0.9, seed=7,
                        group="tasks with different episode counts"),
        _run_level_case("one run per task: every resample is the data",
                        [[[5.0, 7.0]], [[100.0, 80.0]], [[1.0, 3.0]]],
                        hint="with one run per task, every resample draws that run again: the "
                             "interval has width 0", group="one run per task"),
        _run_level_case("identical runs: an interval of width 0",
                        [[[500.0, 500.0], [500.0, 500.0], [500.0, 500.0]]], n_resamples=50,
                        group="identical runs"),
        _run_level_case("two tasks, 1 resample, 50%", [lander, [row[::-1] for row in lander]],
                        n_resamples=1, confidence=0.5, seed=11, group="one resample"),
    ]


def _run_level_random(rng: np.random.Generator) -> list[Case]:
    cases = []
    for k in range(3):
        n_tasks, runs = int(rng.integers(1, 4)), int(rng.integers(2, 7))
        tasks = []
        for _ in range(n_tasks):
            episodes = int(rng.integers(1, 6))
            scores = (rng.normal(rng.uniform(-100, 300), 80, size=(runs, episodes))
                      + rng.normal(0, 60, size=(runs, 1)))
            tasks.append(np.round(scores, 2).tolist())
        cases.append(_run_level_case(f"random tasks {k + 1}", tasks,
                                     n_resamples=int(rng.integers(20, 300)),
                                     confidence=float(rng.choice([0.8, 0.9, 0.95])),
                                     seed=int(rng.integers(0, 2**31)), group="random cases"))
    return cases


# --- questions on the stored measurements ----------------------------------------------------


@functools.cache
def stored_sweep() -> dict[str, Any] | None:
    """The stored CartPole sweep's summary (None where it is not shipped)."""
    from rlcourse.reproduce.learning_curves import read_summary

    try:
        return read_summary(SWEEP_DIR)
    except FileNotFoundError:
        return None


def _scores_of(label: str) -> np.ndarray | None:
    summary = stored_sweep()
    if summary is None or label not in summary["algos"]:
        return None
    return np.array([run["test_returns"] for run in summary["algos"][label]["runs"]])


def stored_interval(label: str, statistic: str = "mean", resample: str = "episodes") -> float:
    """The lower end of the 95% bootstrap interval of ``statistic`` of ``label``'s test scores
    in the stored sweep, 2,000 resamples, seed 0 (what the lecture's table shows; NaN where
    not stored)."""
    from rlcourse.statistics import bootstrap_ci

    scores = _scores_of(label)
    if scores is None:
        return math.nan
    return bootstrap_ci(scores, statistic, 2_000, 0.95, 0, resample)[0]


def stored_median_seconds(label: str) -> float:
    """The median over seeds of the training seconds to the threshold, a seed that never got
    there counting as infinitely slow (``summary_table``'s column, as the lecture prints it;
    NaN where nothing is stored or most seeds never got there)."""
    from rlcourse.reproduce.learning_curves import summary_table

    summary = stored_sweep()
    if summary is None or label not in summary["algos"]:
        return math.nan
    row = next(row for row in summary_table(summary, n_resamples=1) if row["algo"] == label)
    return math.nan if row["seconds_to_threshold"] is None else row["seconds_to_threshold"]


def stored_mean(label: str) -> float:
    scores = _scores_of(label)
    return math.nan if scores is None else float(scores.mean())


QUESTIONS = [
    numeric_answer(
        "q_actor_critic_low", LESSON, stored_interval("actor-critic"), 0.05,
        "pool the actor-critic's 5 x 100 test returns of the stored sweep and run your "
        "bootstrap_intervals on them with 2,000 resamples, confidence 0.95 and seed 0; the "
        "answer is the lower end of the mean's interval",
        {stored_mean("actor-critic"): "that is the mean itself, not the lower end of its "
                                      "interval",
         stored_interval("actor-critic", resample="runs"):
             "that interval resampled whole runs; the exercise's bootstrap keeps the runs and "
             "redraws the episodes within each",
         stored_interval("actor-critic", "iqm"): "that is the lower end of the IQM's interval; "
                                                 "the question asks for the mean's"}),
    numeric_answer(
        "q_dqn_seconds", LESSON, stored_median_seconds("dqn"), 0.05,
        "read the DQN rows of the sweep: for each seed its seconds_to_threshold, then the "
        "median over the five seeds, a seed that never got there (None) counting as "
        "infinitely slow"),
    multiple_choice(
        "q_narrow_interval", LESSON, "b",
        {"a": "more resamples make the percentiles of the bootstrap distribution more precise, "
              "not the distribution narrower: its spread is set by the data",
         "c": "the interval of the mean over test episodes is narrow when the runs' test "
              "episodes agree; it says nothing about how a sixth seed would do",
         "d": "the percentile interval needs no normality; and the width comes from the "
              "scores, not from an assumption"}),
    multiple_choice(
        "q_which_when", LESSON, "c",
        {"a": "DQN reached 475 after few steps, but its median seconds to get there were the "
              "most of all: every step it makes a gradient step on a minibatch of 64 with "
              "[256, 256] networks",
         "b": "REINFORCE was quick on the clock, but it needed about five times as many "
              "environment steps as the others: it learns only from whole episodes",
         "d": "DDPG cannot act in CartPole-v1: its two actions are discrete, and DDPG's "
              "actor outputs a continuous action"}),
    multiple_choice(
        "q_kept_network", LESSON, "b",
        {"a": "the test seeds only draw the terrain and the first push from the same "
              "distribution as in training; and the runs' own greedy evaluations fell too, "
              "to between -110 and 65 over their last five",
         "c": "each episode's return is one worker's own sum of rewards; nothing is averaged "
              "over the workers or halved",
         "d": "the returns in metrics.csv are the environment's rewards only; the entropy "
              "bonus enters the loss, not the logged return"}),
]


EXERCISES = [
    Exercise("interquartile_mean", LESSON, iqm, _call_iqm, _compare_iqm, _iqm_cases,
             _iqm_random),
    # The bootstrap calls the student's interquartile_mean: the grader binds the reference one,
    # so a wrong IQM is charged on its own exercise, once.
    Exercise("bootstrap_intervals", LESSON, _reference_bootstrap, _call_bootstrap,
             _compare_bootstrap, _bootstrap_cases, _bootstrap_random,
             graded_with=("interquartile_mean",)),
    Exercise("run_level_intervals", LESSON, _reference_run_level, _call_run_level,
             _compare_run_level, _run_level_cases, _run_level_random,
             graded_with=("interquartile_mean",)),
    *QUESTIONS,
]
