"""The baseline: geometric tracking control on SE(3) of Lee, Leok and McClamroch
(CDC 2010, "Geometric tracking control of a quadrotor UAV on SE(3)"), the paper's [5].

Written here in the paper's z-up frames (world ENU, body FLU), so Lee's ``-f R e3`` with
z down becomes ``+T R e3``. Gains are per unit mass / inertia and matched to the paper
controller's linearised loops (``config/gains/default.toml``,
:func:`companion.config.matched_geometric_gains`). No integral action: with a mass error
it keeps a steady offset, which is the paper's observation.

* ``F_des = m (-kx e_x - kv e_v + g e3 + a_d)``, tilt-limited; ``T = F_des . R e3``
* ``b3_d = F_des/|F_des|``, ``b2_d = normalize(b3_d x b1_d)``, ``b1 = b2_d x b3_d`` with
  ``b1_d = (cos psi_d, sin psi_d, 0)``
* ``Omega_d = vee(R_d^T R_d')`` from the analytic derivative of ``F_des`` (jerk of the
  reference, measured acceleration), taken through the tilt limit like the paper
  controller's ``F''`` (``companion.control.paper._limit_tilt_rate``); ``Omega_d'`` is 0,
  or, when ``omega_d_rate_lpf_hz > 0``, the backward difference of ``Omega_d`` between
  control steps, clamped to
  ``omega_d_rate_max_rad_s2`` and low-passed at that cutoff
  (:class:`companion.control._derivative.FilteredDerivative`). Lee et al. use the exact
  ``Omega_d'``, which needs the snap of the trajectory and the measured jerk; the filtered
  difference stands in for it exactly as for the paper controller's ``w_ref'``
  (``companion.control.paper``, docs/paper.md §3), with the same cutoff and clamp
  (``config/gains/default.toml``; the loader keeps them matched)
* ``e_R = vee(R_d^T R - R^T R_d)/2``, ``e_Omega = Omega - R^T R_d Omega_d``
* torque ``M = J(-kR e_R - kOmega e_Omega) + Omega x J Omega``
  ``- J (hat(Omega) R^T R_d Omega_d - R^T R_d Omega_d')``
* rates path: ``omega_cmd = R^T R_d Omega_d - k_rot e_R`` (the same rate-path law as the
  paper controller's, so only the position law and the reference attitude differ).
"""

from __future__ import annotations

import math

import numpy as np

from companion.config import GRAVITY_M_S2, GeometricGains, VehicleParams
from companion.control import _v3 as v3
from companion.control._derivative import FilteredDerivative
from companion.control._v3 import M, V
from companion.control.paper import _limit_tilt, _limit_tilt_rate
from companion.types import ControlOutput, Reference, VehicleState


def _unit_and_derivative(c: V, c_dot: V) -> tuple[V, V]:
    """``u = c/|c|`` and ``u' = (c' - u (u . c'))/|c|``."""
    n = v3.norm(c)
    u = v3.scale(c, 1.0 / n)
    d = v3.dot(u, c_dot)
    return u, ((c_dot[0] - u[0] * d) / n, (c_dot[1] - u[1] * d) / n, (c_dot[2] - u[2] * d) / n)


