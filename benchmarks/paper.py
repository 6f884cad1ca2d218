"""The paper's experiments (PAPER.md section IV) reproduced in the lockstep simulator.

    .venv/bin/python -m benchmarks.paper [--out DIR] [--scenarios hover,eight-1.2,...]
                                         [--controllers paper,geometric,px4] [--jobs N]

Flies every scenario (``config/scenarios/*.toml``) with each controller (``paper``,
``geometric``) on each command path (``rates``, ``actuators``), plus the user's
alternative ``px4`` (position setpoints into PX4's cascade), all under the same
conditions (true 1.588 kg flown with 1.5 kg told, inertia told 10 % low, CG 1 cm off,
120 Hz mocap with 1 mm / 0.3 deg noise and 8 ms latency, 50 ms motors, light turbulence,
one seed). Shows a progress bar per flight on stderr, writes pictures and a Markdown table
to DIR (default ``reports/paper``) and prints the results as JSON on its last line.

RMSE is the root-mean-square 3-D position error against the scenario's reference over the
scored window (PAPER-NOTES.md §6; hover scored after the first 5 s).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from companion.report import FlightTrace, write_report
from sim.lockstep import PATHS, FlightSetup, fly
from sim.scenario import load_scenario

DEFAULT_SCENARIOS = ("hover", "eight-1.2", "eight-1.5")


def _bar(label: str) -> object:
    width = 30

    def show(fraction: float) -> None:
        filled = round(width * fraction)
        sys.stderr.write(
            f"\r  {label:<34} [{'#' * filled}{'.' * (width - filled)}] {fraction:4.0%}"
        )
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


def _fly_one(args: tuple[str, str, str, str, bool]) -> tuple[FlightTrace, float, float]:
    scenario_name, controller, path, physics, show_progress = args
    scenario = load_scenario(scenario_name)
    label = f"{scenario_name} {controller}/{path}"
    t0 = time.perf_counter()
    trace = fly(
        scenario,
        FlightSetup(controller=controller, path=path, physics=physics),
        progress=_bar(label) if show_progress else None,  # type: ignore[arg-type]
    )
    wall = time.perf_counter() - t0
    if not show_progress:
        m = trace.metrics()
        sys.stderr.write(f"  {label:<34} done in {wall:5.1f} s, RMSE {m['rmse_cm']:.2f} cm\n")
    return trace, wall, float(trace.t_s[-1] - trace.t_s[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", default="reports/paper", help="folder for pictures and table")
    ap.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS))
    ap.add_argument("--controllers", default="paper,geometric,px4")
    ap.add_argument("--paths", default=",".join(PATHS))
    ap.add_argument("--physics", default="jsbsim", choices=("jsbsim", "ideal"))
    ap.add_argument("--jobs", type=int, default=1, help="flights in parallel (processes)")
    args = ap.parse_args(argv)

    jobs = []
    for sc in args.scenarios.split(","):
        for ctrl in args.controllers.split(","):
            paths = ["position"] if ctrl == "px4" else args.paths.split(",")
            for path in paths:
                jobs.append((sc, ctrl, path, args.physics, args.jobs == 1))
    sys.stderr.write(f"benchmarks.paper: {len(jobs)} flights ({args.physics} physics)\n")
    t0 = time.perf_counter()
    if args.jobs == 1:
        done = [_fly_one(j) for j in jobs]
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            done = list(pool.map(_fly_one, jobs))
    wall = time.perf_counter() - t0
    traces = [d[0] for d in done]
    sim_s = sum(d[2] for d in done)
    cpu_s = sum(d[1] for d in done)
    out = Path(args.out)
    files = write_report(traces, out, "benchmarks.paper")
    sys.stderr.write(f"wrote {len(files)} files to {out}/ in {wall:.1f} s\n")
    results = [
        {"scenario": tr.scenario, "controller": tr.controller, "path": tr.path, **tr.metrics()}
        for tr in traces
    ]
    print(
        json.dumps(
            {
                "benchmark": "paper",
                "physics": args.physics,
                "realtime_factor": round(sim_s / cpu_s, 1),
                "results": results,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
