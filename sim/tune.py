"""``companion tune``: a controller's gains searched in the lockstep simulator, the same
way and with the same budget for every controller.

    companion tune --vehicle NAME [--controller paper,geometric,px4] [--budget N]
        [--paths rates,actuators] [--conditions NAME] [--inner] [--jobs N]
        [--scheduler tcp://HOST:8786] [--write]

**What is searched.** Per controller and command path (each path its own search and its
own gains: the rates path's go to the gain file's ``[paper]`` / ``[geometric]`` table, the
actuator path's to ``[paper_actuators]`` / ``[geometric_actuators]``), a handful of gains
(:data:`SPACES`), each on a log scale between PX4's or a safe range's bounds, one value
for all three axes as the shipped files have: the paper controller's ``k0``, ``k``,
``kb``, ``k_rot`` (and ``k_omega`` on the actuator path); Lee's ``kx``, ``kv``, ``k_rot``
(``kR``, ``kOmega``); PX4's position cascade's ``MPC_XY_P``, ``MPC_XY_VEL_P/I/D_ACC``, ``MPC_Z_P``,
``MPC_Z_VEL_P/I_ACC`` inside PX4's parameter ranges
(:data:`companion.config.PX4_CASCADE_RANGES`).

**Optimiser.** CMA-ES (the ``cma`` package, Hansen's reference implementation) on the
gains' positions in their log ranges ([0, 1] per gain, bounded), from the current gains
with a step of 0.15 of each range, :data:`POPULATION` candidates per generation (flown in
parallel), until ``--budget`` candidates were flown. The current gains are the first
candidate, so the result is never worse than them on the objective: those of the gain
file the command starts from (``--gains``; default the vehicle's ``config/gains/<vehicle>.toml``
as it was when the command started, else ``config/gains/default.toml``; on the actuator
path that file's actuator table, else its rates tables).

**Objective** (lower is better): the mean RMSE (cm, the benchmark's scoring) over the
*training* flights: ``eight-1.2`` and the first :data:`HOVER_S` s of ``hover`` on the
path, on the training seeds (the conditions file's own seed and the next ones;
``benchmarks.paper`` scores on seeds 1000+ and also on ``eight-1.5``, which no tuning
flies), plus :data:`PENALTY_CM` for every *constraint* flight that did not fly
(:attr:`sim.campaign.Outcome.flew`: no divergence, tilt below 60 deg, error below 1 m).

**Constraints** (the tuned set must still fly these, first training seed): the first
:data:`HOVER_S` s of ``hover`` (a 0.76 m step from rest, where unstable gain sets flip,
then the hover) with the true mass 30 % lower and 30 % higher, with 20 ms more transport
delay (round trip, half each way), with 1.5x the motor time constant, and on the rates
path with PX4's default rate gains in place of the tuned ones; on the rates path a 0.35 s
stall of the whole companion while PX4 flies 0.3 rad/s of roll (fault row 15,
:class:`sim.lockstep.ControllerStall`). PX4's cascade has no companion to stall. The
step, not the figure-eight: "still flies" asks for stability, which a vehicle 30 %
heavier may keep without the thrust to follow the eight (the x500, thrust-to-weight 1.7,
is at 1.17 with +30 % mass and the paper world's weaker rotors); how each controller
tracks the eight under these changes is ``benchmarks.envelope``'s measure.

**The inner loop.** With ``--inner`` (or when the vehicle file has no ``[px4]`` table)
PX4's attitude autotuner method (:mod:`sim.autotune`) first writes the vehicle's PX4
rate gains, inside PX4's ranges; the search then flies them.

The result prints as JSON on the last line; ``--write`` stores the tuned gains in
``config/gains/<vehicle>.toml`` (the controllers not tuned keep that file's values, or
``default.toml``'s).
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import CONFIG_DIR, GainSet, load_gains, load_vehicle
from sim.campaign import Flight, Outcome, Variation, fly_flight, run
from sim.scenario import conditions_for, load_conditions

#: candidates per CMA-ES generation, the same for every controller (equal budgets)
POPULATION = 8
#: each gain's initial step, as a fraction of its log range
SIGMA0 = 0.15
#: added to the objective for each constraint flight that did not fly (cm)
PENALTY_CM = 100.0
#: the training and constraint hovers' length (s)
HOVER_S = 12.0
TRAINING_SCENARIOS = ("eight-1.2", "hover")
STALL = Variation(stall_s=0.35, stall_t_s=6.0, stall_omega_frd_rad_s=(0.3, 0.0, 0.0))
STRESSES: tuple[tuple[str, Variation], ...] = (
    ("mass -30 %", Variation(mass_scale=0.7)),
    ("mass +30 %", Variation(mass_scale=1.3)),
    ("delay +20 ms", Variation(added_delay_s=0.020)),
    ("motor lag x1.5", Variation(motor_lag_scale=1.5)),
    ("PX4 default rate gains", Variation(inner_blend=0.0)),
)


@dataclasses.dataclass(frozen=True, slots=True)
class Gain:
    name: str
    lo: float
    hi: float
    actuators_only: bool = False


#: what ``companion tune`` searches, per controller (log scale between lo and hi)
SPACES: dict[str, tuple[Gain, ...]] = {
    "paper": (
        Gain("k0", 0.3, 10.0),
        Gain("k", 0.5, 25.0),
        Gain("kb", 0.5, 40.0),
        Gain("k_rot", 1.0, 15.0),
        Gain("k_omega", 2.0, 40.0, actuators_only=True),
    ),
    "geometric": (
        Gain("kx", 2.0, 150.0),
        Gain("kv", 1.0, 30.0),
        Gain("k_rot", 1.0, 15.0),
        Gain("kR", 5.0, 500.0, actuators_only=True),
        Gain("kOmega", 2.0, 50.0, actuators_only=True),
    ),
    # PX4's ranges (companion.config.PX4_CASCADE_RANGES), a positive floor for the log
    # scale where PX4 allows 0
    "px4": (
        Gain("MPC_XY_P", 0.1, 2.0),
        Gain("MPC_XY_VEL_P_ACC", 1.2, 5.0),
        Gain("MPC_XY_VEL_I_ACC", 0.05, 60.0),
        Gain("MPC_XY_VEL_D_ACC", 0.1, 2.0),
        Gain("MPC_Z_P", 0.1, 1.5),
        Gain("MPC_Z_VEL_P_ACC", 2.0, 15.0),
        Gain("MPC_Z_VEL_I_ACC", 0.2, 3.0),
    ),
}
#: PX4's defaults of the cascade's gains (mc_pos_control's gain parameters, v1.15)
PX4_CASCADE_DEFAULTS = {
    "MPC_XY_P": 0.95,
    "MPC_XY_VEL_P_ACC": 1.8,
    "MPC_XY_VEL_I_ACC": 0.4,
    "MPC_XY_VEL_D_ACC": 0.2,
    "MPC_Z_P": 1.0,
    "MPC_Z_VEL_P_ACC": 4.0,
    "MPC_Z_VEL_I_ACC": 2.0,
}


def space(controller: str, path: str) -> tuple[Gain, ...]:
    """The gains searched for ``controller`` on ``path`` ("position" for px4)."""
    if controller not in SPACES:
        raise ValueError(f"controller {controller!r} not in {', '.join(SPACES)}")
    if path not in ("rates", "actuators", "position"):
        raise ValueError(f"path {path!r}: rates or actuators")
    acts = path == "actuators"
    return tuple(g for g in SPACES[controller] if acts or not g.actuators_only)


def current_values(
    gains: GainSet, controller: str, names: Sequence[str], path: str = "rates"
) -> dict[str, float]:
    """The gains' present values on ``path`` (the first axis where they are per axis)."""
    if controller == "px4":
        have = dict(gains.px4_cascade)
        return {n: float(have.get(n, PX4_CASCADE_DEFAULTS[n])) for n in names}
    on_path = gains.for_path(path)
    section = on_path.paper if controller == "paper" else on_path.geometric
    out = {}
    for n in names:
        v = np.asarray(getattr(section, n), dtype=float)
        out[n] = float(v.flat[0])
    return out


