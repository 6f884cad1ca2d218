"""MPC trajectory planner: docs/paper.md eqs. (37)-(39), docs/paper.md §5, solved with PIQP.

Model (per axis, world ENU, SI units): state ``z = [p, v, a]`` (m, m/s, m/s^2), input the
jerk ``u`` (m/s^3) held constant over each step ``dt``, exactly discretised (eq. (37))::

    z[k+1] = A z[k] + B u[k],  A = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]],
                               B = [dt^3/6, dt^2/2, dt]

Cost (eq. (38)) over the horizon of ``N`` steps, ``d[k] = z[k] - z_ref[k]``::

    sum_{k=0}^{N-1} P u[k]^2 + sum_{k=1}^{N} d[k]^T Ls d[k] + d[N]^T Lt d[N]

(the paper counts ``k = 0..N`` inputs and ``d[N+1]``; here ``z[0]`` is the fixed start, so
its cost is a constant and is dropped, and the ``N`` inputs span the ``N dt`` horizon, 1 s
with the paper's 50 steps of 20 ms). Weight switching (docs/paper.md §5):

* **waypoint mode** (:meth:`MpcPlanner.set_waypoint`): ``Ls = 0``,
  ``Lt = waypoint_terminal_weights``, ``z_ref[N] = (p_wp, 0, 0)``;
* **path mode** (:meth:`MpcPlanner.set_path`): ``Lt = 0``, ``Ls = path_stage_weights``;
  only the path's *positions* over the horizon are the reference (the velocity and
  acceleration references are zero, and zero-weighted by the shipped config), as in the
  paper (docs/paper.md section IV-A: "we only passed the position reference (40)").

Bounds per axis: ``|u[k]| <= j_max`` (hard); ``|a[k]| <= a_max`` and ``|v[k]| <= v_max`` at
every knot ``k = 1..N``. A start outside them makes the hard QP infeasible
(``docs/facts.md``), and so does a start inside them from which no jerk-limited
trajectory stays inside (``v`` just below ``v_max`` with ``a > 0``). So, per axis and step:
if the *recovery* trajectory of :func:`recovery_trajectory` from the start state (back into
the box as fast as the jerk bound allows; from inside, stop accelerating without any knot
crossing a bound) stays in the box, the bounds are the nominal ones (every normal step; a
cheap test settles most cases without simulating it). Otherwise the velocity and
acceleration bounds of stage ``k`` are widened to ``[min(-b, r[k]), max(b, r[k])]`` with
``r`` the recovery: it is then a feasible point, so the QP is always feasible, and the
widening shrinks back to the nominal bounds as fast as the jerk bound allows. Velocity is
quadratic between knots: between knots it can exceed a knot bound by at most
``j_max dt^2 / 8`` (2 mm/s with the shipped settings); acceleration is linear between knots.

Solver (PIQP, ``piqp.SparseSolver``, KKT ``sparse_ldlt``): per axis the variables are
``[u0, z1, u1, z2, ...]`` (``4N``), the dynamics are ``3N`` equality rows and all bounds are
box bounds on variables (no inequality rows); variables are scaled to displacements per
step and the cost normalised (see :class:`_AxisQp`: unscaled, PIQP diverged on starts far
outside the bounds). The matrices are built once per axis and mode (six solvers); a step
only updates ``c`` (the reference positions), ``b`` (the start state) and, when widened or
restored, the box bounds. Before PIQP, each axis's *unconstrained* optimum
``U = -H^-1 g`` (a precomputed linear map of the start state and the reference: the
condensed problem in the jerks only) is checked against every bound: if it satisfies them
all it *is* the constrained optimum (a convex QP whose unconstrained minimiser is
feasible), exactly, and PIQP is skipped for that axis. ``unconstrained_check = false``
always calls PIQP.

Measured on this shared 2-core Xeon (2.1 GHz), 1.2 m/s figure-eight from hover, N = 50,
3 axes, whole step, 1200 steps (median / p99 ms; figures roughly double while another job
loads the machine):

* sparse, slack variables for soft v/a bounds (``6N`` variables, ``4N`` inequality rows
  per axis): per axis 1.00 / 1.65, stacked 1.04 / 1.76;
* condensed (``N`` jerks, ``2N`` v/a rows) on ``piqp.DenseSolver``: per axis 1.50 / 2.52,
  stacked (150 variables) 4.52 / 7.61;
* sparse box formulation, unscaled: per axis 0.65 / 1.00, stacked 0.62 / 0.92 (one
  600-variable QP); ``sparse_multistage`` KKT 0.98; ``eps_abs`` 1e-6 vs 1e-8 no change;
* this module, PIQP on every axis every step (scaled, ``eps = 1e-9``: 9 iterations
  instead of 7; ``1e-6`` left 0.5 mm of tracking error on the scaled problem):
  0.9-1.1 / 1.6;
* this module as shipped (unconstrained check): 0.09-0.10 / 0.47-0.57; PIQP ran on 40
  of 3600 axis-steps (the start transient); tracking RMS 0.136 mm, max 0.23 mm (at
  1.5 m/s: 0.11 / 0.57, RMS 0.49 mm).

Per-axis QPs are kept: stacked is no faster (within noise), and per axis the unconstrained
check skips PIQP on each axis separately.

Output: a :class:`Plan`, the piecewise-constant-jerk polynomial through the knots. The paper
passes ``z[1]`` and ``u[0]`` to the controller; :meth:`Plan.sample` evaluates the plan
exactly at any time, so a 100 Hz controller samples the 50 Hz plan between knots (``z[1]``
is ``plan.sample(t0 + dt)``). Each step starts from the previous plan evaluated at the step
time (the planner is a reference generator: its start is its own plan, which keeps the
reference continuous); :meth:`MpcPlanner.reset` starts it from a measured state.

Failures: when PIQP does not report ``PIQP_SOLVED``, returns non-finite numbers, or a
failure is injected (:meth:`MpcPlanner.fail_next_solves`), the step returns the last plan
shifted in time (the same trajectory, from the step time on), extended past its end by a
jerk-limited stop; with no previous plan, a stop plan from the current state (a hover plan
when at rest). Failures are counted in :attr:`MpcPlanner.fallback_count`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, Final

import numpy as np
import piqp
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from companion.config import PlannerParams
from companion.frames import Vec3
from companion.planning.plan import (
    FloatArray,
    Plan,
    discrete_model,
    recovery_stays_inside,
    recovery_trajectory,
    stop_plan,
    with_stop_tail,
)
from companion.planning.references import PositionPath, _check_scalar, _check_vec3

MODE_WAYPOINT: Final = "waypoint"
MODE_PATH: Final = "path"
_MODES: Final = (MODE_WAYPOINT, MODE_PATH)

#: :attr:`MpcPlanner.last_status` values.
STATUS_UNCONSTRAINED: Final = "unconstrained"  # every axis: unconstrained optimum feasible
STATUS_SOLVED: Final = "solved"  # PIQP solved at least one axis
STATUS_FALLBACK: Final = "fallback"  # prefix; the reason follows after ": "
#: the failures :meth:`MpcPlanner.fail_next_solves` can inject (fault row 17)
FAULT_KINDS: Final = ("fail", "nan", "infeasible")


def _check_params(params: PlannerParams) -> None:
    """Reject settings the planner cannot use (the TOML loader range-checks them too)."""
    if not (math.isfinite(params.dt_s) and params.dt_s > 0.0):
        raise ValueError(f"dt_s = {params.dt_s!r} must be > 0")
    if params.horizon_steps < 2:
        raise ValueError(f"horizon_steps = {params.horizon_steps!r} must be >= 2")
    if not (math.isfinite(params.input_weight) and params.input_weight > 0.0):
        raise ValueError(f"input_weight = {params.input_weight!r} must be > 0")
    for name in ("v_max_m_s", "a_max_m_s2", "j_max_m_s3"):
        b = np.asarray(getattr(params, name), dtype=float)
        if b.shape != (3,) or not np.all(np.isfinite(b)) or np.any(b <= 0.0):
            raise ValueError(f"{name} = {b!r} must be 3 finite numbers > 0")
    for name in ("path_stage_weights", "waypoint_terminal_weights"):
        w = np.asarray(getattr(params, name), dtype=float)
        if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0.0) or w[0] <= 0.0:
            raise ValueError(f"{name} = {w!r} must be 3 finite numbers >= 0, position > 0")


class _AxisQp:
    """One axis's sparse QP for one mode, built once (see the module docstring).

    Variables ``x = [u0, p1, v1, a1, u1, p2, ...]`` (``4N``), scaled to displacements per
    step: ``(u dt^3/6, p, v dt, a dt^2/2)``, so the dynamics rows have O(1) coefficients
    (``p' = p + v + a + u``, ``v' = v + 2a + 3u``, ``a' = a + 3u`` in scaled units) instead
    of ``dt^3/6 = 1.3e-6``; and the cost is divided by its largest weight. Unscaled, PIQP
    diverged (max_iter, or a false "primal infeasible") on starts far outside the bounds.
    """

    def __init__(
        self,
        params: PlannerParams,
        stage_weights: FloatArray,
        j_max: float,
        v_max: float,
        a_max: float,
    ) -> None:
        n = params.horizon_steps
        dt = params.dt_s
        A, B = discrete_model(dt)
        self._A = A
        nv = 4 * n
        # Scaled variable = physical value * sigma, per slot (u, p, v, a).
        sigma = np.array([dt**3 / 6.0, 1.0, dt, dt * dt / 2.0])
        self._sigma_u = float(sigma[0])
        self._sigma_state = sigma[1:]
        S_state = np.diag(sigma[1:])
        A_s = S_state @ A @ np.linalg.inv(S_state)
        B_s = S_state @ B / sigma[0]
        self._A_s = A_s
        # 1/2 x^T P x + c^T x: P = diag(2 w / sigma^2) / scale.
        w = np.empty(nv)
        w[0::4] = params.input_weight / sigma[0] ** 2
        for i in range(3):
            w[1 + i :: 4] = stage_weights[:, i] / sigma[1 + i] ** 2
        scale = 1.0 / float(np.max(w[1:]))
        P = sp.diags(2.0 * scale * w, format="csc")
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        for k in range(n):
            for i in range(3):
                r = 3 * k + i
                rows.append(r)
                cols.append(4 * k + 1 + i)
                vals.append(1.0)
                rows.append(r)
                cols.append(4 * k)
                vals.append(-B_s[i])
                if k > 0:
                    for jj in range(3):
                        if A_s[i, jj] != 0.0:
                            rows.append(r)
                            cols.append(4 * (k - 1) + 1 + jj)
                            vals.append(-A_s[i, jj])
        Aeq = sp.csc_matrix((vals, (rows, cols)), shape=(3 * n, nv))
        # Linear cost on positions: -2 w_p r_p (p is unscaled, sigma_p = 1).
        self._wp2 = 2.0 * scale * stage_weights[:, 0]
        self.c = np.zeros(nv)
        self.b = np.zeros(3 * n)
        self.x_l = np.empty(nv)
        self.x_u = np.empty(nv)
        self._sv = float(sigma[2])
        self._sa = float(sigma[3])
        self.x_l[0::4], self.x_u[0::4] = -j_max * sigma[0], j_max * sigma[0]
        self.x_l[1::4], self.x_u[1::4] = -np.inf, np.inf
        self._set_nominal(v_max, a_max)
        self.widened = False
        s = piqp.SparseSolver()
        s.settings.kkt_solver = piqp.KKTSolver.sparse_ldlt
        s.settings.compute_timings = False
        s.settings.eps_abs = params.solver_eps_abs
        s.settings.eps_rel = params.solver_eps_rel
        s.settings.max_iter = params.solver_max_iter
        s.setup(P, self.c, Aeq, self.b, None, None, None, self.x_l, self.x_u)
        self.solver = s
        self.n = n

    def _set_nominal(self, v_max: float, a_max: float) -> None:
        self.x_l[2::4], self.x_u[2::4] = -v_max * self._sv, v_max * self._sv
        self.x_l[3::4], self.x_u[3::4] = -a_max * self._sa, a_max * self._sa

    def solve(
        self,
        z0: FloatArray,
        rp: FloatArray,
        bounds: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None,
        nominal: tuple[float, float],
    ) -> tuple[bool, str, FloatArray]:
        """Solve for start ``z0`` and reference positions ``rp``; returns ``(ok, why, u)``."""
        self.c[1::4] = -self._wp2 * rp
        self.b[0:3] = self._A_s @ (self._sigma_state * z0)
        if bounds is not None:
            v_lo, v_hi, a_lo, a_hi = bounds
            self.x_l[2::4], self.x_u[2::4] = v_lo * self._sv, v_hi * self._sv
            self.x_l[3::4], self.x_u[3::4] = a_lo * self._sa, a_hi * self._sa
            self.solver.update(c=self.c, b=self.b, x_l=self.x_l, x_u=self.x_u)
            self.widened = True
        elif self.widened:
            self._set_nominal(*nominal)
            self.solver.update(c=self.c, b=self.b, x_l=self.x_l, x_u=self.x_u)
            self.widened = False
        else:
            self.solver.update(c=self.c, b=self.b)
        status = self.solver.solve()
        if status != piqp.PIQP_SOLVED:
            return False, f"PIQP status {status}", np.empty(0)
        u = np.asarray(self.solver.result.x[0::4], dtype=float) / self._sigma_u
        if not np.all(np.isfinite(u)):
            return False, "PIQP returned non-finite numbers", np.empty(0)
        return True, "", u


class MpcPlanner:
    """The MPC trajectory planner (see the module docstring), run at ``1 / dt`` (50 Hz).

    Typical use::

        planner = MpcPlanner(load_planner())
        planner.reset(t_s, p_enu_m, v_enu_m_s, a_enu_m_s2)   # from the estimate
        planner.set_path(FigureEight(1.2))                     # or set_waypoint(p, yaw)
        plan = planner.step(t_s)                               # every 20 ms
        ref = plan.sample(t_s)                                 # every 10 ms, for the controller

    Telemetry: :attr:`fallback_count`, :attr:`last_status`, :attr:`last_solve_time_s`,
    :attr:`qp_solve_count` (PIQP calls, one per axis), :attr:`unconstrained_count` (axes the
    unconstrained check settled) and :attr:`step_count`.
    """

    def __init__(self, params: PlannerParams) -> None:
        _check_params(params)
        self.params = params
        n = params.horizon_steps
        dt = params.dt_s
        self._n = n
        self._dt = dt
        self._A, self._B = discrete_model(dt)
        self._j_max = np.asarray(params.j_max_m_s3, dtype=float)
        self._v_max = np.asarray(params.v_max_m_s, dtype=float)
        self._a_max = np.asarray(params.a_max_m_s2, dtype=float)
        self._horizon_offsets_s = dt * np.arange(1, n + 1)
        self._knot_offsets_s = dt * np.arange(n + 1)
        # Limits on the rows of X = [U; p; v; a] (no bound on position).
        self._limits = np.vstack(
            [
                np.tile(self._j_max, (n, 1)),
                np.full((n, 3), np.inf),
                np.tile(self._v_max, (n, 1)),
                np.tile(self._a_max, (n, 1)),
            ]
        )

        # Condensed prediction: z[k] = Phi[k] z0 + Gamma[k] U, k = 1..N, per state row.
        Phi = np.empty((n, 3, 3))
        M = np.eye(3)
        for k in range(n):
            M = self._A @ M
            Phi[k] = M
        Gam = np.zeros((n, 3, n))
        col = self._B.copy()
        for lag in range(n):  # A^lag B sits on the lag-th sub-diagonal
            for k in range(lag, n):
                Gam[k, :, k - lag] = col
            col = self._A @ col
        # Stacked rows (p1..pN, v1..vN, a1..aN).
        self._Phi = np.concatenate([Phi[:, i, :] for i in range(3)])  # (3N, 3)
        self._Gam = np.concatenate([Gam[:, i, :] for i in range(3)])  # (3N, N)

        self._stage_weights: dict[str, FloatArray] = {}
        # X = [U; p; v; a] (4N x axis) of the unconstrained optimum = M_z0 z0^T + M_ref r_p.
        self._M_z0: dict[str, FloatArray] = {}
        self._M_ref: dict[str, FloatArray] = {}
        self._qps: dict[str, list[_AxisQp]] = {}
        for mode in _MODES:
            W = np.zeros((n, 3))
            if mode == MODE_PATH:
                W[:] = params.path_stage_weights  # Ls; Lt = 0
            else:
                W[-1] = params.waypoint_terminal_weights  # Lt; Ls = 0
            self._stage_weights[mode] = W
            w = np.concatenate([W[:, i] for i in range(3)])  # (3N,)
            H = params.input_weight * np.eye(n) + self._Gam.T @ (w[:, None] * self._Gam)
            Hinv_GtW = np.linalg.solve(H, self._Gam.T * w)  # (N, 3N)
            # U* = -H^-1 Gam^T W (Phi z0 - r), with r = (positions, 0, 0).
            K_z0 = Hinv_GtW @ self._Phi  # (N, 3)
            K_ref = Hinv_GtW[:, :n]  # (N, N)
            self._M_z0[mode] = np.vstack([-K_z0, self._Phi - self._Gam @ K_z0])
            self._M_ref[mode] = np.ascontiguousarray(np.vstack([K_ref, self._Gam @ K_ref]))
            self._qps[mode] = [
                _AxisQp(
                    params, W, float(self._j_max[i]), float(self._v_max[i]), float(self._a_max[i])
                )
                for i in range(3)
            ]

        self._mode: str = MODE_WAYPOINT
        self._waypoint_enu_m: Vec3 | None = None
        self._path: PositionPath | None = None
        self._positions: Callable[[FloatArray], FloatArray] | None = None
        self._yaw_enu_rad = 0.0
        self._plan: Plan | None = None
        self._z0_reset: FloatArray | None = None  # axis x (p, v, a)
        self._t_last_s: float | None = None
        self._fail_pending = 0

        self.fallback_count = 0
        self._fail_kind = "fail"
        self.consecutive_fallbacks = 0
        self.step_count = 0
        self.qp_solve_count = 0
        self.unconstrained_count = 0
        self.last_status = "not run"
        self.last_solve_time_s = math.nan

    # --- commands ------------------------------------------------------------------------

    @property
    def mode(self) -> str:
        """``"waypoint"`` or ``"path"``."""
        return self._mode

    @property
    def plan(self) -> Plan | None:
        """The plan of the last step (``None`` before the first step after a reset)."""
        return self._plan

    def reset(
        self, t_s: float, p_enu_m: ArrayLike, v_enu_m_s: ArrayLike, a_enu_m_s2: ArrayLike
    ) -> None:
        """Start again from a measured state (ENU m, m/s, m/s^2) at ``t_s`` (s).

        Forgets the previous plan. With no target set yet, holds ``p_enu_m`` (waypoint
        mode, yaw 0).
        """
        t = _check_scalar("t_s", t_s)
        p = _check_vec3("p_enu_m", p_enu_m)
        v = _check_vec3("v_enu_m_s", v_enu_m_s)
        a = _check_vec3("a_enu_m_s2", a_enu_m_s2)
        self._z0_reset = np.stack([p, v, a], axis=1)
        self._plan = None
        self._t_last_s = t
        if self._waypoint_enu_m is None and self._path is None:
            self.set_waypoint(p, 0.0)

    def set_waypoint(self, p_enu_m: ArrayLike, yaw_enu_rad: float = 0.0) -> None:
        """Go to ``p_enu_m`` (m, ENU) and hold it, yaw ``yaw_enu_rad`` (waypoint mode)."""
        self._waypoint_enu_m = _check_vec3("p_enu_m", p_enu_m)
        self._yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)
        self._mode = MODE_WAYPOINT
        self._path = None
        self._positions = None

    def set_path(self, path: PositionPath, yaw_enu_rad: float | None = None) -> None:
        """Follow ``path`` (anything with ``position(t_s)``; ``positions(t_s)`` is used when
        present, vectorised) in path mode. Yaw: ``yaw_enu_rad``, else the path's
        ``yaw_enu_rad`` attribute, else 0."""
        if not callable(getattr(path, "position", None)):
            raise TypeError(f"{path!r} has no position(t_s) method")
        if yaw_enu_rad is None:
            yaw_enu_rad = float(getattr(path, "yaw_enu_rad", 0.0))
        self._yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)
        self._path = path
        vec = getattr(path, "positions", None)
        if callable(vec):
            self._positions = vec
        else:
            single = path.position

            def _loop(ts: FloatArray) -> FloatArray:
                return np.array([np.asarray(single(float(t)), dtype=float) for t in ts])

            self._positions = _loop
        self._mode = MODE_PATH
        self._waypoint_enu_m = None

    def fail_next_solves(self, count: int = 1, kind: str = "fail") -> None:
        """Test hook (fault row 17): make the next ``count`` steps fail, each through the
        real failure path of ``kind``: ``fail`` (the solve is reported failed), ``nan``
        (the solution is poisoned with NaN: caught by the finite check), ``infeasible``
        (every axis goes to PIQP with contradictory bounds: PIQP reports it)."""
        if count < 0:
            raise ValueError("count must be >= 0")
        if kind not in FAULT_KINDS:
            raise ValueError(f"planner fault {kind!r} is not one of {FAULT_KINDS}")
        self._fail_pending = int(count)
        self._fail_kind = kind

    # --- the step --------------------------------------------------------------------------

    def _start_state(self, t: float) -> FloatArray:
        if self._plan is not None:
            p, v, a, _ = self._plan.state(t)
            return np.stack([p, v, a], axis=1)
        assert self._z0_reset is not None
        return self._z0_reset.copy()

    def _reference_positions(self, t: float) -> FloatArray:
        """Reference positions at ``t + k dt``, ``k = 1..N``, shape ``(N, 3)``."""
        if self._mode == MODE_PATH:
            assert self._positions is not None
            times = np.asarray(t + self._horizon_offsets_s, dtype=np.float64)
            rp: FloatArray = np.asarray(self._positions(times), dtype=np.float64)
            if rp.shape != (self._n, 3) or not np.all(np.isfinite(rp)):
                raise ValueError(
                    f"the path gave positions of shape {rp.shape} with non-finite values "
                    f"or the wrong shape at t = {t} s (need ({self._n}, 3), finite)"
                )
            return rp
        assert self._waypoint_enu_m is not None
        return np.asarray(np.broadcast_to(self._waypoint_enu_m, (self._n, 3)), dtype=np.float64)

    def _bounds(
        self, z0_axis: FloatArray, i: int
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
        """Per-stage v/a bounds for axis ``i``, widened by the recovery; ``None``: nominal."""
        v0, a0 = float(z0_axis[1]), float(z0_axis[2])
        vmax, amax, jmax = float(self._v_max[i]), float(self._a_max[i]), float(self._j_max[i])
        if recovery_stays_inside(v0, a0, vmax, amax, jmax, self._dt):
            return None
        vr, ar, _ = recovery_trajectory(z0_axis, self._dt, self._n, vmax, amax, jmax)
        if np.all(np.abs(vr) <= vmax) and np.all(np.abs(ar) <= amax):
            return None
        return (
            np.minimum(-vmax, vr),
            np.maximum(vmax, vr),
            np.minimum(-amax, ar),
            np.maximum(amax, ar),
        )

    def step(self, t_s: float) -> Plan:
        """Plan from ``t_s`` (s) over the horizon; returns the new plan (also :attr:`plan`).

        Starts from the previous plan evaluated at ``t_s`` (or the :meth:`reset` state).
        ``t_s`` must not go backwards.
        """
        t = _check_scalar("t_s", t_s)
        if self._z0_reset is None or self._t_last_s is None:
            raise RuntimeError("call reset() with the vehicle state before step()")
        if t < self._t_last_s:
            raise ValueError(f"t_s = {t} s is before the previous step ({self._t_last_s} s)")
        c0 = time.perf_counter_ns()
        z0 = self._start_state(t)
        rp = self._reference_positions(t)
        self.step_count += 1
        self._t_last_s = t

        source = ""
        X = np.empty((4 * self._n, 3))
        if self._fail_pending > 0 and self._fail_kind == "fail":
            self._fail_pending -= 1
            failure = "injected failure"
        elif self._fail_pending > 0:
            self._fail_pending -= 1
            failure, source = self._solve(z0, rp, X, inject=self._fail_kind)
        else:
            failure, source = self._solve(z0, rp, X)
        if failure:
            plan = self._fallback(t, z0)
            self.fallback_count += 1
            self.consecutive_fallbacks += 1
            self.last_status = f"{STATUS_FALLBACK}: {failure}"
        else:
            plan = self._plan_from_solution(t, z0, X, source)
            self.consecutive_fallbacks = 0
        self._plan = plan
        self.last_solve_time_s = (time.perf_counter_ns() - c0) * 1e-9
        return plan

    def _solve(
        self, z0: FloatArray, rp: FloatArray, X: FloatArray, inject: str = ""
    ) -> tuple[str, str]:
        """Fill ``X = [U; p; v; a]`` (4N x axis): optimal jerks and the knots they give.

        Returns ``(failure reason or "", plan source)``. ``inject`` (test hook): ``nan``
        poisons the solution, ``infeasible`` sends every axis to PIQP with bounds that
        contradict each other.
        """
        mode = self._mode
        n = self._n
        # Unconstrained optimum of every axis at once (condensed problem, exact).
        np.matmul(self._M_ref[mode], rp, out=X)
        X += self._M_z0[mode] @ z0.T
        check = self.params.unconstrained_check and inject != "infeasible"
        ok_axes: NDArray[np.bool_] = np.all(np.abs(X) <= self._limits, axis=0)
        used_qp = False
        for i in range(3):
            bounds = self._bounds(z0[i], i)
            if inject == "infeasible":  # v >= 1 and v <= -1 at every stage
                ones = np.ones(n)
                bounds = (ones, -ones, -ones * 1e3, ones * 1e3)
            if check:
                if bounds is None:
                    inside = bool(ok_axes[i])
                else:
                    v_lo, v_hi, a_lo, a_hi = bounds
                    x = X[:, i]
                    v = x[2 * n : 3 * n]
                    a = x[3 * n :]
                    inside = bool(
                        np.all(np.abs(x[:n]) <= self._j_max[i])
                        and np.all((v_lo <= v) & (v <= v_hi))
                        and np.all((a_lo <= a) & (a <= a_hi))
                    )
                if inside:
                    self.unconstrained_count += 1
                    continue
            qp = self._qps[mode][i]
            self.qp_solve_count += 1
            used_qp = True
            ok, why, u = qp.solve(
                z0[i], rp[:, i], bounds, (float(self._v_max[i]), float(self._a_max[i]))
            )
            if not ok:
                return f"axis {'xyz'[i]}: {why}", ""
            X[:n, i] = u
            X[n:, i] = self._Phi @ z0[i] + self._Gam @ u  # exact propagation of PIQP's jerks
        if inject == "nan":  # a solver that returned NaN
            X[n, :] = np.nan
        if not np.all(np.isfinite(X)):
            return "non-finite plan", ""
        self.last_status = STATUS_SOLVED if used_qp else STATUS_UNCONSTRAINED
        return "", ("qp" if used_qp else "unconstrained")

    def _plan_from_solution(self, t: float, z0: FloatArray, X: FloatArray, source: str) -> Plan:
        """The plan through ``z0`` and the knots of ``X = [U; p; v; a]``."""
        n = self._n
        knots = np.empty((3, n + 1, 3))
        knots[:, 0, :] = z0.T
        knots[0, 1:] = X[n : 2 * n]
        knots[1, 1:] = X[2 * n : 3 * n]
        knots[2, 1:] = X[3 * n :]
        t_knots = np.asarray(t + self._knot_offsets_s, dtype=np.float64)
        return Plan(t_knots, knots[0], knots[1], knots[2], X[:n].copy(), self._yaw_enu_rad, source)

    def _fallback(self, t: float, z0: FloatArray) -> Plan:
        """Last plan shifted to ``t`` (stop-extended to a full horizon), else a stop plan."""
        horizon_end = t + self._n * self._dt
        if self._plan is not None:
            return with_stop_tail(self._plan.shifted(t), horizon_end, self.params)
        return stop_plan(t, z0[:, 0], z0[:, 1], z0[:, 2], self.params, self._yaw_enu_rad)

    def telemetry(self) -> dict[str, Any]:
        """Counters and the last status, for logs and the monitor."""
        return {
            "mode": self._mode,
            "status": self.last_status,
            "solve_time_s": self.last_solve_time_s,
            "fallback_count": self.fallback_count,
            "consecutive_fallbacks": self.consecutive_fallbacks,
            "qp_solve_count": self.qp_solve_count,
            "unconstrained_count": self.unconstrained_count,
            "step_count": self.step_count,
        }
