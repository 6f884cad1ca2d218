"""Seeded, deterministic disturbances for the simulator (issue "Simulator" item 4).

A :class:`Disturbances` schedule is built from a :class:`DisturbanceConfig` (code or a
scenario's ``[disturbances]`` TOML table) and a seed; the lockstep loop calls
:meth:`Disturbances.update` with the current time before each physics step, and it writes
the disturbances into any model implementing :class:`DisturbanceTarget`
(:class:`sim.fdm.JsbsimModel` does):

* steady wind, scheduled gusts (``1 - cos`` shape) and turbulence, all as the air velocity
  over the ground (world ENU, m/s). They act on the vehicle **only through its drag**
  (``TrueVehicle.body_drag_N_s_m``, ``rotor_drag_N_s_m``): with zero drag, wind does nothing.
  The turbulence is a first-order Gauss-Markov (Ornstein-Uhlenbeck) process per axis in
  *time*, with standard deviation ``sigma`` and correlation time ``tau``, discretised
  exactly (``x' = a x + sigma sqrt(1 - a^2) n``, ``a = exp(-dt / tau)``), so unlike JSBSim's
  Dryden model (which is driven by airspeed and freezes at hover, docs/facts.md) it acts at hover.
  It is the time-domain analogue of a Dryden spectrum with ``tau = L / V`` (Dryden's scale
  length over the mean wind).
* a coloured-noise external force of the same kind (world ENU, N), which needs no drag,
  plus scheduled pushes (constant forces over a time window);
* run-time payload changes (point masses: mass and CG change) and per-motor efficiency
  changes (thrust and torque scale, e.g. a damaged propeller).

Determinism: every random stream comes from ``numpy.random.default_rng((seed, k))`` with a
fixed ``k`` per stream, so the same seed and the same sequence of ``update`` times give
the same disturbances, and switching one stream on or off leaves the others unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.frames import Vec3
from companion.params import integer, load, load_each, real, settings, vector
from companion.section import Section

_STREAM_WIND = 1
_STREAM_FORCE = 2


class DisturbanceTarget(Protocol):
    """What a physics model offers so disturbances can be applied to it."""

    def set_wind_enu_m_s(self, wind_enu_m_s: Vec3) -> None: ...

    def set_external_force_enu_N(self, force_enu_N: Vec3) -> None: ...

    def set_payload(self, mass_kg: float, position_flu_m: Vec3, *, slot: int = 0) -> None: ...

    def set_motor_efficiency(self, motor_number: int, efficiency: float) -> None: ...


@dataclass(frozen=True, slots=True)
class GaussMarkov:
    """Per-axis first-order Gauss-Markov process: stationary std ``sigma`` (world ENU),
    correlation time ``correlation_time_s``."""

    sigma: np.ndarray  # (3,), m/s for wind, N for force
    correlation_time_s: float


@settings
class _TurbulenceTable:
    """``[disturbances.turbulence]``: wind, acts through the drag."""

    sigma_m_s: np.ndarray = vector(0.0, 10.0, "m/s")
    correlation_time_s: float = real(0.0, 100.0, "s", lo_open=True)


@settings
class _ForceNoiseTable:
    """``[disturbances.force_noise]``: external force, needs no drag."""

    sigma_N: np.ndarray = vector(0.0, 100.0, "N")
    correlation_time_s: float = real(0.0, 100.0, "s", lo_open=True)


@settings
class Gust:
    """``1 - cos`` gust: wind ``peak (1 - cos(2 pi (t - start) / duration)) / 2`` in the window."""

    start_s: float = real(0.0, 1e6, "s")
    duration_s: float = real(0.0, 1e3, "s", lo_open=True)
    peak_enu_m_s: np.ndarray = vector(-30.0, 30.0, "m/s")


@settings
class Push:
    """Constant external force (world ENU, N) for ``start_s <= t < start_s + duration_s``."""

    start_s: float = real(0.0, 1e6, "s")
    duration_s: float = real(0.0, 1e6, "s", lo_open=True)
    force_enu_N: np.ndarray = vector(-100.0, 100.0, "N")


@settings
class PayloadChange:
    """At ``t_s``, set payload ``slot`` to ``mass_kg`` at ``position_flu_m`` (body FLU from
    the geometric centre); ``mass_kg = 0`` removes it."""

    t_s: float = real(0.0, 1e6, "s")
    mass_kg: float = real(0.0, 20.0, "kg")
    position_flu_m: np.ndarray = vector(-5.0, 5.0, "m")
    slot: int = integer(0, 1, "payload slot", default=0)


@settings
class MotorEfficiencyChange:
    """At ``t_s``, set motor ``motor_number`` (1-based) to ``efficiency`` in [0, 1]."""

    t_s: float = real(0.0, 1e6, "s")
    motor_number: int = integer(1, 16, "motor", key="motor")
    efficiency: float = real(0.0, 1.0, "1")


@settings
class DisturbanceConfig:
    steady_wind_enu_m_s: np.ndarray = vector(-30.0, 30.0, "m/s", default=[0.0, 0.0, 0.0])
    turbulence: GaussMarkov | None = None  # wind, m/s
    force_noise: GaussMarkov | None = None  # force, N
    gusts: tuple[Gust, ...] = ()
    pushes: tuple[Push, ...] = ()
    payload_changes: tuple[PayloadChange, ...] = ()
    motor_changes: tuple[MotorEfficiencyChange, ...] = ()

    @classmethod
    def from_section(cls, s: Section) -> DisturbanceConfig:
        """Read a ``[disturbances]`` table::

        steady_wind_enu_m_s = [0.5, 0.0, 0.0]
        [disturbances.turbulence]      # wind, acts through drag
        sigma_m_s = [0.3, 0.3, 0.1]
        correlation_time_s = 1.0
        [disturbances.force_noise]     # force, N
        sigma_N = [0.1, 0.1, 0.05]
        correlation_time_s = 0.5
        [[disturbances.gusts]]
        start_s = 10.0
        duration_s = 2.0
        peak_enu_m_s = [2.0, 0.0, 0.0]
        [[disturbances.pushes]]
        start_s = 5.0
        duration_s = 3.0
        force_enu_N = [1.0, 0.0, 0.0]
        [[disturbances.payloads]]
        t_s = 12.0
        mass_kg = 0.2
        position_flu_m = [0.05, 0.0, -0.05]
        slot = 0
        [[disturbances.motor_efficiency]]
        t_s = 15.0
        motor = 2
        efficiency = 0.8
        """
        turb = None
        t = s.optional_table("turbulence")
        if t is not None:
            wind = load(_TurbulenceTable, t)
            turb = GaussMarkov(sigma=wind.sigma_m_s, correlation_time_s=wind.correlation_time_s)
        fn = None
        f = s.optional_table("force_noise")
        if f is not None:
            force = load(_ForceNoiseTable, f)
            fn = GaussMarkov(sigma=force.sigma_N, correlation_time_s=force.correlation_time_s)
        return load(
            cls,
            s,
            turbulence=turb,
            force_noise=fn,
            gusts=load_each(Gust, s, "gusts"),
            pushes=load_each(Push, s, "pushes"),
            payload_changes=load_each(PayloadChange, s, "payloads"),
            motor_changes=load_each(MotorEfficiencyChange, s, "motor_efficiency"),
        )


class _GaussMarkovProcess:
    """Exact discretisation of ``x' = -x / tau + sigma sqrt(2 / tau) w`` for any step."""

    def __init__(self, spec: GaussMarkov, rng: np.random.Generator) -> None:
        self.sigma = np.asarray(spec.sigma, dtype=float)
        self.tau = float(spec.correlation_time_s)
        self.rng = rng
        # start in the stationary distribution
        self.x: np.ndarray = self.sigma * rng.standard_normal(3)

    def advance(self, dt_s: float) -> np.ndarray:
        if dt_s > 0.0:
            a = math.exp(-dt_s / self.tau)
            self.x = a * self.x + self.sigma * math.sqrt(1.0 - a * a) * self.rng.standard_normal(3)
        return self.x