def with_values(
    gains: GainSet, controller: str, values: dict[str, float], path: str = "rates"
) -> GainSet:
    """``gains`` with one controller's ``values`` set on ``path`` (the same on all axes):
    the base table for the rates path, the actuator path's own table for that path."""
    if controller == "px4":
        merged = dict(gains.px4_cascade)
        merged.update(values)
        return dataclasses.replace(gains, px4_cascade=tuple(sorted(merged.items())))
    on_path = gains.for_path(path)
    section = on_path.paper if controller == "paper" else on_path.geometric
    changes: dict[str, Any] = {}
    for n, v in values.items():
        old = getattr(section, n)
        changes[n] = np.full(3, float(v)) if np.ndim(old) else float(v)
    new = dataclasses.replace(section, **changes)
    field = controller if path != "actuators" else f"{controller}_actuators"
    by_field: dict[str, Any] = {field: new}
    return dataclasses.replace(gains, **by_field)


def to_unit(g: Gain, value: float) -> float:
    v = min(max(value, g.lo), g.hi)
    return math.log(v / g.lo) / math.log(g.hi / g.lo)


def from_unit(g: Gain, u: float) -> float:
    u = min(max(float(u), 0.0), 1.0)
    return float(g.lo * (g.hi / g.lo) ** u)


