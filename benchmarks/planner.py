"""Planner benchmark: the MPC plans the paper's 1.2 m/s figure-eight for 24 s at 50 Hz.

Run: ``.venv/bin/python -m benchmarks.planner``. Horizon N = 50 (1 s), three axes, the
shipped ``config/planner.toml``. The planner starts hovering at the path's first point
(the paper hovers, then imports the path) and is given only the path's positions.

Each ``MpcPlanner.step`` is timed with ``time.perf_counter_ns`` (reference evaluation,
QP set-up updates, solves, plan construction). Two runs:

* the shipped planner: PIQP runs only on axes whose unconstrained optimum breaks a bound
  (exact, see ``companion.planning.mpc``); its figures are ``median_ms`` / ``p99_ms``;
* ``piqp_every_step``: ``unconstrained_check = false``, PIQP solves all three axes at
  every step (the solver's own cost).

Tracking: the plan sampled at 100 Hz against the reference position, after the first
2 s (the start transient): root-mean-square of the 3-D error and per axis, and the
maximum, in mm (docs/paper.md §6 reporting). Progress goes to stderr; the last stdout
line is the JSON result.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

from companion.config import PlannerParams, load_planner
from companion.planning.mpc import MpcPlanner
from companion.planning.references import FigureEight

TRANSIENT_S = 2.0


def run(params: PlannerParams, speed_m_s: float, seconds: float, label: str) -> dict[str, object]:
    ref = FigureEight(speed_m_s, start_time_s=0.0)
    planner = MpcPlanner(params)
    planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
    planner.set_path(ref)
    dt = params.dt_s
    steps = round(seconds / dt)
    times_ns = np.empty(steps)
    errors = []
    for i in range(steps):
        t = i * dt
        c0 = time.perf_counter_ns()
        plan = planner.step(t)
        times_ns[i] = time.perf_counter_ns() - c0
        if t >= TRANSIENT_S:
            for tt in (t, t + 0.5 * dt):  # a 100 Hz controller samples the 50 Hz plan
                errors.append(plan.sample(tt).p_enu_m - ref.position(tt))
        if i % 250 == 0:
            print(f"[{label}] step {i}/{steps}", file=sys.stderr, flush=True)
    ms = times_ns / 1e6
    err = np.asarray(errors)
    return {
        "steps": steps,
        "median_ms": round(float(np.median(ms)), 4),
        "p99_ms": round(float(np.percentile(ms, 99)), 4),
        "max_ms": round(float(np.max(ms)), 4),
        "qp_solves": planner.qp_solve_count,
        "unconstrained_axes": planner.unconstrained_count,
        "fallbacks": planner.fallback_count,
        "tracking_rms_mm": round(1e3 * float(np.sqrt(np.mean(np.sum(err**2, axis=1)))), 4),
        "tracking_rms_axes_mm": [round(1e3 * float(x), 4) for x in np.sqrt(np.mean(err**2, 0))],
        "tracking_max_mm": round(1e3 * float(np.max(np.linalg.norm(err, axis=1))), 4),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=1.2, help="figure-eight speed V, m/s")
    ap.add_argument("--seconds", type=float, default=24.0, help="flight time, s")
    args = ap.parse_args(argv)
    params = load_planner()
    shipped = run(params, args.speed, args.seconds, "shipped")
    every = run(
        dataclasses.replace(params, unconstrained_check=False), args.speed, args.seconds, "piqp"
    )
    result: dict[str, object] = {
        "benchmark": "planner",
        "solver": "piqp-sparse",
        "axes": 3,
        "horizon_steps": params.horizon_steps,
        "steps": shipped["steps"],
        "median_ms": shipped["median_ms"],
        "p99_ms": shipped["p99_ms"],
        "speed_m_s": args.speed,
    }
    result.update({k: v for k, v in shipped.items() if k not in result})
    result["piqp_every_step"] = {
        k: every[k] for k in ("median_ms", "p99_ms", "max_ms", "qp_solves", "tracking_rms_mm",
                              "tracking_max_mm", "fallbacks")
    }  # fmt: skip
    print(
        f"median {result['median_ms']} ms, p99 {result['p99_ms']} ms (PIQP every step: "
        f"median {every['median_ms']} ms, p99 {every['p99_ms']} ms); tracking RMS "
        f"{result['tracking_rms_mm']} mm",
        file=sys.stderr,
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
