"""The README's benchmark tables are what the committed results file says."""

from __future__ import annotations

import json

import pytest

from benchmarks import readme

pytestmark = pytest.mark.unit


def test_readme_tables_match_the_committed_results() -> None:
    assert all(p.exists() for p in (*readme.RESULTS_FILES, readme.ENVELOPE))
    text = readme.README.read_text()
    assert readme.expected_readme(text) == text, (
        "README.md's benchmark tables differ from benchmarks/results/*.json: "
        "run python -m benchmarks.readme"
    )


@pytest.mark.parametrize("path", readme.RESULTS_FILES, ids=lambda p: p.name)
def test_the_results_are_held_out_and_say_what_was_tuned_on(path) -> None:
    data = json.loads(path.read_text())
    seeds = data["held_out_seeds"]
    assert len(seeds) >= 20 and data["tuned_on"]["seed"] not in seeds
    assert {r["tuning"] for r in data["results"]} == {"default", "tuned"}
    for r in data["results"]:
        assert r["seeds"] == len(seeds)
        assert {"scenario", "controller", "path", "comparison", "tuning", "vehicle"} <= set(r)
        if r["rmse_cm"] is not None:
            lo, hi = r["rmse_cm_ci95"]
            assert lo <= r["rmse_cm"] <= hi