@dataclasses.dataclass(frozen=True, slots=True)
class Task:
    """One candidate's flights: what a pool or a Dask worker runs."""

    index: int
    flights: tuple[Flight, ...]
    n_training: int  # the first n are the objective's; the rest are constraints
    names: tuple[str, ...]  # the constraint flights' names


@dataclasses.dataclass(frozen=True, slots=True)
class Score:
    index: int
    objective_cm: float  # with the penalties
    rmse_cm: float  # the training flights' mean RMSE
    failed: tuple[str, ...]  # the constraints (or training flights) that did not fly


def candidate_flights(
    controller: str,
    path: str,
    gains: GainSet,
    vehicle: str,
    conditions: str | None,
    seeds: Sequence[int],
) -> tuple[tuple[Flight, ...], int, tuple[str, ...]]:
    """One candidate's training flights, then its constraint flights and their names, on
    ``path`` ("position" for PX4's cascade)."""

    def mk(sc: str, seed: int, dur: float | None, var: Variation) -> Flight:
        return Flight(
            sc,
            controller,
            path,
            seed,
            vehicle=vehicle,
            conditions=conditions,
            gains=gains,
            duration_s=dur,
            variation=var,
        )

    train = [
        mk(sc, seed, HOVER_S if sc == "hover" else None, Variation())
        for seed in seeds
        for sc in TRAINING_SCENARIOS
    ]
    cons: list[Flight] = []
    names: list[str] = []
    for name, var in STRESSES:
        if var.inner_blend != 1.0 and path == "actuators":
            continue  # PX4's rate loop does not fly the actuator path
        cons.append(mk("hover", seeds[0], HOVER_S, var))
        names.append(f"{path}: {name}")
    if path == "rates":
        cons.append(mk("hover", seeds[0], HOVER_S, STALL))
        names.append(f"{path}: stall 0.35 s at 0.3 rad/s")
    return (*train, *cons), len(train), tuple(names)


