"""The planner's output and its safe fallbacks (pure): docs/paper.md eq. (37) per axis.

* :func:`discrete_model`: the exact jerk-input discretisation ``z[k+1] = A z[k] + B u[k]``
  of ``z = [p, v, a]`` (docs/paper.md eq. (37));
* :class:`Plan`: the piecewise-constant-jerk polynomial through the MPC's knots, sampled
  exactly at any time (:meth:`Plan.sample`: a 100 Hz controller between 50 Hz knots),
  shifted in time for a fallback (:meth:`Plan.shifted`);
* :func:`stop_plan` and the stop tail a fallback plan gets past its end: jerk-limited
  stops;
* :func:`recovery_trajectory`: from a start outside (or at the edge of) the velocity and
  acceleration bounds, back inside as fast as the jerk bound allows; the MPC widens its
  bounds along it so its QP stays feasible (:mod:`companion.planning.mpc`, whose docstring
  gives the formulation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.config import PlannerParams
from companion.frames import Vec3
from companion.types import Reference

FloatArray = NDArray[np.float64]


def discrete_model(dt_s: float) -> tuple[FloatArray, FloatArray]:
    """``A`` (3x3) and ``B`` (3,) of docs/paper.md eq. (37) for ``z = [p, v, a]``, jerk input."""
    dt = float(dt_s)
    A = np.array([[1.0, dt, dt * dt / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    B = np.array([dt**3 / 6.0, dt * dt / 2.0, dt])
    return A, B


def _approach_jerk(e: float, a: float, dt: float, lo: float, hi: float, j_max: float) -> float:
    """Jerk in ``[lo, hi]`` steering the velocity error ``e`` and acceleration ``a`` to 0.

    Two-step dead-beat when the bounds allow it (``e2 = e + 1.5 a dt + u1 dt^2 = 0``,
    ``a2 = a + (u1 + u2) dt = 0``). Otherwise the switching-curve law:
    ``s(e, a) = e + a |a| / (2 j_max)`` is the error left after ramping the acceleration to
    zero at full jerk (``s = 0`` is the time-optimal switching curve) and the jerk puts the
    next state on it, ``s(e1, a1) = 0``, clipped to ``[lo, hi]`` (``s`` of the next state
    increases monotonically with the jerk, so the root is unique; each branch of
    ``a1 |a1|`` gives a quadratic).
    """
    u1 = -(e + 1.5 * a * dt) / (dt * dt)
    u2 = -a / dt - u1
    if lo <= u1 <= hi and abs(u2) <= j_max:
        return u1

    def s_next(u: float) -> float:
        a1 = a + u * dt
        return e + a * dt + 0.5 * u * dt * dt + a1 * abs(a1) / (2.0 * j_max)

    if s_next(lo) >= 0.0:
        return lo
    if s_next(hi) <= 0.0:
        return hi
    q2 = dt * dt / (2.0 * j_max)
    for sign in (1.0, -1.0):  # branch a1 >= 0, then a1 <= 0
        qa = sign * q2
        qb = 0.5 * dt * dt + sign * a * dt / j_max
        qc = e + a * dt + sign * a * a / (2.0 * j_max)
        disc = qb * qb - 4.0 * qa * qc
        if disc < 0.0:
            continue
        root = math.sqrt(disc)
        for u in ((-qb + root) / (2.0 * qa), (-qb - root) / (2.0 * qa)):
            if lo <= u <= hi and sign * (a + u * dt) >= -1e-12:
                return u
    # Numerical corner (a root on the branch boundary): bisection on the monotone s_next.
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if s_next(mid) > 0.0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def _recovery_jerk(
    v: float, a: float, dt: float, v_limit: float, a_max: float, j_max: float
) -> float:
    """Jerk for one step of :func:`recovery_trajectory` from velocity ``v``, accel ``a``.

    * ``|a| > a_max`` by more than a step of full jerk: reduce it at full jerk;
    * outside the velocity box: :func:`_approach_jerk` to the nearest bound with ``a = 0``;
    * inside, accelerating towards a bound: stop accelerating at full jerk, unless that
      would cross the bound (the switching-curve test), then :func:`_approach_jerk` to
      land on the bound with ``a = 0``, so no knot crosses it;
    * inside with ``a = 0``: hold.

    Every jerk respects ``|u| <= j_max`` and keeps ``|a| <= a_max`` when possible.
    """
    lo = max(-j_max, (-a_max - a) / dt)
    hi = min(j_max, (a_max - a) / dt)
    if lo > hi:
        return -math.copysign(j_max, a)
    if abs(v) > v_limit:
        # Mirror so that v > v_limit.
        sg = 1.0 if v > 0.0 else -1.0
        vm, am = sg * v, sg * a
        lo_m, hi_m = (lo, hi) if sg > 0.0 else (-hi, -lo)
        u = _approach_jerk(vm - v_limit, am, dt, lo_m, hi_m, j_max)
        if am > 0.0:  # moving further out: at least do not go further out at the next knot
            u = min(u, -2.0 * am / dt)
        return sg * max(lo_m, min(hi_m, u))
    if a == 0.0:
        return 0.0
    # Mirror so that a > 0 (heading for +v_limit).
    sg = 1.0 if a > 0.0 else -1.0
    vm, am = sg * v, sg * a
    lo_m, hi_m = (lo, hi) if sg > 0.0 else (-hi, -lo)
    e = vm - v_limit
    u_pref = min(hi_m, max(lo_m, -am / dt))
    a1 = am + u_pref * dt
    if e + am * dt + 0.5 * u_pref * dt * dt + a1 * abs(a1) / (2.0 * j_max) <= 0.0:
        return sg * u_pref
    u = _approach_jerk(e, am, dt, lo_m, hi_m, j_max)
    # ... and never past the bound at the next knot: v1 = v + a dt + u dt^2/2 <= v_limit.
    u = min(u, -(e + am * dt) / (0.5 * dt * dt))
    return sg * max(lo_m, min(hi_m, u))


def recovery_trajectory(
    z0: ArrayLike, dt_s: float, steps: int, v_limit: float, a_max: float, j_max: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A jerk-limited trajectory from ``z0 = (p, v, a)`` into ``|v| <= v_limit, |a| <= a_max``.

    A near time-optimal, jerk-held-per-step law (:func:`_recovery_jerk`): back into the
    velocity box as fast as the jerk and acceleration bounds allow, and from inside it,
    stop accelerating without any knot crossing the bound (from a state where no
    jerk-limited trajectory can avoid crossing, it crosses as little as it can). A start
    with ``|a| > a_max`` is brought back at full jerk. With ``v_limit = 0`` it is a
    jerk-limited stop.

    Returns the velocities and accelerations at ``k = 1..steps`` and the jerks of
    ``k = 0..steps-1`` (m/s, m/s^2, m/s^3).
    """
    dt = float(dt_s)
    _, v, a = (float(x) for x in np.asarray(z0, dtype=float))
    vs = np.empty(steps)
    acc = np.empty(steps)
    us = np.empty(steps)
    for k in range(steps):
        u = _recovery_jerk(v, a, dt, v_limit, a_max, j_max)
        v, a = v + dt * a + 0.5 * dt * dt * u, a + dt * u
        vs[k] = v
        acc[k] = a
        us[k] = u
    return vs, acc, us


