"""The paper's experiments (docs/paper.md section IV) reproduced in the lockstep simulator, on
held-out seeds.

    .venv/bin/python -m benchmarks.paper [--out DIR] [--scenarios hover,eight-1.2,...]
        [--controllers paper,geometric,px4] [--paths rates,actuators]
        [--comparison paper,same-reference] [--tuning default,tuned] [--seeds N]
        [--vehicle NAME] [--without EFFECT,...] [--budget] [--jobs N]
        [--scheduler tcp://HOST:8786] [--results FILE]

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

Tuning (``--tuning``): ``default`` flies the shipped gains (``config/gains/default.toml``
and PX4's ``MPC_*`` defaults), ``tuned`` the vehicle's ``config/gains/<vehicle>.toml``
written by ``companion tune`` (each controller searched with the same budget, on training
seeds and the ``eight-1.2`` and ``hover`` scenarios only: ``sim.tune``).

Seeds: the gains and the simulator's inner loop were chosen on the conditions file's own
seed (:data:`TUNING_SEED`, and the next ones for ``companion tune --training-seeds``);
every cell here is flown on ``--seeds`` held-out seeds
(:data:`HELD_OUT_SEED_BASE` + k) that no tuning saw, and reported as the mean over them
with its 95 % confidence interval (``benchmarks.stats``), plus ours over each baseline with
a paired bootstrap interval. ``--budget`` flies the paper controller with each effect
switched off in turn (the error budget).

RMSE is the root-mean-square 3-D position error of the true mocap body point against the
scenario's reference over the scored window (docs/paper.md §6; hover after the first 5 s;
the eights from 2 s after the path starts, past the analytic reference's step from rest to
full speed). Pictures and a Markdown table go to DIR (default ``reports/paper``, from the
first held-out seed), with box plots of every cell's per-seed RMSE
(``rmse-box-<comparison>.png``); the results print as JSON on the last line and, with ``--results``,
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
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import stats
from companion.report import FlightTrace, write_report
from sim.campaign import Flight, fly_flight, run
from sim.lockstep import COMPARISONS, PATHS
from sim.scenario import EFFECTS, conditions_for, load_scenario
from sim.tune import gains_path

DEFAULT_SCENARIOS = ("hover", "eight-1.2", "eight-1.5")
#: the conditions file's seed: what the gains and the inner loop were tuned on
TUNING_SEED = 20140601
#: held-out seeds are HELD_OUT_SEED_BASE, HELD_OUT_SEED_BASE + 1, ...
HELD_OUT_SEED_BASE = 1000
OURS = "paper"
TUNINGS = ("default", "tuned")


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
    tuning: str = "default"

    def flight(self) -> Flight:
        if self.tuning not in TUNINGS:
            raise ValueError(f"tuning {self.tuning!r} not in {TUNINGS}")
        tuned = gains_path(self.vehicle)
        if self.tuning == "tuned" and not tuned.exists():
            raise FileNotFoundError(
                f"{tuned} does not exist: run `companion tune --vehicle {self.vehicle} "
                "--controller paper,geometric,px4 --write` first"
            )
        return Flight(
            self.scenario,
            self.controller,
            self.path,
            self.seed,
            comparison=self.comparison,
            vehicle=self.vehicle,
            conditions=conditions_for(self.vehicle),
            gains=str(tuned) if self.tuning == "tuned" else "default",
            without=self.without,
            keep_trace=self.keep_trace,
        )


def fly_job(job: Job) -> tuple[Job, dict[str, Any], FlightTrace | None, float, float]:
    """(job, metrics, the trace if asked for, wall s, simulated s); a diverged flight has
    infinite metrics."""
    o = fly_flight(job.flight())
    return job, {"rmse_cm": o.rmse_cm, "max_cm": o.max_cm}, o.trace, o.wall_s, o.sim_s


def run_jobs(
    jobs: list[Job], workers: int, scheduler: str | None = None
) -> list[tuple[Job, dict[str, Any], Any, float, float]]:
    return run(fly_job, jobs, workers=workers, scheduler=scheduler, label="benchmarks.paper")


Cell = tuple[str, str, str, str, str]  # scenario, controller, path, comparison, tuning


def cells(
    scenarios: Iterable[str],
    controllers: Iterable[str],
    paths: Iterable[str],
    comparisons: Iterable[str],
    tunings: Iterable[str] = ("default",),
) -> list[Cell]:
    """(scenario, controller, path, comparison, tuning); ours is flown once per tuning (its
    cell is the same in both comparisons) and listed under each."""
    out = []
    for tuning in tunings:
        for sc in scenarios:
            for comp in comparisons:
                for ctrl in controllers:
                    for path in ["position"] if ctrl == "px4" else list(paths):
                        out.append((sc, ctrl, path, comp, tuning))
    return out


@functools.cache
def _has_analytic_reference(scenario: str) -> bool:
    return load_scenario(scenario).reference_kind == "figure8"


def _flight_key(cell: Cell) -> Cell:
    """The flight a cell reports: the comparisons differ only for a baseline on a
    figure-eight (a hover's reference is the same point for all)."""
    sc, ctrl, path, comp, tuning = cell
    same = ctrl == OURS or not _has_analytic_reference(sc)
    return (sc, ctrl, path, "paper" if same else comp, tuning)


def tables(
    cell_list: list[Cell],
    per_seed: dict[Cell, list[float]],
    max_per_seed: dict[Cell, list[float]],
    seeds: list[int],
    vehicle: str,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    results = []
    for cell in cell_list:
        sc, ctrl, path, comp, tuning = cell
        vals = per_seed[_flight_key(cell)]
        s = stats.summary(vals)
        results.append(
            {
                "scenario": sc,
                "controller": ctrl,
                "path": path,
                "comparison": comp,
                "tuning": tuning,
                "vehicle": vehicle,
                "seeds": len(seeds),
                "rmse_cm": _r(s["mean"]),
                "rmse_cm_std": _r(s["std"]),
                # summary()'s values are float | int | list[float]; "ci95" is the list
                "rmse_cm_ci95": [_r(v) for v in s["ci95"]],  # type: ignore[union-attr]
                "max_cm": _r(max(max_per_seed[_flight_key(cell)])),
                "failures": s["failures"],
                "rmse_cm_per_seed": [_r(v) for v in vals],
            }
        )
    ratios = []
    for cell in cell_list:
        sc, ctrl, path, comp, tuning = cell
        if ctrl == OURS:
            continue
        # ours on the baseline's path (px4 flies positions: against ours on the rates path),
        # with the same tuning
        our_path = "rates" if path == "position" else path
        ours_key = (sc, OURS, our_path, "paper", tuning)
        if ours_key not in per_seed:
            continue
        r = stats.ratio(per_seed[ours_key], per_seed[_flight_key(cell)])
        ratios.append(
            {
                "scenario": sc,
                "comparison": comp,
                "tuning": tuning,
                "vehicle": vehicle,
                "ours": f"{OURS}/{our_path}",
                "baseline": f"{ctrl}/{path}",
                "ratio": _r(r["ratio"]),
                # ratio() returns dict[str, object]; "ci95" is its [low, high] list
                "ci95": [_r(v) for v in r["ci95"]],  # type: ignore[attr-defined]
            }
        )
    return results, ratios


def boxplots(results: list[dict[str, Any]], out: Path, vehicle: str) -> list[Path]:
    """Per comparison, the per-seed RMSE of every cell as box plots, one panel per
    scenario (``rmse-box-<comparison>.png`` in ``out``); diverged seeds are left out of
    the boxes and counted in the labels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for comp in dict.fromkeys(r["comparison"] for r in results):
        rows = [r for r in results if r["comparison"] == comp]
        scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
        fig, axes = plt.subplots(1, len(scenarios), figsize=(5.0 * len(scenarios), 4.5))
        for ax, sc in zip(np.atleast_1d(axes), scenarios, strict=True):
            cells = [r for r in rows if r["scenario"] == sc]
            data, labels = [], []
            for r in cells:
                vals = [v for v in r["rmse_cm_per_seed"] if v is not None]
                lost = len(r["rmse_cm_per_seed"]) - len(vals)
                data.append(vals or [math.nan])
                labels.append(
                    f"{r['controller']}/{r['path']}\n{r['tuning']}"
                    + (f" ({lost} diverged)" if lost else "")
                )
            ax.boxplot(data)
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=60, fontsize=7)
            ax.set_yscale("log")
            ax.set_title(sc, fontsize=10)
            ax.set_ylabel("RMSE per held-out seed (cm)")
        fig.suptitle(f"benchmarks.paper: {vehicle}, comparison {comp!r}", fontsize=10)
        fig.tight_layout()
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"rmse-box-{comp}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files


def _r(x: object) -> float | None:
    v = float(x)  # type: ignore[arg-type]  # a figure of stats, a number typed object
    return round(v, 3) if math.isfinite(v) else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default="reports/paper", help="folder for pictures and table")
    ap.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    ap.add_argument("--controllers", default="paper,geometric,px4")
    ap.add_argument("--paths", default=",".join(PATHS))
    ap.add_argument("--comparison", default=",".join(COMPARISONS), help="paper,same-reference")
    ap.add_argument("--tuning", default=",".join(TUNINGS), help="default,tuned")
    ap.add_argument("--seeds", type=int, default=20, help="held-out seeds per cell")
    ap.add_argument("--without", default="", help=f"effects off: {','.join(EFFECTS)}")
    ap.add_argument(
        "--budget",
        action="store_true",
        help="the paper controller's error budget (with the last --tuning's gains)",
    )
    ap.add_argument("--vehicle", default="quadro_xl")
    ap.add_argument("--jobs", type=int, default=2, help="flights in parallel (processes)")
    ap.add_argument("--scheduler", help="a Dask scheduler (tcp://HOST:8786, or 'local')")
    ap.add_argument("--results", help="also write the JSON to this file")
    ap.add_argument(
        "--merge",
        action="store_true",
        help="with --results: keep that file's cells this run did not fly (same seeds)",
    )
    args = ap.parse_args(argv)
    seeds = [HELD_OUT_SEED_BASE + k for k in range(args.seeds)]
    without = tuple(w for w in args.without.split(",") if w)
    unknown = set(without) - set(EFFECTS)
    if unknown or TUNING_SEED in seeds:
        ap.error(f"unknown effect(s) {sorted(unknown)}; known: {', '.join(EFFECTS)}")
    scenarios = args.scenarios.split(",")
    t0 = time.perf_counter()
    if args.budget:
        out = budget(
            scenarios,
            seeds,
            args.paths.split(","),
            args.vehicle,
            args.jobs,
            args.scheduler,
            tuning=args.tuning.split(",")[-1],
        )
    else:
        out = benchmark(args, scenarios, seeds, without)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.merge and args.results and Path(args.results).exists():
        out = merged(json.loads(Path(args.results).read_text()), out)
    text = json.dumps(out)
    if args.results:
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps(out, indent=1) + "\n")
    print(text)
    return 0


def _key(r: dict[str, Any]) -> tuple[Any, ...]:
    return tuple(r.get(k) for k in ("scenario", "controller", "path", "comparison", "tuning",
                                     "ours", "baseline"))  # fmt: skip


def merged(old: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """``new`` with ``old``'s results and ratios for the cells ``new`` did not fly (a
    campaign run in parts: ``--tuning tuned --merge``); both must be on the same seeds
    and vehicle."""
    if (
        old.get("held_out_seeds") != new["held_out_seeds"]
        or old.get("vehicle", "quadro_xl") != new["vehicle"]
    ):
        raise SystemExit("--merge: the results file has other seeds or another vehicle")
    out = dict(new)
    for part in ("results", "ratios"):
        have = {_key(r) for r in new[part]}
        out[part] = [r for r in old.get(part, []) if _key(r) not in have] + new[part]
    out["wall_s"] = round(float(old.get("wall_s", 0.0)) + float(new["wall_s"]), 1)
    return out


def benchmark(
    args: argparse.Namespace, scenarios: list[str], seeds: list[int], without: tuple[str, ...]
) -> dict[str, Any]:
    comparisons = args.comparison.split(",")
    tunings = args.tuning.split(",")
    cell_list = cells(
        scenarios, args.controllers.split(","), args.paths.split(","), comparisons, tunings
    )
    flights = sorted({_flight_key(c) for c in cell_list})
    jobs = [
        Job(sc, ctrl, path, comp, seed, without, keep_trace=(i == 0), vehicle=args.vehicle,
            tuning=tuning)
        for (sc, ctrl, path, comp, tuning) in flights
        for i, seed in enumerate(seeds)
    ]  # fmt: skip
    sys.stderr.write(
        f"benchmarks.paper: {len(jobs)} flights ({len(flights)} cells x {len(seeds)} held-out "
        f"seeds) on {args.jobs} processes\n"
    )
    done = run_jobs(jobs, args.jobs, args.scheduler)
    per_seed: dict[Cell, list[float]] = {}
    max_per_seed: dict[Cell, list[float]] = {}
    traces: dict[tuple[str, str, str], FlightTrace] = {}
    wall = sim_s = 0.0
    picture_tuning = tunings[-1]  # the tuned flights when there are both
    for job, m, trace, w, s in done:
        key = (job.scenario, job.controller, job.path, job.comparison, job.tuning)
        per_seed.setdefault(key, []).append(float(m["rmse_cm"]))
        max_per_seed.setdefault(key, []).append(float(m["max_cm"]))
        if trace is None or job.tuning != picture_tuning:
            pass
        elif job.comparison == "paper" or key[:3] not in traces:
            traces[key[:3]] = trace  # pictures: as the paper compared, where both exist
        wall, sim_s = wall + w, sim_s + s
    if traces:
        files = write_report(
            list(traces.values()),
            Path(args.out),
            f"benchmarks.paper ({args.vehicle}, {picture_tuning} gains, first held-out seed)",
        )
        sys.stderr.write(f"wrote {len(files)} files to {args.out}/\n")
    results, ratios = tables(cell_list, per_seed, max_per_seed, seeds, args.vehicle)
    for f in boxplots(results, Path(args.out), args.vehicle):
        sys.stderr.write(f"wrote {f}\n")
    return {
        "benchmark": "paper",
        "vehicle": args.vehicle,
        "conditions": conditions_for(args.vehicle),
        "tuned_on": {
            "seed": TUNING_SEED,
            "default": "config/gains/default.toml: chosen by hand on the three scenarios",
            "tuned": f"companion tune ({gains_path(args.vehicle).name}): eight-1.2 and hover "
            "on training seeds",
        },
        "held_out_seeds": seeds,
        "without": list(without),
        "realtime_factor": round(sim_s / wall, 1) if wall > 0 else None,
        "results": results,
        "ratios": ratios,
    }


def budget(
    scenarios: list[str],
    seeds: list[int],
    paths: list[str],
    vehicle: str,
    workers: int,
    scheduler: str | None = None,
    tuning: str = "default",
) -> dict[str, Any]:
    """The paper controller (with ``tuning``'s gains) in the full world, then with each
    effect switched off alone, and with all off: what each effect costs (mean RMSE over
    the seeds)."""
    variants: list[tuple[str, tuple[str, ...]]] = [("all on", ())]
    variants += [(f"without {e}", (e,)) for e in EFFECTS]
    variants.append(("all off", EFFECTS))
    jobs = [
        Job(sc, OURS, path, "paper", seed, off, vehicle=vehicle, tuning=tuning)
        for sc in scenarios
        for path in paths
        for _, off in variants
        for seed in seeds
    ]
    sys.stderr.write(f"benchmarks.paper --budget: {len(jobs)} flights\n")
    done = run_jobs(jobs, workers, scheduler)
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
                        # summary()["mean"] is a float (typed float | int | list[float])
                        "cost_cm": _r(float(full) - float(mean)),  # type: ignore[arg-type]
                    }
                )
    return {
        "benchmark": "paper-budget",
        "vehicle": vehicle,
        "tuning": tuning,
        "seeds": seeds,
        "budget": rows,
    }


if __name__ == "__main__":
    raise SystemExit(main())