class Disturbances:
    """The disturbance schedule of one flight; see the module docstring."""

    def __init__(self, config: DisturbanceConfig | None = None, seed: int = 0) -> None:
        self.config = config or DisturbanceConfig()
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Back to the start: same seed, same random streams, no event applied yet."""
        c = self.config
        self._turb = (
            _GaussMarkovProcess(c.turbulence, np.random.default_rng((self.seed, _STREAM_WIND)))
            if c.turbulence is not None
            else None
        )
        self._fnoise = (
            _GaussMarkovProcess(c.force_noise, np.random.default_rng((self.seed, _STREAM_FORCE)))
            if c.force_noise is not None
            else None
        )
        self._payloads = sorted(c.payload_changes, key=lambda e: e.t_s)
        self._motors = sorted(c.motor_changes, key=lambda e: e.t_s)
        self._next_payload = 0
        self._next_motor = 0
        self._t_last_s: float | None = None
        self.wind_enu_m_s = np.asarray(c.steady_wind_enu_m_s, dtype=float).copy()
        self.force_enu_N = np.zeros(3)

    def wind_at(self, t_s: float) -> np.ndarray:
        """Steady wind plus gusts at ``t_s`` (deterministic part, no turbulence)."""
        w = np.asarray(self.config.steady_wind_enu_m_s, dtype=float).copy()
        for g in self.config.gusts:
            s = (t_s - g.start_s) / g.duration_s
            if 0.0 <= s < 1.0:
                w += np.asarray(g.peak_enu_m_s) * 0.5 * (1.0 - math.cos(2.0 * math.pi * s))
        return w

    def push_at(self, t_s: float) -> np.ndarray:
        """Sum of the scheduled pushes active at ``t_s`` (world ENU, N)."""
        f = np.zeros(3)
        for p in self.config.pushes:
            if p.start_s <= t_s < p.start_s + p.duration_s:
                f += np.asarray(p.force_enu_N)
        return f

    def update(self, t_s: float, target: DisturbanceTarget) -> None:
        """Advance to ``t_s`` (non-decreasing) and write the disturbances into ``target``."""
        if not math.isfinite(t_s):
            raise ValueError(f"t_s = {t_s} is not finite")
        if self._t_last_s is not None and t_s < self._t_last_s - 1e-12:
            raise ValueError(f"time went backwards: {t_s} < {self._t_last_s}")
        dt = 0.0 if self._t_last_s is None else t_s - self._t_last_s
        self._t_last_s = t_s
        wind = self.wind_at(t_s)
        if self._turb is not None:
            wind = wind + self._turb.advance(dt)
        force = self.push_at(t_s)
        if self._fnoise is not None:
            force = force + self._fnoise.advance(dt)
        self.wind_enu_m_s = wind
        self.force_enu_N = force
        target.set_wind_enu_m_s(wind)
        target.set_external_force_enu_N(force)
        while (
            self._next_payload < len(self._payloads)
            and self._payloads[self._next_payload].t_s <= t_s
        ):
            ev = self._payloads[self._next_payload]
            target.set_payload(ev.mass_kg, ev.position_flu_m, slot=ev.slot)
            self._next_payload += 1
        while self._next_motor < len(self._motors) and self._motors[self._next_motor].t_s <= t_s:
            mv = self._motors[self._next_motor]
            target.set_motor_efficiency(mv.motor_number, mv.efficiency)
            self._next_motor += 1


class Environment:
    """What acts on a real-time vehicle (``python -m sim run``): a conditions file's
    :class:`Disturbances` and battery sag, with the fault hooks' wind and force on top
    (``sim fault set_wind / gust / push``), written into the physics model each tick.

    ``battery`` is any object with ``thrust_scale(flown_s)``
    (:class:`sim.scenario.BatteryConditions`); the supply scale is refreshed every
    :data:`BATTERY_PERIOD_S`."""

    BATTERY_PERIOD_S = 0.1

    def __init__(self, disturbances: Disturbances | None = None, battery: object = None) -> None:
        self.disturbances = disturbances
        self.battery = battery
        self.fault_wind_enu_m_s = np.zeros(3)
        self.fault_force_enu_N = np.zeros(3)
        self._t0_s: float | None = None
        self._next_battery_s = -math.inf
        self._written: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self._wind = np.zeros(3)
        self._force = np.zeros(3)
        self._collect: _Collect | None = None

    def set_wind_enu_m_s(self, wind_enu_m_s: Vec3) -> None:
        self._wind = np.asarray(wind_enu_m_s, dtype=float)

    def set_external_force_enu_N(self, force_enu_N: Vec3) -> None:
        self._force = np.asarray(force_enu_N, dtype=float)

    def apply(self, t_s: float, target: DisturbanceTarget) -> None:
        """Advance to ``t_s`` and write wind, force (and the supply scale) into ``target``."""
        if self._t0_s is None:
            self._t0_s = t_s
        if self.disturbances is not None:
            if self._collect is None or self._collect.target is not target:
                self._collect = _Collect(self, target)  # once, not per 400 Hz tick
            self.disturbances.update(t_s, self._collect)
        wind = self._wind + self.fault_wind_enu_m_s
        force = self._force + self.fault_force_enu_N
        key = (tuple(wind.tolist()), tuple(force.tolist()))
        if key != self._written:  # no writes while nothing changes (no conditions)
            target.set_wind_enu_m_s(wind)
            target.set_external_force_enu_N(force)
            self._written = key
        if self.battery is not None and t_s >= self._next_battery_s:
            self._next_battery_s = t_s + self.BATTERY_PERIOD_S
            # battery: a sim.scenario.BatteryConditions (typed object: scenario imports this
            # module); target: a PhysicsModel, which DisturbanceTarget does not promise
            scale = self.battery.thrust_scale(t_s - self._t0_s)  # type: ignore[attr-defined]
            target.set_supply_scale(float(scale))  # type: ignore[attr-defined]


class _Collect:
    """The target :meth:`Disturbances.update` writes into: wind and force to the
    environment (which adds the faults'), the rest straight to the physics."""

    def __init__(self, env: Environment, target: DisturbanceTarget) -> None:
        self.env, self.target = env, target

    def set_wind_enu_m_s(self, wind_enu_m_s: Vec3) -> None:
        self.env.set_wind_enu_m_s(wind_enu_m_s)

    def set_external_force_enu_N(self, force_enu_N: Vec3) -> None:
        self.env.set_external_force_enu_N(force_enu_N)

    def set_payload(self, mass_kg: float, position_flu_m: Vec3, *, slot: int = 0) -> None:
        self.target.set_payload(mass_kg, position_flu_m, slot=slot)

    def set_motor_efficiency(self, motor_number: int, efficiency: float) -> None:
        self.target.set_motor_efficiency(motor_number, efficiency)
