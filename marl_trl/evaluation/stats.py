"""Aggregates over training runs the way rliable reports them (Agarwal et al. 2021), in a few lines of numpy: the
interquartile mean (IQM) and a stratified-bootstrap confidence interval, beside mean ± std.

``scores`` is ``[runs]`` (one task) or ``[runs, tasks]``. The IQM is the mean of the middle 50% of all the scores
(``scipy.stats.trim_mean(x, 0.25)`` on the flattened array, as rliable computes it). The stratified bootstrap draws
the runs again with replacement *within each task* (each task keeps its number of runs), recomputes the statistic,
and takes the percentile interval.

>>> x = np.array([0.1, 0.8, 0.85, 0.9, 5.0])
>>> round(iqm(x), 3)  # the outliers 0.1 and 5.0 are trimmed
0.85
>>> out = aggregate(x, reps=500)
>>> out["ci_low"] <= out["iqm"] <= out["ci_high"], out["runs"]
(True, 5)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.stats import trim_mean

__all__ = ["aggregate", "iqm", "stratified_bootstrap_ci"]


def iqm(scores) -> float:
    """Interquartile mean: the mean of the scores between the 25th and 75th percentiles (all tasks pooled)."""
    x = np.asarray(scores, dtype=np.float64).ravel()
    if x.size == 0:
        raise ValueError("iqm needs at least one score.")
    return float(trim_mean(x, 0.25))


def stratified_bootstrap_ci(scores, statistic: Callable[[np.ndarray], float] = iqm, reps: int = 2000,
                            confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile interval of ``statistic`` over ``reps`` stratified bootstrap resamples of ``scores``.

    >>> lo, hi = stratified_bootstrap_ci(np.arange(10.0), statistic=np.mean, reps=1000)
    >>> lo < 4.5 < hi
    True
    """
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"scores must be [runs] or [runs, tasks] with at least one run, got shape {x.shape}.")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}.")
    rng = np.random.default_rng(seed)
    runs, tasks = x.shape
    idx = rng.integers(0, runs, size=(reps, runs, tasks))  # each task's runs drawn again, separately
    samples = np.take_along_axis(np.broadcast_to(x, (reps, runs, tasks)), idx, axis=1)
    if statistic is iqm:  # one vectorised trim over the resamples: the same numbers as iqm on each, far faster
        stats = trim_mean(samples.reshape(reps, -1), 0.25, axis=1)
    else:
        stats = np.array([statistic(s) for s in samples])
    tail = 100 * (1 - confidence) / 2
    return float(np.percentile(stats, tail)), float(np.percentile(stats, 100 - tail))


def aggregate(scores, reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> dict:
    """``{"runs", "mean", "std", "iqm", "ci_low", "ci_high", "median", "min", "max"}`` of ``scores`` (the
    interval is the stratified bootstrap of the IQM)."""
    x = np.asarray(scores, dtype=np.float64)
    lo, hi = stratified_bootstrap_ci(x, iqm, reps=reps, confidence=confidence, seed=seed)
    return {"runs": int(x.shape[0]), "mean": float(x.mean()), "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
            "iqm": iqm(x), "ci_low": lo, "ci_high": hi, "median": float(np.median(x)), "min": float(x.min()),
            "max": float(x.max())}
