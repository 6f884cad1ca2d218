"""``companion tune``: the command of the gain search (:mod:`sim.tune`), with the tuner in
``sim``. The ``companion`` CLI finds it through the entry-point group ``companion.commands``
(``pyproject.toml``), so ``companion`` itself never imports the simulator, which an onboard
install does not have. Light to import: the simulator loads when the command runs, after
:func:`companion.cli.common.require_extra` found the ``[sim]`` and ``[bench]`` extras (JSBSim,
CMA-ES, Dask); without them the command names them and exits 78.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from companion.cli.common import (
    EXIT_CONFIG,
    EXIT_OK,
    EXIT_REJECTED,
    EXIT_USAGE,
    Subcommands,
    require_extra,
)


def cmd_tune(args: argparse.Namespace) -> int:
    """``companion tune``: the gains of a vehicle, searched in the lockstep simulator
    (:mod:`sim.tune`); the PX4 inner loop first when asked or missing."""
    require_extra("tune", "sim", "bench")
    from companion.config import load_vehicle
    from companion.section import ConfigError
    from sim import tune

    try:
        told = load_vehicle(args.vehicle)
        controllers = [c for c in args.controller.split(",") if c]
        paths = [p for p in args.paths.split(",") if p]
        if not set(paths) <= {"rates", "actuators"} or not paths:
            raise ValueError(f"--paths {args.paths!r}: rates and/or actuators")
        for c in controllers:
            tune.space(c, paths[0])
    except ConfigError as exc:
        print(f"companion tune: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except (ValueError, FileNotFoundError) as exc:
        print(f"companion tune: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out: dict[str, Any] = {"vehicle": told.name}
    if args.inner or not told.px4_params:
        from sim import autotune as at
        from sim.autopilot.rate_control import load_rate_control_params
        from sim.scenario import conditions_for, load_conditions

        cond = load_conditions(conditions_for(told.name, args.conditions))
        result = at.autotune(told, cond, load_rate_control_params(), seed=0)
        out["inner_loop"] = at.report(result, conditions=cond.name)
        if not result.accepted():
            print("companion tune: PX4 would not accept the inner loop's gains", file=sys.stderr)
            print(json.dumps(out))
            return EXIT_REJECTED
        written_to = at.write_vehicle_gains(args.vehicle, result, conditions=cond.name)
        print(
            f"companion tune: wrote the PX4 inner loop's gains to {written_to} [px4]",
            file=sys.stderr,
        )
    base = args.gains or (
        tune.gains_path(told.name) if tune.gains_path(told.name).exists() else "default"
    )
    results = []
    searches = [(c, p) for c in controllers for p in (["position"] if c == "px4" else paths)]
    for ctrl, path in searches:
        results.append(
            tune.tune(
                ctrl,
                vehicle=args.vehicle,
                path=path,
                budget=args.budget,
                gains=base,
                conditions=args.conditions,
                training_seeds=args.training_seeds,
                workers=args.jobs,
                scheduler=args.scheduler,
            )
        )
    out["results"] = [{k: v for k, v in r.items() if k != "history"} for r in results]
    if args.history:
        Path(args.history).write_text(json.dumps(results, indent=1) + "\n")
    if args.write:
        written = tune.write_gains(told.name, results, base, Path(args.out) if args.out else None)
        out["written"] = str(written)
        print(f"companion tune: wrote {written}", file=sys.stderr)
    print(json.dumps(out))
    return EXIT_OK if all(r["tuned"]["feasible"] for r in results) else EXIT_REJECTED


def register(sub: Subcommands) -> None:
    """``tune``'s parser (the entry point ``companion.commands: tune``)."""
    p = sub.add_parser(
        "tune",
        help="tune a vehicle's gains in the simulator",
        description="Search a controller's gains in the lockstep simulator on training "
        "seeds and scenarios (CMA-ES; objective: tracking RMSE; constraints: the gains "
        "still fly with +-30 %% mass, +20 ms delay, 1.5x motor lag, PX4's default rate "
        "gains and a 0.35 s companion stall), every controller with the same budget. "
        "Runs PX4's autotuner method for the vehicle's inner loop first when its file has "
        "no [px4] table (or with --inner). Prints the result as JSON on its last line.\n\n"
        "exit codes: 0 tuned; 1 a controller found no gains meeting every constraint, or "
        "PX4's checks refused the inner loop; 64 usage; 78 configuration error, or the "
        "[sim,bench] extras are not installed",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--vehicle", required=True, help="config/vehicles/<name>.toml or a path")
    p.add_argument("--controller", default="paper", help="paper, geometric, px4 (comma list)")
    p.add_argument("--budget", type=int, default=48, help="candidate gain sets per search")
    p.add_argument("--paths", default="rates,actuators", help="command paths, each its own search")
    p.add_argument("--conditions", help="the world (default: conditions/<vehicle>.toml or paper)")
    p.add_argument("--gains", help="start from this gain file (default: the vehicle's, or default)")
    p.add_argument("--training-seeds", type=int, default=1, help="seeds per training flight")
    p.add_argument("--inner", action="store_true", help="autotune PX4's inner loop first")
    p.add_argument("--jobs", type=int, default=2, help="local processes")
    p.add_argument("--scheduler", help="a Dask scheduler (tcp://HOST:8786, or 'local')")
    p.add_argument("--history", help="write every candidate's result to this JSON file")
    p.add_argument("--write", action="store_true", help="write config/gains/<vehicle>.toml")
    p.add_argument("--out", help="with --write: this file instead")
    p.set_defaults(fn=cmd_tune)
