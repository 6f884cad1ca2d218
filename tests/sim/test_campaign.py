"""Campaigns on a Dask cluster (issue "Honest numbers" item 7) and ``companion tune`` on a
vehicle file it has never seen (item 3 and 5)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import paper
from companion.config import load_gains, load_vehicle
from sim.autotune import PX4_D_MAX, PX4_P_MAX
from sim.campaign import Flight, fly_all

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[2]


def _last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def test_a_small_campaign_on_a_dask_local_cluster_gives_the_local_pools_figures(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    argv = [
        "--scenarios", "hover", "--controllers", "paper,geometric", "--paths", "rates",
        "--comparison", "paper", "--tuning", "default", "--seeds", "2", "--jobs", "2",
        "--out", str(tmp_path / "r"),
    ]  # fmt: skip
    assert paper.main([*argv, "--scheduler", "local"]) == 0
    on_dask = _last_json(capsys.readouterr().out)
    assert paper.main(argv) == 0
    on_pool = _last_json(capsys.readouterr().out)
    assert len(on_dask["results"]) == 2
    # the lockstep loop is deterministic: where a flight ran does not change it
    assert on_dask["results"] == on_pool["results"]
    assert on_dask["ratios"] == on_pool["ratios"]
    assert all(r["rmse_cm"] is not None and r["rmse_cm"] < 10.0 for r in on_dask["results"])


def test_flights_come_back_in_the_order_they_were_given() -> None:
    flights = [
        Flight("hover", ctrl, "rates", 1000, duration_s=6.0, physics="ideal")
        for ctrl in ("geometric", "paper", "geometric")
    ]
    outs = fly_all(flights, workers=2, quiet=True)
    assert [o.flight for o in outs] == flights
    assert outs[0].rmse_cm == outs[2].rmse_cm != outs[1].rmse_cm


def test_companion_tune_tunes_a_vehicle_file_it_has_never_seen(tmp_path: Path) -> None:
    """A new user's vehicle: a vehicle TOML (no [px4] table) and its conditions file;
    ``companion tune`` writes the PX4 inner loop's gains into the vehicle file and the
    controller's gains into a gain file that loads."""
    src = (ROOT / "config/vehicles/x500.toml").read_text()
    src = src.split("\n[px4]\n")[0]
    src = re.sub(r"^# \[px4\] written by.*$", "", src, flags=re.M)
    vehicle = tmp_path / "lab_quad.toml"
    vehicle.write_text(
        src.replace('name = "x500"', 'name = "lab_quad"').replace("mass_kg = 2.0", "mass_kg = 1.8")
    )
    cond = (ROOT / "config/scenarios/conditions/x500.toml").read_text()
    cond = cond.replace('told_vehicle = "x500"', 'told_vehicle = "lab_quad"')
    cond = cond.replace("mass_kg = 2.12", "mass_kg = 1.9")
    conditions = tmp_path / "lab_world.toml"
    conditions.write_text(cond)
    gains = tmp_path / "lab_quad_gains.toml"
    r = subprocess.run(
        [
            sys.executable, "-m", "companion", "tune", "--vehicle", str(vehicle),
            "--conditions", str(conditions), "--controller", "paper", "--paths", "rates",
            "--budget", "2", "--jobs", "2", "--write", "--out", str(gains),
        ],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode in (0, 1), r.stderr
    out = _last_json(r.stdout)
    told = load_vehicle(vehicle)
    # the inner loop: PX4's autotuner method, inside PX4's parameter ranges
    assert out["inner_loop"]["accepted_by_px4"] and out["inner_loop"]["in_px4_ranges"]
    px4 = dict(told.px4_params)
    for a, axis in enumerate(("ROLL", "PITCH", "YAW")):
        assert 0.0 < px4[f"MC_{axis}RATE_P"] <= PX4_P_MAX[a]
        assert 0.0 <= px4[f"MC_{axis}RATE_D"] <= PX4_D_MAX[a]
    [res] = out["results"]
    assert res["tune"] == "paper" and res["vehicle"] == "lab_quad" and res["budget"] == 2
    assert res["conditions"] == str(conditions)
    # the start is a candidate, so the tuned set is never worse than the start
    assert res["tuned"]["objective_cm"] <= res["start"]["objective_cm"]
    assert r.returncode == (0 if res["tuned"]["feasible"] else 1)
    g = load_gains(gains)
    if res["tuned"]["feasible"]:
        assert float(g.paper.k0[0]) == pytest.approx(res["tuned"]["gains"]["k0"], rel=1e-3)
    assert out["written"] == str(gains)