def score_task(task: Task) -> Score:
    outs: list[Outcome] = []
    for i, f in enumerate(task.flights):
        o = fly_flight(f)
        outs.append(o)
        if i < task.n_training and not o.flew:
            break  # a training flight that does not fly: the rest would not rescue it
    train = outs[: task.n_training]
    failed = [f"training {o.flight.scenario}/{o.flight.path}" for o in train if not o.flew]
    if failed or len(train) < task.n_training:
        return Score(task.index, 10 * PENALTY_CM * (1 + len(failed)), math.inf, tuple(failed))
    rmse = float(np.mean([o.rmse_cm for o in train]))
    cons = outs[task.n_training :]
    failed = [name for name, o in zip(task.names, cons, strict=True) if not o.flew]
    return Score(task.index, rmse + PENALTY_CM * len(failed), rmse, tuple(failed))


def tune(
    controller: str,
    *,
    vehicle: str,
    path: str = "rates",
    budget: int = 48,
    gains: str | Path = "default",
    conditions: str | None = None,
    training_seeds: int = 1,
    workers: int = 2,
    scheduler: str | None = None,
    seed: int = 1,
) -> dict[str, Any]:
    """Search ``controller``'s gains (see the module docstring); return the result."""
    import cma

    told = load_vehicle(vehicle)
    cond_name = conditions_for(told.name, conditions)
    cond = load_conditions(cond_name)
    cond.true_vehicle(told)  # the conditions describe this vehicle (or raise)
    start = load_gains(gains)
    path = "position" if controller == "px4" else path
    dims = space(controller, path)
    names = [g.name for g in dims]
    x0_values = current_values(start, controller, names, path)
    x0 = [to_unit(g, x0_values[g.name]) for g in dims]
    seeds = [cond.seed + k for k in range(training_seeds)]
    es = cma.CMAEvolutionStrategy(
        x0,
        SIGMA0,
        {
            "bounds": [0.0, 1.0],
            "popsize": POPULATION,
            "seed": seed,
            "verbose": -9,
            "maxfevals": budget,
        },
    )
    history: list[dict[str, Any]] = []
    best: tuple[float, dict[str, float], Score] | None = None
    evaluated = 0
    generation = 0
    t0 = time.perf_counter()
    while evaluated < budget:
        xs = es.ask()
        if generation == 0:
            xs[0] = np.asarray(x0, dtype=float)  # the current gains are a candidate
        xs = xs[: budget - evaluated]
        values = [{g.name: from_unit(g, u) for g, u in zip(dims, x, strict=True)} for x in xs]
        tasks = []
        for i, v in enumerate(values):
            fl, n_train, cnames = candidate_flights(
                controller, path, with_values(start, controller, v, path), vehicle, cond_name, seeds
            )
            tasks.append(Task(evaluated + i, fl, n_train, cnames))
        scores = run(
            score_task,
            tasks,
            workers=workers,
            scheduler=scheduler,
            label=f"tune {controller}/{path} generation {generation}",
        )
        for v, s in zip(values, scores, strict=True):
            history.append(
                {
                    "candidate": s.index,
                    "generation": generation,
                    "gains": {k: round(x, 4) for k, x in v.items()},
                    "objective_cm": round(s.objective_cm, 4),
                    "rmse_cm": round(s.rmse_cm, 4) if math.isfinite(s.rmse_cm) else None,
                    "failed": list(s.failed),
                }
            )
            if best is None or s.objective_cm < best[0]:
                best = (s.objective_cm, v, s)
        if len(xs) == POPULATION:
            es.tell(xs, [s.objective_cm for s in scores])
        evaluated += len(xs)
        generation += 1
        assert best is not None
        sys.stderr.write(
            f"tune {controller}/{path}: {evaluated}/{budget} candidates, best {best[0]:.3f} cm "
            f"({', '.join(f'{k} {x:.3g}' for k, x in best[1].items())})\n"
        )
    assert best is not None
    first = history[0]
    return {
        "tune": controller,
        "vehicle": told.name,
        "conditions": cond_name,
        "path": path,
        "optimiser": f"CMA-ES (cma {cma.__version__}), population {POPULATION}, "
        f"sigma0 {SIGMA0} of each log range, seed {seed}",
        "budget": budget,
        "training": {
            "scenarios": list(TRAINING_SCENARIOS),
            "seeds": seeds,
            "hover_s": HOVER_S,
        },
        "constraints": [n for n, _ in STRESSES] + ["stall 0.35 s at 0.3 rad/s (rates)"],
        "start": {"gains": first["gains"], "objective_cm": first["objective_cm"],
                  "rmse_cm": first["rmse_cm"], "failed": first["failed"]},
        "tuned": {
            "gains": {k: round(x, 4) for k, x in best[1].items()},
            "objective_cm": round(best[0], 4),
            "rmse_cm": round(best[2].rmse_cm, 4) if math.isfinite(best[2].rmse_cm) else None,
            "failed": list(best[2].failed),
            "feasible": not best[2].failed,
        },
        "wall_s": round(time.perf_counter() - t0, 1),
        "history": history,
    }  # fmt: skip


