"""The README's benchmark tables are what the committed results file says."""

from __future__ import annotations

import json

import pytest

from benchmarks import readme

pytestmark = pytest.mark.unit


def test_readme_tables_match_the_committed_results() -> None:
    data = json.loads(readme.RESULTS.read_text())
    block = readme.render(data)
    text = readme.README.read_text()
    assert readme.rewritten(text, block) == text, (
        "README.md's benchmark tables differ from benchmarks/results/paper.json: "
        "run python -m benchmarks.readme"
    )


def test_the_results_are_held_out_and_say_what_was_tuned_on() -> None:
    data = json.loads(readme.RESULTS.read_text())
    seeds = data["held_out_seeds"]
    assert len(seeds) >= 20 and data["tuned_on"]["seed"] not in seeds
    for r in data["results"]:
        assert r["seeds"] == len(seeds)
        assert {"scenario", "controller", "path", "comparison", "tuning", "vehicle"} <= set(r)
        if r["rmse_cm"] is not None:
            lo, hi = r["rmse_cm_ci95"]
            assert lo <= r["rmse_cm"] <= hi
