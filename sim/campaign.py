"""Campaigns of lockstep flights: one flight's description (:class:`Flight`), what it
measured (:class:`Outcome`), and one way to fly many of them (:func:`run`) on a local
process pool or on a Dask distributed cluster.

A :class:`Flight` is plain data (picklable, so it crosses to another process or machine):
a scenario, a controller and path, a seed, the vehicle and its conditions, the gains (a
file name or a :class:`companion.config.GainSet` in memory), effects switched off, and a
:class:`Variation` of the world (mass, transport delay, motor lag, PX4's inner-loop gains,
wind, a gust, a stall of the companion) for robustness sweeps and ``companion tune``'s
constraints.

:func:`run` flies a list of them in order of the list:

* ``scheduler=None``: ``workers`` local processes (``concurrent.futures``), or in this
  process when ``workers <= 1``;
* ``scheduler="local"``: a :class:`dask.distributed.LocalCluster` of ``workers``
  single-threaded worker processes (what CI runs);
* ``scheduler="tcp://HOST:8786"``: a lab's cluster (``dask scheduler`` on one machine,
  ``dask worker tcp://HOST:8786 --nthreads 1`` on each, every one with this project
  installed: JSBSim runs one flight per process).

Progress goes to stderr for campaigns longer than a few flights.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar, cast

import numpy as np

from companion.config import GainSet, load_vehicle
from companion.report import FlightTrace
from sim.disturbances import Gust
from sim.lockstep import ControllerStall, FlightSetup, fly
from sim.scenario import Conditions, Scenario, conditions_for, load_conditions, load_scenario

T = TypeVar("T")
R = TypeVar("R")

#: a flight "flew" when it did not diverge, stayed below this tilt and this error
FLEW_MAX_TILT_DEG = 60.0
FLEW_MAX_ERROR_CM = 100.0


@dataclasses.dataclass(frozen=True, slots=True)
class Variation:
    """The world changed from the conditions file, for robustness (defaults: unchanged).

    ``added_delay_s`` is added to the MAVLink link's round trip, half each way (setpoints
    to PX4, IMU to the service; the conditions' ``[link]`` is one way each).
    ``inner_blend``: PX4's rate and attitude gains, 0 PX4's defaults .. 1 the vehicle's
    tuned ``[px4]`` table.
    ``gust_peak_m_s``: a 1 - cos gust across the vehicle (ENU y) of that peak, lasting
    ``gust_duration_s`` from ``gust_t_s``. ``stall_s``: the whole companion stops for that
    long at ``stall_t_s`` while PX4 flies ``stall_omega_frd_rad_s`` (fault row 15)."""

    mass_scale: float = 1.0
    added_delay_s: float = 0.0
    motor_lag_scale: float = 1.0
    inner_blend: float = 1.0
    wind_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_peak_m_s: float = 0.0
    gust_t_s: float = 10.0
    gust_duration_s: float = 2.0
    stall_s: float = 0.0
    stall_t_s: float = 6.0
    stall_omega_frd_rad_s: tuple[float, float, float] = (0.3, 0.0, 0.0)

    def apply(self, cond: Conditions) -> Conditions:
        c = dataclasses.replace(
            cond,
            mass_kg=cond.mass_kg * self.mass_scale,
            motor_time_constant_s=cond.motor_time_constant_s * self.motor_lag_scale,
            link=dataclasses.replace(
                cond.link,
                setpoint_delay_s=cond.link.setpoint_delay_s + 0.5 * self.added_delay_s,
                telemetry_delay_s=cond.link.telemetry_delay_s + 0.5 * self.added_delay_s,
            ),
        )
        d = c.disturbances
        wind = np.asarray(d.steady_wind_enu_m_s, dtype=float) + np.asarray(self.wind_enu_m_s)
        gusts = d.gusts
        if self.gust_peak_m_s:
            peak = np.array([0.0, self.gust_peak_m_s, 0.0])
            gusts = (*gusts, Gust(self.gust_t_s, self.gust_duration_s, peak))
        return dataclasses.replace(
            c, disturbances=dataclasses.replace(d, steady_wind_enu_m_s=wind, gusts=gusts)
        )

    def stall(self) -> ControllerStall | None:
        if self.stall_s <= 0.0:
            return None
        return ControllerStall(self.stall_t_s, self.stall_s, self.stall_omega_frd_rad_s)


@dataclasses.dataclass(frozen=True, slots=True)
class Flight:
    scenario: str
    controller: str
    path: str
    seed: int
    comparison: str = "paper"
    vehicle: str = "quadro_xl"
    #: conditions file; None: the vehicle's own (``conditions/<vehicle>.toml``) if there
    #: is one, else the scenario's
    conditions: str | None = None
    gains: str | GainSet = "default"
    without: tuple[str, ...] = ()
    variation: Variation = Variation()
    #: a shorter flight than the scenario's (its scored window clipped to it)
    duration_s: float | None = None
    keep_trace: bool = False
    physics: str = "jsbsim"


@dataclasses.dataclass(frozen=True, slots=True)
class Outcome:
    flight: Flight
    rmse_cm: float  # inf when the flight diverged
    max_cm: float
    max_tilt_deg: float
    diverged: bool
    wall_s: float
    sim_s: float
    trace: FlightTrace | None = None

    @property
    def flew(self) -> bool:
        return (
            not self.diverged
            and self.max_tilt_deg < FLEW_MAX_TILT_DEG
            and self.max_cm < FLEW_MAX_ERROR_CM
        )


def scenario_for(f: Flight) -> Scenario:
    sc = load_scenario(f.scenario)
    if f.duration_s is not None and f.duration_s < sc.duration_s:
        sc = sc.with_duration(f.duration_s)
    name = conditions_for(f.vehicle, f.conditions, default=sc.conditions.name)
    cond = sc.conditions if name == sc.conditions.name else load_conditions(name)
    cond = cond.with_seed(f.seed)
    if f.without:
        cond = cond.without(f.without, load_vehicle(f.vehicle))
    return dataclasses.replace(sc, conditions=f.variation.apply(cond))


def fly_flight(f: Flight) -> Outcome:
    """Fly one :class:`Flight`; a diverged flight has infinite errors."""
    sc = scenario_for(f)
    setup = FlightSetup(
        f.controller,
        f.path,
        physics=f.physics,
        vehicle=f.vehicle,
        gains=f.gains if isinstance(f.gains, str) else "default",
        gain_set=None if isinstance(f.gains, str) else f.gains,
        comparison=f.comparison,
        inner_blend=f.variation.inner_blend,
    )
    t0 = time.perf_counter()
    try:
        trace = fly(sc, setup, stall=f.variation.stall())
    except FloatingPointError:
        return Outcome(f, math.inf, math.inf, 180.0, True, time.perf_counter() - t0, 0.0)
    m = trace.metrics()
    tilt = trace.extra["tilt_deg"]
    return Outcome(
        f,
        float(cast(float, m["rmse_cm"])),
        float(cast(float, m["max_cm"])),
        float(np.max(tilt)) if len(tilt) else 0.0,
        False,
        time.perf_counter() - t0,
        float(trace.t_s[-1] - trace.t_s[0]),
        trace if f.keep_trace else None,
    )


class Progress:
    """``label: 12/48, 40 s, about 2 min left`` on stderr, at most every ``every_s``."""

    def __init__(self, label: str, total: int, every_s: float = 10.0, quiet: bool = False):
        self.label, self.total, self.every_s = label, total, every_s
        self.quiet = quiet or total < 4
        self.t0 = time.monotonic()
        self.last = -math.inf
        self.done = 0

    def step(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if self.quiet or (now - self.last < self.every_s and self.done < self.total):
            return
        self.last = now
        el = now - self.t0
        left = el / self.done * (self.total - self.done) if self.done else math.nan
        sys.stderr.write(
            f"{self.label}: {self.done}/{self.total} in {el:.0f} s, "
            f"about {left / 60:.1f} min left\n"
        )
        sys.stderr.flush()


def run(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    workers: int = 2,
    scheduler: str | None = None,
    label: str = "campaign",
    quiet: bool = False,
) -> list[R]:
    """``[fn(x) for x in items]``, in parallel (see the module's docstring for where)."""
    progress = Progress(label, len(items), quiet=quiet)
    if scheduler is not None:
        return _run_dask(fn, items, workers, scheduler, progress)
    if workers <= 1 or len(items) <= 1:
        out = []
        for x in items:
            out.append(fn(x))
            progress.step()
        return out
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures: list[Future[R]] = [pool.submit(fn, x) for x in items]
        pending: set[Future[R]] = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            progress.step(len(done))
        return [f.result() for f in futures]


def _run_dask(
    fn: Callable[[T], R], items: Sequence[T], workers: int, scheduler: str, progress: Progress
) -> list[R]:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster: Any = None
    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=max(1, workers),
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            host="127.0.0.1",
        )
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futures = client.map(fn, list(items), pure=False)
        for _ in as_completed(futures):
            progress.step()
        return list(client.gather(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def fly_all(
    flights: Iterable[Flight],
    *,
    workers: int = 2,
    scheduler: str | None = None,
    label: str = "flights",
    quiet: bool = False,
) -> list[Outcome]:
    return run(
        fly_flight, list(flights), workers=workers, scheduler=scheduler, label=label, quiet=quiet
    )