def recovery_stays_inside(
    v0: float, a0: float, v_max: float, a_max: float, j: float, dt: float
) -> bool:
    """Cheap sufficient test that :func:`recovery_trajectory` never leaves the nominal box.

    Inside the box the recovery drives ``a`` to 0 at full jerk; velocity then moves by at
    most ``a0^2 / (2 j) + j dt^2 / 8`` (the last, partial-jerk step adds at most
    ``j dt^2 / 8``) in the direction of ``a0``.
    """
    if abs(a0) > a_max or abs(v0) > v_max:
        return False
    reach = v0 + math.copysign(a0 * a0 / (2.0 * j) + j * dt * dt / 8.0, a0)
    return -v_max <= reach <= v_max


@dataclass(frozen=True, slots=True, eq=False)
class Plan:
    """A planned trajectory: piecewise-constant jerk between knots (world ENU, SI units).

    ``t_knots_s[k]`` (s) are the knot times (``M + 1``, increasing); ``p_enu_m``,
    ``v_enu_m_s`` and ``a_enu_m_s2`` the states at the knots, shape ``(M + 1, 3)``;
    ``j_enu_m_s3[k]`` the jerk on ``[t_k, t_{k+1})``, shape ``(M, 3)``. Between knots the
    state is the exact cubic ``p + v tau + a tau^2/2 + j tau^3/6`` (docs/paper.md eq. (37) in
    continuous time). Before the first knot the plan holds its first state; after the last
    knot it continues with zero jerk (the planner never lets that happen: its fallback
    extends a plan with a jerk-limited stop).

    ``source`` says how it was made: ``"unconstrained"``, ``"qp"``, ``"shifted"`` (a
    previous plan re-used after a failed solve) or ``"stop"`` (a jerk-limited stop / hover
    plan made when no previous plan existed).
    """

    t_knots_s: FloatArray
    p_enu_m: FloatArray
    v_enu_m_s: FloatArray
    a_enu_m_s2: FloatArray
    j_enu_m_s3: FloatArray
    yaw_enu_rad: float
    source: str

    def __post_init__(self) -> None:
        for arr in (self.t_knots_s, self.p_enu_m, self.v_enu_m_s, self.a_enu_m_s2):
            arr.flags.writeable = False
        self.j_enu_m_s3.flags.writeable = False

    @property
    def t_start_s(self) -> float:
        return float(self.t_knots_s[0])

    @property
    def t_end_s(self) -> float:
        return float(self.t_knots_s[-1])

    def _locate(self, t: float) -> tuple[int, float, FloatArray]:
        """Segment index, time into it and its jerk (zero past the end)."""
        knots = self.t_knots_s
        if t <= knots[0]:
            return 0, 0.0, self.j_enu_m_s3[0]
        m = len(knots) - 1
        if t >= knots[m]:
            return m, t - float(knots[m]), np.zeros(3)
        k = int(np.searchsorted(knots, t, side="right")) - 1
        return k, t - float(knots[k]), self.j_enu_m_s3[k]

    def state(self, t_s: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        """``(p, v, a, j)`` at ``t_s`` (s): ENU m, m/s, m/s^2, m/s^3."""
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s = {t_s!r} is not finite")
        k, tau, j = self._locate(t)
        p0, v0, a0 = self.p_enu_m[k], self.v_enu_m_s[k], self.a_enu_m_s2[k]
        a = a0 + j * tau
        v = v0 + tau * (a0 + 0.5 * tau * j)
        p = p0 + tau * (v0 + tau * (0.5 * a0 + tau * j / 6.0))
        return p, v, a, j.copy()

    def sample(self, t_s: float) -> Reference:
        """The reference at ``t_s``: the plan evaluated exactly (see the module docstring)."""
        p, v, a, j = self.state(t_s)
        return Reference(
            p_enu_m=p, v_enu_m_s=v, a_enu_m_s2=a, j_enu_m_s3=j, yaw_enu_rad=self.yaw_enu_rad
        )

    def shifted(self, t_s: float) -> Plan:
        """The same trajectory from ``t_s`` on (the first segment cut at ``t_s``)."""
        t = float(t_s)
        p, v, a, _ = self.state(t)
        knots = self.t_knots_s
        if t >= knots[-1]:
            return Plan(
                np.array([t, t]), np.stack([p, p]), np.stack([v, v]), np.stack([a, a]),
                np.zeros((1, 3)), self.yaw_enu_rad, "shifted",
            )  # fmt: skip
        k = max(0, int(np.searchsorted(knots, t, side="right")) - 1)
        if t < knots[0]:
            t = float(knots[0])
        rest = slice(k + 1, None)
        return Plan(
            np.concatenate([[t], knots[rest]]),
            np.vstack([p, self.p_enu_m[rest]]),
            np.vstack([v, self.v_enu_m_s[rest]]),
            np.vstack([a, self.a_enu_m_s2[rest]]),
            self.j_enu_m_s3[k:].copy(),
            self.yaw_enu_rad,
            "shifted",
        )


def stop_plan(
    t_s: float,
    p_enu_m: ArrayLike,
    v_enu_m_s: ArrayLike,
    a_enu_m_s2: ArrayLike,
    params: PlannerParams,
    yaw_enu_rad: float = 0.0,
    steps: int | None = None,
) -> Plan:
    """A jerk-limited stop from the given state (a hover plan if it is at rest).

    Per axis :func:`recovery_trajectory` with ``v_limit = 0``: respects the jerk and
    acceleration bounds and brings velocity and acceleration to zero.
    """
    n = params.horizon_steps if steps is None else steps
    dt = params.dt_s
    A, B = discrete_model(dt)
    z0 = np.stack([np.asarray(x, dtype=float) for x in (p_enu_m, v_enu_m_s, a_enu_m_s2)], 1)
    U = np.empty((n, 3))
    for i in range(3):
        _, _, U[:, i] = recovery_trajectory(
            z0[i], dt, n, 0.0, float(params.a_max_m_s2[i]), float(params.j_max_m_s3[i])
        )
    return _plan_from_jerks(t_s, dt, z0, U, A, B, yaw_enu_rad, "stop")


def _plan_from_jerks(
    t_s: float,
    dt: float,
    z0: FloatArray,
    U: FloatArray,
    A: FloatArray,
    B: FloatArray,
    yaw: float,
    source: str,
) -> Plan:
    """Propagate ``z0`` (axis x (p, v, a)) with the jerks ``U`` (steps x axis) exactly."""
    n = U.shape[0]
    Z = np.empty((n + 1, 3, 3))  # knot, (p, v, a), axis
    Z[0] = z0.T
    for k in range(n):
        Z[k + 1] = A @ Z[k] + np.outer(B, U[k])
    return Plan(t_s + dt * np.arange(n + 1), Z[:, 0], Z[:, 1], Z[:, 2], U, yaw, source)


def with_stop_tail(plan: Plan, horizon_end_s: float, params: PlannerParams) -> Plan:
    """``plan`` extended past its end, to at least ``horizon_end_s``, by a jerk-limited stop."""
    if plan.t_end_s >= horizon_end_s - 1e-9:
        return plan
    extra = math.ceil((horizon_end_s - plan.t_end_s) / params.dt_s - 1e-9)
    p, v, a, _ = plan.state(plan.t_end_s)
    tail = stop_plan(plan.t_end_s, p, v, a, params, plan.yaw_enu_rad, steps=extra)
    degenerate = plan.t_knots_s.size == 2 and plan.t_knots_s[0] == plan.t_knots_s[1]
    if degenerate:
        return Plan(
            tail.t_knots_s, tail.p_enu_m, tail.v_enu_m_s, tail.a_enu_m_s2, tail.j_enu_m_s3,
            plan.yaw_enu_rad, plan.source,
        )  # fmt: skip
    return Plan(
        np.concatenate([plan.t_knots_s, tail.t_knots_s[1:]]),
        np.vstack([plan.p_enu_m, tail.p_enu_m[1:]]),
        np.vstack([plan.v_enu_m_s, tail.v_enu_m_s[1:]]),
        np.vstack([plan.a_enu_m_s2, tail.a_enu_m_s2[1:]]),
        np.vstack([plan.j_enu_m_s3, tail.j_enu_m_s3]),
        plan.yaw_enu_rad,
        plan.source,
    )
