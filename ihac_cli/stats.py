"""Aggregate statistics over runs as rliable defines them (Agarwal et al., "Deep Reinforcement
Learning at the Edge of the Statistical Precipice", NeurIPS 2021), for the verdicts of
``ihac report``: the interquartile mean (IQM) over all runs of all tasks, its stratified
bootstrap confidence interval, the probability of improvement with its interval, and
performance profiles (the share of runs above a threshold) with theirs.

Implemented with numpy alone after rliable 1.2's definitions (``metrics.aggregate_iqm``,
``metrics.probability_of_improvement``, ``library.get_interval_estimates`` and
``library.create_performance_profile``: percentile intervals, 50,000 bootstrap replicates for
the IQM and the probability of improvement, 2,000 for the profiles): rliable itself needs
``arch < 8``, and arch 7's import fails with the pandas 3 this project installs. Two things
rliable's score matrices cannot hold are allowed here: a method's tasks may have different
numbers of runs (each task's runs are resampled among themselves; every run weighs the same
in the IQM and the profiles, as in rliable where every task has the same number), and two
methods may have different numbers of runs on a task (the probability of improvement
resamples each independently, as rliable's ``StratifiedIndependentBootstrap``).

Reproducible: every estimate draws from a generator of its own, seeded with
``BOOTSTRAP_SEED`` and a CRC-32 of what it estimates (the study, the method and the metric),
so the same records give the same numbers whatever else is reported beside them (rliable
draws its resamples from numpy's global generator).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

#: The seed of every bootstrap (with a hash of what is estimated); documented in docs/manual.md.
BOOTSTRAP_SEED = 0
#: Bootstrap replicates of an interval estimate (rliable's ``get_interval_estimates`` default).
REPS = 50_000
#: ... and of a performance profile's pointwise intervals (``create_performance_profile``'s).
PROFILE_REPS = 2_000
CONFIDENCE = 0.95

#: One array of run scores per task.
Tasks = Sequence[np.ndarray]


def generator(key: str) -> np.random.Generator:
    """The bootstrap's generator for one estimate, named by ``key``."""
    return np.random.default_rng([BOOTSTRAP_SEED, zlib.crc32(key.encode())])


def iqm(scores: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The interquartile mean: the mean of the middle 50% of the scores, a 25% trimmed mean
    (``rliable.metrics.aggregate_iqm``: ``scipy.stats.trim_mean(scores, 0.25)``, which cuts
    int(n / 4) scores at each end); over all of them, or along ``axis``."""
    scores = np.asarray(scores, dtype=float)
    if axis is None:
        scores, axis = scores.ravel(), 0
    n = scores.shape[axis]
    cut = int(0.25 * n)
    return np.sort(scores, axis=axis).take(np.arange(cut, n - cut), axis=axis).mean(axis=axis)


def _arrays(tasks: Tasks) -> list[np.ndarray]:
    out = [np.asarray(t, dtype=float).ravel() for t in tasks]
    if not out or any(len(t) == 0 for t in out):
        raise ValueError("every task needs at least one run")
    return out


def resample(tasks: Tasks, reps: int, rng: np.random.Generator) -> np.ndarray:
    """The stratified bootstrap: ``reps`` replicates (rows) of all the runs (columns), each
    task's runs drawn with replacement from that task's own."""
    return np.concatenate([t[rng.integers(0, len(t), size=(reps, len(t)))] for t in _arrays(tasks)], axis=1)


def interval(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The percentile interval of bootstrap replicates (along the first axis)."""
    tail = 100 * (1 - CONFIDENCE) / 2
    lo, hi = np.percentile(samples, [tail, 100 - tail], axis=0)
    return lo, hi


def iqm_interval(tasks: Tasks, key: str, reps: int = REPS) -> tuple[float, float, float]:
    """The IQM over every run of every task and its 95% stratified-bootstrap interval."""
    point = float(iqm(np.concatenate(_arrays(tasks))))
    lo, hi = interval(iqm(resample(tasks, reps, generator(key)), axis=1))
    return point, float(lo), float(hi)


def _p_greater(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs of the last axes' runs: the Mann-Whitney U over
    nx * ny (ties count a half; identical samples give 1/2)."""
    dx, dy = x[..., :, None], y[..., None, :]
    return ((dx > dy).mean(axis=(-2, -1)) + 0.5 * (dx == dy).mean(axis=(-2, -1)))


def probability_of_improvement(x: Tasks, y: Tasks) -> float:
    """P(X > Y) averaged over the tasks (``rliable.metrics.probability_of_improvement``): on
    each task, the chance that a run of X scores above a run of Y, ties counting a half.
    ``x`` and ``y`` list the same tasks in the same order."""
    xs, ys = _arrays(x), _arrays(y)
    if len(xs) != len(ys):
        raise ValueError("both methods need the same tasks")
    return float(np.mean([_p_greater(a, b) for a, b in zip(xs, ys)]))


def improvement_interval(x: Tasks, y: Tasks, key: str, reps: int = REPS) -> tuple[float, float, float]:
    """The probability of improvement of X over Y and its 95% interval: each method's runs
    resampled within each task, independently of the other's."""
    xs, ys = _arrays(x), _arrays(y)
    point = probability_of_improvement(xs, ys)
    rng = generator(key)
    total = np.zeros(reps)
    for a, b in zip(xs, ys):
        ra = a[rng.integers(0, len(a), size=(reps, len(a)))]
        rb = b[rng.integers(0, len(b), size=(reps, len(b)))]
        chunk = max(1, 2_000_000 // (len(a) * len(b)))
        for start in range(0, reps, chunk):
            total[start:start + chunk] += _p_greater(ra[start:start + chunk], rb[start:start + chunk])
    lo, hi = interval(total / len(xs))
    return point, float(lo), float(hi)


def profile(tasks: Tasks, thresholds: Sequence[float], key: str, above: bool = True,
            reps: int = PROFILE_REPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A performance profile (rliable's score distribution): at each threshold τ the share of
    all runs scoring above τ (``above=False``: at or below it, e.g. runs that reached a goal
    within τ env steps), with its pointwise 95% stratified-bootstrap interval."""
    taus = np.asarray(thresholds, dtype=float)

    def share(scores: np.ndarray) -> np.ndarray:  # (..., runs) -> (..., thresholds)
        hit = scores[..., :, None] > taus if above else scores[..., :, None] <= taus
        return hit.mean(axis=-2)

    point = share(np.concatenate(_arrays(tasks)))
    lo, hi = interval(share(resample(tasks, reps, generator(key))))
    return point, lo, hi