def gains_path(vehicle: str) -> Path:
    return CONFIG_DIR / "gains" / f"{Path(vehicle).stem}.toml"


def write_gains(
    vehicle: str, results: Sequence[dict[str, Any]], base: str | Path, out: Path | None = None
) -> Path:
    """Write ``out`` (default ``config/gains/<vehicle>.toml``): ``base``'s gains with each
    tuned controller's feasible result applied, and a header saying how they were found."""
    import tomli_w

    gains = load_gains(base)
    path = out or gains_path(vehicle)
    lines = [
        f"# {Path(vehicle).stem}: gains written by `companion tune` "
        f"({datetime.date.today().isoformat()}); the searches not listed keep "
        "config/gains/default.toml's.",
        "# Searched in the lockstep simulator (sim/tune.py: objective, constraints, optimiser).",
    ]
    redone = {(r["tune"], r["path"]) for r in results}
    base_path = Path(base) if Path(base).suffix == ".toml" else gains_path(str(base))
    if base_path.exists():  # the earlier searches' lines of the file tuned further
        for line in base_path.read_text().splitlines():
            m = re.match(r"^# (\w+) \((\w+)\): ", line)
            if m and (m.group(1), m.group(2)) not in redone:
                lines.append(line)
    for r in results:
        t = r["tuned"]
        if not t["feasible"]:
            lines.append(
                f"# {r['tune']} ({r['path']}): no candidate met every constraint; not written"
            )
            continue
        gains = with_values(gains, r["tune"], t["gains"], r["path"])
        lines.append(
            f"# {r['tune']} ({r['path']}): {r['budget']} candidates, "
            f"training RMSE {_cm(r['start']['rmse_cm'])} -> {_cm(t['rmse_cm'])} "
            f"(constraints failed at the start: {len(r['start']['failed'])}), {r['optimiser']}"
        )
    doc = {
        "paper": _section_dict(gains.paper),
        "geometric": {**_section_dict(gains.geometric), "matched": False},
    }
    if gains.px4_cascade:
        doc["px4_cascade"] = dict(gains.px4_cascade)
    for name, own, base_section in (
        ("paper_actuators", gains.paper_actuators, gains.paper),
        ("geometric_actuators", gains.geometric_actuators, gains.geometric),
    ):
        if own is not None:  # only the keys that differ from the rates path's
            b = _section_dict(base_section)
            doc[name] = {k: v for k, v in _section_dict(own).items() if b.get(k) != v}
    path.write_text("\n".join(lines) + "\n" + tomli_w.dumps(doc))
    load_gains(path)  # what was written loads
    return path


def _cm(x: float | None) -> str:
    return "did not fly" if x is None else f"{x} cm"


def _section_dict(section: Any) -> dict[str, Any]:
    """A gains section as its TOML keys (``companion.params`` names, file units)."""
    from companion.params import to_file_dict

    return to_file_dict(section)