class GeometricController:
    """Lee et al. (2010) behind :class:`companion.control.base.Controller`."""

    name = "geometric"

    def __init__(self, vehicle: VehicleParams, gains: GeometricGains) -> None:
        self.vehicle = vehicle
        self.gains = gains
        self.m = vehicle.mass_kg
        self.J = vehicle.J_kg_m2
        self._J_diag = [float(j) for j in vehicle.inertia_kg_m2]
        self._kx, self._kv = gains.kx.tolist(), gains.kv.tolist()
        self._kR, self._kOmega = gains.kR.tolist(), gains.kOmega.tolist()
        self._Od_rate = FilteredDerivative(
            gains.omega_d_rate_lpf_hz, gains.omega_d_rate_max_rad_s2 or math.inf
        )

    def reset(self) -> None:
        """Forget the ``Omega_d'`` filter (the control law itself is stateless)."""
        self._Od_rate.reset()

    def step(
        self, state: VehicleState, ref: Reference, t_s: float, *, on_ground: bool = False
    ) -> ControlOutput:
        g = self.gains
        m = self.m
        kx, kv = self._kx, self._kv
        R: M = tuple(map(tuple, state.R_enu_flu.tolist()))  # type: ignore[assignment]
        w: V = tuple(state.omega_flu_rad_s.tolist())
        p, v, a = state.p_enu_m.tolist(), state.v_enu_m_s.tolist(), state.a_enu_m_s2.tolist()
        p_r, v_r = ref.p_enu_m.tolist(), ref.v_enu_m_s.tolist()
        a_r, j_r = ref.a_enu_m_s2.tolist(), ref.j_enu_m_s3.tolist()
        e_x = [p[i] - p_r[i] for i in range(3)]
        e_v = [v[i] - v_r[i] for i in range(3)]

        F0: V = (
            m * (-kx[0] * e_x[0] - kv[0] * e_v[0] + a_r[0]),
            m * (-kx[1] * e_x[1] - kv[1] * e_v[1] + a_r[1]),
            m * (-kx[2] * e_x[2] - kv[2] * e_v[2] + GRAVITY_M_S2 + a_r[2]),
        )
        F = _limit_tilt(F0, g.max_tilt_rad, g.min_thrust_N)
        F_dot0: V = tuple(
            m * (-kx[i] * e_v[i] - kv[i] * (a[i] - a_r[i]) + j_r[i]) for i in range(3)
        )
        # derivative of the tilt-limited F_des actually used (as for the paper controller)
        F_dot = _limit_tilt_rate(F0, F_dot0, g.max_tilt_rad, g.min_thrust_N)
        T = max(v3.dot(F, v3.col(R, 2)), g.min_thrust_N)  # Lee: f = F_des . R e3

        b3, b3_dot = _unit_and_derivative(F, F_dot)
        b1d: V = (math.cos(ref.yaw_enu_rad), math.sin(ref.yaw_enu_rad), 0.0)
        c = v3.cross(b3, b1d)
        if v3.norm(c) < 1e-6:  # heading parallel to thrust: keep the current b1
            b1d = v3.col(R, 0)
            c = v3.cross(b3, b1d)
        b2, b2_dot = _unit_and_derivative(c, v3.cross(b3_dot, b1d))
        b1 = v3.cross(b2, b3)
        x1, x2 = v3.cross(b2_dot, b3), v3.cross(b2, b3_dot)
        b1_dot: V = (x1[0] + x2[0], x1[1] + x2[1], x1[2] + x2[2])
        R_d = v3.from_cols(b1, b2, b3)
        # Omega_d = vee(R_d^T R_d'): components (b3.b2', b1.b3', b2.b1')
        Omega_d: V = (v3.dot(b3, b2_dot), v3.dot(b1, b3_dot), v3.dot(b2, b1_dot))

        e_R = v3.skew_vee(v3.mtm(R_d, R))
        Od = v3.mtv(R, v3.mv(R_d, Omega_d))  # R^T R_d Omega_d
        J = self._J_diag
        Jw: V = (J[0] * w[0], J[1] * w[1], J[2] * w[2])
        gyro = v3.cross(w, Jw)
        wxOd = v3.cross(w, Od)  # hat(Omega) R^T R_d Omega_d
        Od_dot = v3.mtv(R, v3.mv(R_d, self._Od_rate.update(Omega_d, t_s)))  # R^T R_d Omega_d'
        kR, kO = self._kR, self._kOmega
        tau = [
            J[i] * (-kR[i] * e_R[i] - kO[i] * (w[i] - Od[i]))
            + gyro[i]
            - J[i] * (wxOd[i] - Od_dot[i])
            for i in range(3)
        ]
        omega_cmd = [Od[i] - g.k_rot * e_R[i] for i in range(3)]

        return ControlOutput(
            thrust_N=T,
            omega_d_flu_rad_s=np.array(omega_cmd),
            tau_d_flu_N_m=np.array(tau),
            R_ref_enu_flu=np.array(R_d),
            e_x_enu_m=np.array(e_x),
        )
