"""The paper's experiments (PAPER.md section IV) reproduced in the lockstep simulator, on
held-out seeds.

    .venv/bin/python -m benchmarks.paper [--out DIR] [--scenarios hover,eight-1.2,...]
        [--controllers paper,geometric,px4] [--paths rates,actuators]
        [--comparison paper,same-reference] [--seeds N] [--without EFFECT,...]
        [--budget] [--jobs N] [--results FILE]

Flies every scenario (``config/scenarios/*.toml``) with each controller (``paper``,
``geometric``) on each command path (``rates``, ``actuators``), plus the user's
alternative ``px4`` (position setpoints into PX4's cascade), all in the same world: the
scenario's conditions file (``config/scenarios/conditions/paper.toml``: the true vehicle
off the told one in mass, inertia, CG, motor lag and thrust coefficient; drag and
turbulence; mocap noise and latency; PX4's noisy, biased IMU on the inner loop and on
HIGHRES_IMU; the MAVLink transport delay; battery sag). ``--without`` switches effects off
by name (``sim.scenario.EFFECTS``).

Two comparisons (``--comparison``): ``paper``, as the paper compared (the baselines get the
figure-eight's analytic reference, the paper controller its MPC plan), and
``same-reference`` (every controller flies the MPC plan: the controller alone). The paper
controller's cells are the same flights in both.

Seeds: the gains and the simulator's inner loop were chosen on the conditions file's own
seed (:data:`TUNING_SEED`); every cell here is flown on ``--seeds`` held-out seeds
(:data:`HELD_OUT_SEED_BASE` + k) that no tuning saw, and reported as the mean over them
with its 95 % confidence interval (``benchmarks.stats``), plus ours over each baseline with
a paired bootstrap interval. ``--budget`` flies the paper controller with each effect
switched off in turn (the error budget).

RMSE is the root-mean-square 3-D position error of the true mocap body point against the
scenario's reference over the scored window (PAPER-NOTES.md §6; hover after the first 5 s;
the eights from 2 s after the path starts, past the analytic reference's step from rest to
full speed). Pictures and a Markdown table go to DIR (default ``reports/paper``, from the
first held-out seed); the results print as JSON on the last line and, with ``--results``,
are written to that file (``benchmarks/results/paper.json`` feeds the README's tables:
``python -m benchmarks.readme``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import time
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from benchmarks import stats
from companion.config import load_vehicle
from companion.report import FlightTrace, write_report
from sim.lockstep import COMPARISONS, PATHS, FlightSetup, fly
from sim.scenario import EFFECTS, Scenario, load_scenario

DEFAULT_SCENARIOS = ("hover", "eight-1.2", "eight-1.5")
#: the conditions file's seed: what the gains and the inner loop were tuned on
TUNING_SEED = 20140601
#: held-out seeds are HELD_OUT_SEED_BASE, HELD_OUT_SEED_BASE + 1, ...
HELD_OUT_SEED_BASE = 1000
OURS = "paper"


@dataclasses.dataclass(frozen=True, slots=True)
class Job:
    scenario: str
    controller: str
    path: str
    comparison: str
    seed: int
    without: tuple[str, ...] = ()
    keep_trace: bool = False
    vehicle: str = "quadro_xl"

    @property
    def label(self) -> str:
        off = f" -{','.join(self.without)}" if self.without else ""
        return f"{self.scenario} {self.controller}/{self.path} {self.comparison} s{self.seed}{off}"


def scenario_for(job: Job) -> Scenario:
    sc = load_scenario(job.scenario)
    cond = sc.conditions.with_seed(job.seed)
    if job.without:
        cond = cond.without(job.without, load_vehicle(job.vehicle))
    return dataclasses.replace(sc, conditions=cond)


def fly_job(job: Job) -> tuple[Job, dict[str, Any], FlightTrace | None, float, float]:
    """(job, metrics, the trace if asked for, wall s, simulated s); a diverged flight has
    infinite metrics."""
    sc = scenario_for(job)
    t0 = time.perf_counter()
    try:
        trace: FlightTrace | None = fly(
            sc,
            FlightSetup(job.controller, job.path, vehicle=job.vehicle, comparison=job.comparison),
        )
        assert trace is not None
        m: dict[str, Any] = dict(trace.metrics())
        sim_s = float(trace.t_s[-1] - trace.t_s[0])
    except FloatingPointError:
        trace, m, sim_s = None, {"rmse_cm": math.inf, "max_cm": math.inf}, 0.0
    wall = time.perf_counter() - t0
    sys.stderr.write(f"  {job.label:<52} {wall:5.1f} s  RMSE {m['rmse_cm']:.3f} cm\n")
    sys.stderr.flush()
    return job, m, (trace if job.keep_trace else None), wall, sim_s


def run_jobs(jobs: list[Job], workers: int) -> list[tuple[Job, dict[str, Any], Any, float, float]]:
    if workers <= 1:
        return [fly_job(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fly_job, jobs, chunksize=1))


def cells(
    scenarios: Iterable[str],
    controllers: Iterable[str],
    paths: Iterable[str],
    comparisons: Iterable[str],
) -> list[tuple[str, str, str, str]]:
    """(scenario, controller, path, comparison); ours is flown once (its cell is the same
    in both comparisons) and listed under each."""
    out = []
    for sc in scenarios:
        for comp in comparisons:
            for ctrl in controllers:
                for path in ["position"] if ctrl == "px4" else list(paths):
                    out.append((sc, ctrl, path, comp))
    return out


@functools.cache
def _has_analytic_reference(scenario: str) -> bool:
    return load_scenario(scenario).reference_kind == "figure8"


def _flight_key(cell: tuple[str, str, str, str]) -> tuple[str, str, str, str]:
    """The flight a cell reports: the comparisons differ only for a baseline on a
    figure-eight (a hover's reference is the same point for all)."""
    sc, ctrl, path, comp = cell
    same = ctrl == OURS or not _has_analytic_reference(sc)
    return (sc, ctrl, path, "paper" if same else comp)


def tables(
    cell_list: list[tuple[str, str, str, str]],
    per_seed: dict[tuple[str, str, str, str], list[float]],
    max_per_seed: dict[tuple[str, str, str, str], list[float]],
    seeds: list[int],
    vehicle: str,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    results = []
    for cell in cell_list:
        sc, ctrl, path, comp = cell
        vals = per_seed[_flight_key(cell)]
        s = stats.summary(vals)
        results.append(
            {
                "scenario": sc,
                "controller": ctrl,
                "path": path,
                "comparison": comp,
                "tuning": "default",
                "vehicle": vehicle,
                "seeds": len(seeds),
                "rmse_cm": _r(s["mean"]),
                "rmse_cm_std": _r(s["std"]),
                "rmse_cm_ci95": [_r(v) for v in s["ci95"]],  # type: ignore[union-attr]
                "max_cm": _r(max(max_per_seed[_flight_key(cell)])),
                "failures": s["failures"],
            }
        )
    ratios = []
    for cell in cell_list:
        sc, ctrl, path, comp = cell
        if ctrl == OURS:
            continue
        # ours on the baseline's path (px4 flies positions: against ours on the rates path)
        our_path = "rates" if path == "position" else path
        ours_key = (sc, OURS, our_path, "paper")
        if ours_key not in per_seed:
            continue
        r = stats.ratio(per_seed[ours_key], per_seed[_flight_key(cell)])
        ratios.append(
            {
                "scenario": sc,
                "comparison": comp,
                "ours": f"{OURS}/{our_path}",
                "baseline": f"{ctrl}/{path}",
                "ratio": _r(r["ratio"]),
                "ci95": [_r(v) for v in r["ci95"]],  # type: ignore[attr-defined]
            }
        )
    return results, ratios


def _r(x: object) -> float | None:
    v = float(x)  # type: ignore[arg-type]
    return round(v, 3) if math.isfinite(v) else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default="reports/paper", help="folder for pictures and table")
    ap.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    ap.add_argument("--controllers", default="paper,geometric,px4")
    ap.add_argument("--paths", default=",".join(PATHS))
    ap.add_argument("--comparison", default=",".join(COMPARISONS), help="paper,same-reference")
    ap.add_argument("--seeds", type=int, default=20, help="held-out seeds per cell")
    ap.add_argument("--without", default="", help=f"effects off: {','.join(EFFECTS)}")
    ap.add_argument("--budget", action="store_true", help="the paper controller's error budget")
    ap.add_argument("--vehicle", default="quadro_xl")
    ap.add_argument("--jobs", type=int, default=2, help="flights in parallel (processes)")
    ap.add_argument("--results", help="also write the JSON to this file")
    args = ap.parse_args(argv)
    seeds = [HELD_OUT_SEED_BASE + k for k in range(args.seeds)]
    without = tuple(w for w in args.without.split(",") if w)
    unknown = set(without) - set(EFFECTS)
    if unknown or TUNING_SEED in seeds:
        ap.error(f"unknown effect(s) {sorted(unknown)}; known: {', '.join(EFFECTS)}")
    scenarios = args.scenarios.split(",")
    t0 = time.perf_counter()
    if args.budget:
        out = budget(scenarios, seeds, args.paths.split(","), args.vehicle, args.jobs)
    else:
        out = benchmark(args, scenarios, seeds, without)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    text = json.dumps(out)
    if args.results:
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps(out, indent=1) + "\n")
    print(text)
    return 0


