"""The robustness envelope: how far from the tuned world each controller still flies.

    .venv/bin/python -m benchmarks.envelope [--scenario eight-1.2] [--seeds N]
        [--configs paper/rates,...] [--sweeps mass,delay,...] [--tuning tuned]
        [--vehicle NAME] [--jobs N] [--scheduler tcp://HOST:8786] [--out DIR]
        [--results FILE]

docs/paper.md's claim is robustness; this measures it. Per controller and command path
(``paper/rates``, ``paper/actuators``, ``geometric/rates``, ``geometric/actuators``,
``px4/position``), the scenario (default ``eight-1.2``) is flown on held-out seeds with one
thing changed at a time from the conditions file (:class:`sim.campaign.Variation`):

* ``mass``: the true mass -30 % .. +60 % (the controller is told the same);
* ``delay``: the MAVLink transport delay added to the round trip (half each way), 0 .. 60 ms;
* ``motor``: the true motor time constant 20 .. 100 ms (told: the vehicle file's);
* ``inner``: PX4's rate and attitude gains from PX4's defaults (0) to the tuned ones (1)
  (geometrically, gain by gain; the rates and position paths only);
* ``wind``: a steady wind along east, 0 .. 6 m/s, on top of the turbulence;
* ``gust``: a 1 - cos gust across the path (north) of 0 .. 9 m/s peak, 2 s from t = 10 s.

Each point reports the share of seeds that flew (:attr:`sim.campaign.Outcome.flew`: no
divergence, tilt below 60 deg, error below 1 m) and the mean RMSE of those that did. The
pictures (RMSE against each sweep, and the success rate) go to DIR (default
``reports/envelope``); the results print as JSON on the last line and, with
``--results``, go to that file (``benchmarks/results/envelope.json`` feeds the README's
envelope table).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.paper import HELD_OUT_SEED_BASE, Job
from sim.campaign import Outcome, Variation, fly_flight, run
from sim.scenario import conditions_for, load_conditions

CONFIGS = (
    "paper/rates",
    "paper/actuators",
    "geometric/rates",
    "geometric/actuators",
    "px4/position",
)
#: sweep name -> (label, unit, values)
SWEEPS: dict[str, tuple[str, str, tuple[float, ...]]] = {
    "mass": ("true mass change", "%", (-30.0, -15.0, 0.0, 15.0, 30.0, 45.0, 60.0)),
    "delay": ("added transport delay, round trip", "ms", (0.0, 10.0, 20.0, 30.0, 45.0, 60.0)),
    "motor": ("true motor time constant", "ms", (20.0, 35.0, 50.0, 70.0, 100.0)),
    "inner": ("PX4 inner loop: defaults (0) to tuned (1)", "blend", (0.0, 0.25, 0.5, 0.75, 1.0)),
    "wind": ("steady wind", "m/s", (0.0, 2.0, 4.0, 6.0)),
    "gust": ("gust peak", "m/s", (0.0, 3.0, 6.0, 9.0)),
}


def variation(sweep: str, value: float, motor_tc_s: float) -> Variation:
    if sweep == "mass":
        return Variation(mass_scale=1.0 + value / 100.0)
    if sweep == "delay":
        return Variation(added_delay_s=value / 1000.0)
    if sweep == "motor":
        return Variation(motor_lag_scale=(value / 1000.0) / motor_tc_s)
    if sweep == "inner":
        return Variation(inner_blend=value)
    if sweep == "wind":
        return Variation(wind_enu_m_s=(value, 0.0, 0.0))
    if sweep == "gust":
        return Variation(gust_peak_m_s=value)
    raise ValueError(f"sweep {sweep!r} not in {', '.join(SWEEPS)}")


@dataclasses.dataclass(frozen=True, slots=True)
class Point:
    config: str
    sweep: str
    value: float
    job: Job
    variation: Variation


def fly_point(p: Point) -> Outcome:
    return fly_flight(dataclasses.replace(p.job.flight(), variation=p.variation))


def points(
    configs: list[str],
    sweeps: list[str],
    seeds: list[int],
    scenario: str,
    vehicle: str,
    tuning: str,
) -> list[Point]:
    motor_tc_s = load_conditions(conditions_for(vehicle)).motor_time_constant_s
    out = []
    for cfg in configs:
        ctrl, path = cfg.split("/")
        for sw in sweeps:
            if sw == "inner" and path == "actuators":
                continue  # the actuator path does not fly PX4's rate loop
            for value in SWEEPS[sw][2]:
                for seed in seeds:
                    job = Job(scenario, ctrl, path, "paper", seed, vehicle=vehicle, tuning=tuning)
                    out.append(Point(cfg, sw, value, job, variation(sw, value, motor_tc_s)))
    return out


def summarise(pts: list[Point], outs: list[Outcome]) -> list[dict[str, Any]]:
    by: dict[tuple[str, str, float], list[Outcome]] = {}
    for p, o in zip(pts, outs, strict=True):
        by.setdefault((p.config, p.sweep, p.value), []).append(o)
    rows = []
    for (cfg, sw, value), os_ in by.items():
        flew = [o for o in os_ if o.flew]
        rows.append(
            {
                "config": cfg,
                "sweep": sw,
                "value": value,
                "unit": SWEEPS[sw][1],
                "seeds": len(os_),
                "success": round(len(flew) / len(os_), 3),
                "rmse_cm": round(float(np.mean([o.rmse_cm for o in flew])), 3) if flew else None,
                "max_cm": round(float(max(o.max_cm for o in flew)), 3) if flew else None,
            }
        )
    return rows


def limits(
    rows: list[dict[str, Any]], motor_ms: float = 55.0
) -> dict[str, dict[str, list[float | None]]]:
    """Per config and sweep, the range of values around the nominal one (for ``motor``:
    the point nearest the conditions' ``motor_ms``) over which every seed flew: [lowest,
    highest] (None: not even the nominal point)."""
    out: dict[str, dict[str, list[float | None]]] = {}
    for cfg in dict.fromkeys(r["config"] for r in rows):
        out[cfg] = {}
        for sw in dict.fromkeys(r["sweep"] for r in rows if r["config"] == cfg):
            pts = sorted(
                (r["value"], r["success"]) for r in rows if (r["config"], r["sweep"]) == (cfg, sw)
            )
            nominal = {"mass": 0.0, "delay": 0.0, "inner": 1.0, "wind": 0.0, "gust": 0.0}.get(sw)
            values = [v for v, _ in pts]
            if nominal is None:  # motor: the point nearest the conditions' own
                nominal = values[int(np.argmin([abs(v - motor_ms) for v in values]))]
            i0 = values.index(nominal) if nominal in values else 0
            if pts[i0][1] < 1.0:
                out[cfg][sw] = [None, None]
                continue
            lo = hi = i0
            while lo > 0 and pts[lo - 1][1] == 1.0:
                lo -= 1
            while hi < len(pts) - 1 and pts[hi + 1][1] == 1.0:
                hi += 1
            out[cfg][sw] = [values[lo], values[hi]]
    return out


def pictures(rows: list[dict[str, Any]], out: Path, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sweeps = list(dict.fromkeys(r["sweep"] for r in rows))
    configs = list(dict.fromkeys(r["config"] for r in rows))
    fig, axes = plt.subplots(2, len(sweeps), figsize=(3.2 * len(sweeps), 6.0), squeeze=False)
    for j, sw in enumerate(sweeps):
        label, unit, _ = SWEEPS[sw]
        for cfg in configs:
            pts = sorted(
                (r["value"], r["rmse_cm"], r["success"])
                for r in rows
                if (r["config"], r["sweep"]) == (cfg, sw)
            )
            if not pts:
                continue
            x = [p[0] for p in pts]
            y = [p[1] if p[1] is not None else math.nan for p in pts]
            axes[0][j].plot(x, y, marker="o", label=cfg)
            axes[1][j].plot(x, [100 * p[2] for p in pts], marker="o", label=cfg)
        axes[0][j].set_yscale("log")
        axes[0][j].set_title(label, fontsize=9)
        axes[1][j].set_xlabel(unit)
        axes[1][j].set_ylim(-5, 105)
    axes[0][0].set_ylabel("mean RMSE of the flights that flew (cm)")
    axes[1][0].set_ylabel("seeds that flew (%)")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "envelope.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="eight-1.2")
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--sweeps", default=",".join(SWEEPS))
    ap.add_argument("--seeds", type=int, default=3, help="held-out seeds per point")
    ap.add_argument("--tuning", default="tuned", choices=("default", "tuned"))
    ap.add_argument("--vehicle", default="quadro_xl")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scheduler", help="a Dask scheduler (tcp://HOST:8786, or 'local')")
    ap.add_argument("--out", default="reports/envelope")
    ap.add_argument("--results", help="also write the JSON to this file")
    args = ap.parse_args(argv)
    configs = args.configs.split(",")
    sweeps = args.sweeps.split(",")
    bad = [c for c in configs if c not in CONFIGS] + [s for s in sweeps if s not in SWEEPS]
    if bad:
        ap.error(f"unknown {bad}; configs {', '.join(CONFIGS)}; sweeps {', '.join(SWEEPS)}")
    seeds = [HELD_OUT_SEED_BASE + k for k in range(args.seeds)]
    pts = points(configs, sweeps, seeds, args.scenario, args.vehicle, args.tuning)
    sys.stderr.write(f"benchmarks.envelope: {len(pts)} flights on {args.jobs} processes\n")
    t0 = time.perf_counter()
    outs = run(fly_point, pts, workers=args.jobs, scheduler=args.scheduler, label="envelope")
    rows = summarise(pts, outs)
    files = pictures(
        rows,
        Path(args.out),
        f"benchmarks.envelope: {args.vehicle} {args.scenario}, {args.tuning} gains, "
        f"{len(seeds)} held-out seeds per point",
    )
    sys.stderr.write(f"wrote {', '.join(str(f) for f in files)}\n")
    result = {
        "benchmark": "envelope",
        "scenario": args.scenario,
        "vehicle": args.vehicle,
        "tuning": args.tuning,
        "held_out_seeds": seeds,
        "limits": limits(
            rows, 1000.0 * load_conditions(conditions_for(args.vehicle)).motor_time_constant_s
        ),
        "points": rows,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    if args.results:
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
