"""benchmarks.stats: the confidence intervals the tables print."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import stats

pytestmark = pytest.mark.unit


def test_summary_is_students_t_interval_of_the_mean() -> None:
    s = stats.summary([1.0, 2.0, 3.0, 4.0])
    assert s["mean"] == pytest.approx(2.5)
    assert s["std"] == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    half = 3.182446305284263 * s["std"] / 2.0  # t(0.975, 3)
    assert s["ci95"] == pytest.approx([2.5 - half, 2.5 + half])
    assert stats.summary([2.0])["ci95"] == [2.0, 2.0]


def test_a_diverged_flight_is_reported_not_averaged_away() -> None:
    s = stats.summary([1.0, math.inf, 1.2])
    assert s["mean"] == math.inf and s["failures"] == 1


def test_the_ratio_interval_covers_the_truth_and_pairs_seeds() -> None:
    rng = np.random.default_rng(3)
    hard = rng.uniform(1.0, 3.0, 20)  # a seed hard for one is hard for both
    ours, base = 0.5 * hard * rng.normal(1, 0.02, 20), hard
    r = stats.ratio(ours, base)
    lo, hi = r["ci95"]  # type: ignore[misc]
    assert lo < 0.5 < hi and hi - lo < 0.05  # paired: tight despite the spread of seeds
    assert stats.ratio([1.0], [2.0])["ratio"] == 0.5
    assert stats.ratio([1.0, 1.0], [math.inf, 2.0])["ratio"] == 0.0


def test_a_campaign_run_in_parts_keeps_the_cells_it_did_not_fly() -> None:
    from benchmarks.paper import merged

    def row(tuning: str, rmse: float) -> dict:
        return {"scenario": "hover", "controller": "paper", "path": "rates",
                "comparison": "paper", "tuning": tuning, "rmse_cm": rmse}  # fmt: skip

    old = {"held_out_seeds": [1000, 1001], "vehicle": "quadro_xl", "wall_s": 10.0,
           "results": [row("default", 0.2), row("tuned", 9.9)], "ratios": []}  # fmt: skip
    new = {"held_out_seeds": [1000, 1001], "vehicle": "quadro_xl", "wall_s": 5.0,
           "results": [row("tuned", 0.3)], "ratios": []}  # fmt: skip
    out = merged(old, new)
    # the old default row stays, the tuned one is the new run's
    assert sorted((r["tuning"], r["rmse_cm"]) for r in out["results"]) == [
        ("default", 0.2),
        ("tuned", 0.3),
    ]
    assert out["wall_s"] == 15.0
    with pytest.raises(SystemExit, match="other seeds"):
        merged({**old, "held_out_seeds": [1000]}, new)