def benchmark(
    args: argparse.Namespace, scenarios: list[str], seeds: list[int], without: tuple[str, ...]
) -> dict[str, Any]:
    comparisons = args.comparison.split(",")
    cell_list = cells(scenarios, args.controllers.split(","), args.paths.split(","), comparisons)
    flights = sorted({_flight_key(c) for c in cell_list})
    jobs = [
        Job(sc, ctrl, path, comp, seed, without, keep_trace=(i == 0), vehicle=args.vehicle)
        for (sc, ctrl, path, comp) in flights
        for i, seed in enumerate(seeds)
    ]
    sys.stderr.write(
        f"benchmarks.paper: {len(jobs)} flights ({len(flights)} cells x {len(seeds)} held-out "
        f"seeds) on {args.jobs} processes\n"
    )
    done = run_jobs(jobs, args.jobs)
    per_seed: dict[tuple[str, str, str, str], list[float]] = {}
    max_per_seed: dict[tuple[str, str, str, str], list[float]] = {}
    traces: dict[tuple[str, str, str], FlightTrace] = {}
    wall = sim_s = 0.0
    for job, m, trace, w, s in done:
        key = (job.scenario, job.controller, job.path, job.comparison)
        per_seed.setdefault(key, []).append(float(m["rmse_cm"]))
        max_per_seed.setdefault(key, []).append(float(m["max_cm"]))
        if trace is not None and (job.comparison == "paper" or key[:3] not in traces):
            traces[key[:3]] = trace  # pictures: as the paper compared, where both exist
        wall, sim_s = wall + w, sim_s + s
    if traces:
        files = write_report(
            list(traces.values()), Path(args.out), "benchmarks.paper (first held-out seed)"
        )
        sys.stderr.write(f"wrote {len(files)} files to {args.out}/\n")
    results, ratios = tables(cell_list, per_seed, max_per_seed, seeds, args.vehicle)
    return {
        "benchmark": "paper",
        "tuned_on": {"seed": TUNING_SEED, "scenarios": list(DEFAULT_SCENARIOS)},
        "held_out_seeds": seeds,
        "without": list(without),
        "realtime_factor": round(sim_s / wall, 1) if wall > 0 else None,
        "results": results,
        "ratios": ratios,
    }


