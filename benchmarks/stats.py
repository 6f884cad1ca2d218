"""Statistics over held-out seeds, for the benchmark tables (issue "Honest numbers" item 4).

* :func:`summary`: mean, sample standard deviation and the 95 % confidence interval of the
  mean (Student's t with n - 1 degrees of freedom) of one cell's per-seed figures.
* :func:`ratio`: ours over a baseline, both flown on the same seeds: the ratio of the means
  with a 95 % percentile-bootstrap interval that resamples *seeds* (pairs), so a seed that
  is hard for both controllers moves both means together. Deterministic (a fixed rng).

A cell in which some flight diverged has an infinite mean: it is reported, not averaged
away (``failures`` counts them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats as _st

#: resamples of the ratio's bootstrap
BOOTSTRAP_RESAMPLES = 4000


def summary(values: Sequence[float]) -> dict[str, float | int | list[float]]:
    """``mean``, ``std``, ``ci95`` ([low, high] of the mean), ``n`` and ``failures``
    (non-finite values: diverged flights) of one cell's per-seed figures."""
    x = np.asarray(values, dtype=float)
    n = int(x.size)
    if n == 0:
        raise ValueError("no values")
    failures = int(np.sum(~np.isfinite(x)))
    if failures:
        return {"mean": math.inf, "std": math.inf, "ci95": [math.inf, math.inf], "n": n,
                "failures": failures}  # fmt: skip
    mean = float(np.mean(x))
    if n == 1:
        return {"mean": mean, "std": 0.0, "ci95": [mean, mean], "n": 1, "failures": 0}
    std = float(np.std(x, ddof=1))
    half = float(_st.t.ppf(0.975, n - 1)) * std / math.sqrt(n)
    return {"mean": mean, "std": std, "ci95": [mean - half, mean + half], "n": n, "failures": 0}


def ratio(ours: Sequence[float], baseline: Sequence[float], seed: int = 0) -> dict[str, object]:
    """``mean(ours) / mean(baseline)`` over paired seeds, with its bootstrap ``ci95``."""
    a = np.asarray(ours, dtype=float)
    b = np.asarray(baseline, dtype=float)
    if a.shape != b.shape or a.size == 0:
        raise ValueError("ours and baseline need the same, non-zero number of seeds")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        # a diverged baseline: ours is better by more than any finite ratio says
        r = math.inf if not np.all(np.isfinite(a)) else 0.0
        return {"ratio": r, "ci95": [r, r], "n": int(a.size)}
    r = float(np.mean(a) / np.mean(b))
    if a.size == 1:
        return {"ratio": r, "ci95": [r, r], "n": 1}
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, size=(BOOTSTRAP_RESAMPLES, a.size))
    boot = a[idx].mean(axis=1) / b[idx].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"ratio": r, "ci95": [float(lo), float(hi)], "n": int(a.size)}
