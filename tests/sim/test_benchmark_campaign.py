"""A reduced campaign of ``benchmarks.paper`` checked against the committed results file
(``benchmarks/results/paper.json``, the README's tables): the same flights on the first
held-out seeds must give the committed figures within the stated tolerances, so a change
that moves the figures shows up here, not only when someone reruns the campaign."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import readme
from benchmarks.paper import HELD_OUT_SEED_BASE, Job, fly_job

pytestmark = pytest.mark.sim

#: a cell's mean over the seeds flown here, against the committed mean over all held-out
#: seeds: within this share of it (the seed-to-seed spread of these cells is 5-15 %)
TOLERANCE = 0.3


def _committed(scenario: str, controller: str, path: str, vehicle: str, tuning: str) -> dict:
    [file] = [p for p in readme.RESULTS_FILES if json.loads(p.read_text())["vehicle"] == vehicle]
    data = json.loads(file.read_text())
    [r] = [
        r
        for r in data["results"]
        if (r["scenario"], r["controller"], r["path"], r["comparison"], r["tuning"])
        == (scenario, controller, path, "paper", tuning)
    ]
    return r


@pytest.mark.parametrize(
    ("scenario", "controller", "path", "n_seeds", "vehicle", "tuning"),
    [
        ("hover", "paper", "rates", 2, "quadro_xl", "default"),
        ("hover", "geometric", "rates", 1, "quadro_xl", "default"),
        ("eight-1.2", "paper", "rates", 1, "quadro_xl", "default"),
        ("eight-1.2", "paper", "rates", 1, "quadro_xl", "tuned"),
        ("eight-1.2", "px4", "position", 1, "quadro_xl", "tuned"),
        ("eight-1.2", "paper", "rates", 1, "x500", "tuned"),
    ],
)
def test_reduced_campaign_reproduces_the_committed_figures(
    scenario: str, controller: str, path: str, n_seeds: int, vehicle: str, tuning: str
) -> None:
    want = _committed(scenario, controller, path, vehicle, tuning)
    got = [
        fly_job(
            Job(
                scenario,
                controller,
                path,
                "paper",
                HELD_OUT_SEED_BASE + k,
                vehicle=vehicle,
                tuning=tuning,
            )
        )[1]["rmse_cm"]
        for k in range(n_seeds)
    ]
    mean = float(np.mean(got))
    assert abs(mean - want["rmse_cm"]) <= TOLERANCE * want["rmse_cm"], (got, want)