def budget(
    scenarios: list[str], seeds: list[int], paths: list[str], vehicle: str, workers: int
) -> dict[str, Any]:
    """The paper controller in the full world, then with each effect switched off alone,
    and with all off: what each effect costs (mean RMSE over the seeds)."""
    variants: list[tuple[str, tuple[str, ...]]] = [("all on", ())]
    variants += [(f"without {e}", (e,)) for e in EFFECTS]
    variants.append(("all off", EFFECTS))
    jobs = [
        Job(sc, OURS, path, "paper", seed, off, vehicle=vehicle)
        for sc in scenarios
        for path in paths
        for _, off in variants
        for seed in seeds
    ]
    sys.stderr.write(f"benchmarks.paper --budget: {len(jobs)} flights\n")
    done = run_jobs(jobs, workers)
    by: dict[tuple[str, str, tuple[str, ...]], list[float]] = {}
    for job, m, _, _, _ in done:
        by.setdefault((job.scenario, job.path, job.without), []).append(float(m["rmse_cm"]))
    rows = []
    for sc in scenarios:
        for path in paths:
            full = stats.summary(by[(sc, path, ())])["mean"]
            for name, off in variants:
                mean = stats.summary(by[(sc, path, off)])["mean"]
                rows.append(
                    {
                        "scenario": sc,
                        "path": path,
                        "variant": name,
                        "rmse_cm": _r(mean),
                        "cost_cm": _r(float(full) - float(mean)),  # type: ignore[arg-type]
                    }
                )
    return {"benchmark": "paper-budget", "seeds": seeds, "budget": rows}


if __name__ == "__main__":
    raise SystemExit(main())
