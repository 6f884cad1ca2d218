"""The paper's controller: backstepping position control with a disturbance observer and
attitude control on SO(3) (PAPER.md section III, re-derived in PAPER-NOTES.md §1-3).

World ENU, body FLU, SI units throughout. The controller knows only the nominal vehicle
(``VehicleParams``: mass, inertia); everything else it must observe.

One :meth:`PaperController.step`:

1. position errors ``e_x = x - x_ref``, ``e_v = v - v_ref + 2 K0 e_x``   (PAPER.md eq. (7a))
2. disturbance observer ``b_est' = m Kb e_v`` (PAPER.md eq. (11), PAPER-NOTES.md §1),
   bounded per axis (anti-windup) and frozen on the ground
3. commanded force (PAPER.md eq. (9) with the sign of ``b_est`` corrected, PAPER-NOTES §1)::

       F' = m g e3 - b_est + m a_ref - m 2K0 (v - v_ref) - m K e_v - m 2K0 e_x

   tilt-limited, ``T = |F'|``, ``r3_ref = F'/|F'|`` (eq. (12)), Gram-Schmidt (eq. (13))
4. reference body rate from ``F''`` (PAPER-NOTES.md §2, the corrected eq. (29)-(31), with
   the planner's jerk and the observer rate)
5. SO(3) attitude control: ``e_R = vee((R_ref^T R - R^T R_ref)/2)``,
   ``w_d = w_ref - k_rot e_R`` (eq. (23)-(24)), and the torque of eq. (28)
   ``tau_d = w x J w + J (w_d' - k_w e_w - 2 e_R)`` (PAPER-NOTES.md §3).
"""

from __future__ import annotations

import math

import numpy as np

from companion.config import GRAVITY_M_S2, PaperGains, VehicleParams
from companion.control import _v3 as v3
from companion.control._v3 import M, V
from companion.frames import Mat3, Vec3, vee, wrap_angle
from companion.types import ControlOutput, Reference, VehicleState

#: Longest step the observer integrates at once (s): a stalled caller must not wind it up.
MAX_DT_S = 0.05


def _limit_tilt(F: V, max_tilt_rad: float, min_thrust_N: float) -> V:
    fz = max(F[2], min_thrust_N)
    h = math.hypot(F[0], F[1])
    h_max = fz * math.tan(max_tilt_rad)
    if h <= h_max:
        return (F[0], F[1], fz)
    k = h_max / h
    return (F[0] * k, F[1] * k, fz)


def limit_tilt(F_enu_N: Vec3, max_tilt_rad: float, min_thrust_N: float) -> Vec3:
    """Clamp a commanded force so it points at most ``max_tilt_rad`` from world up.

    The vertical component is kept (at least ``min_thrust_N``, so a free-fall command
    still has a direction); the horizontal part is shortened.
    """
    F = (float(F_enu_N[0]), float(F_enu_N[1]), float(F_enu_N[2]))
    return np.array(_limit_tilt(F, max_tilt_rad, min_thrust_N))


def _gram_schmidt(r3: V, R: M) -> M:
    r2 = v3.col(R, 1)
    d = v3.dot(r2, r3)
    c = (r2[0] - d * r3[0], r2[1] - d * r3[1], r2[2] - d * r3[2])
    n = v3.norm(c)
    if n > 1e-6:
        r2_ref = v3.scale(c, 1.0 / n)
        r1_ref = v3.cross(r2_ref, r3)
    else:  # r2 parallel to r3_ref (a 90 deg roll): project r1 instead
        r1 = v3.col(R, 0)
        d = v3.dot(r1, r3)
        c = (r1[0] - d * r3[0], r1[1] - d * r3[1], r1[2] - d * r3[2])
        r1_ref = v3.scale(c, 1.0 / v3.norm(c))
        r2_ref = v3.cross(r3, r1_ref)
    return v3.from_cols(r1_ref, r2_ref, r3)


def gram_schmidt_reference(r3_ref: Vec3, R_enu_flu: Mat3) -> Mat3:
    """``R_ref`` with third column ``r3_ref`` and heading kept from ``R`` (PAPER.md eq. (13)).

    ``r2_ref = normalize(r2 - (r2.r3_ref) r3_ref)``, ``r1_ref = r2_ref x r3_ref``
    (equal to eqs. (13c-d) and always right-handed, PAPER-NOTES.md §1). If ``r2`` is
    parallel to ``r3_ref`` (a 90 deg roll), ``r1`` is projected instead.
    """
    r3 = (float(r3_ref[0]), float(r3_ref[1]), float(r3_ref[2]))
    return np.array(_gram_schmidt(r3, tuple(map(tuple, np.asarray(R_enu_flu).tolist()))))  # type: ignore[arg-type]


def attitude_error_rate(A: M, omega: V, omega_ref: V) -> V:
    """``e_R'`` for ``A = R_ref^T R`` with ``R' = R Q(w)`` and ``R_ref' = R_ref Q(w_ref)``.

    ``A' = A Q(w) - Q(w_ref) A``; with ``Q(x)B + B^T Q(x) = Q((tr B I - B) x)`` the skew
    part gives ``e_R' = ((tr A I - A^T) w - (tr A I - A) w_ref) / 2``.
    """
    tr = A[0][0] + A[1][1] + A[2][2]
    out = []
    for i in range(3):
        s = tr * (omega[i] - omega_ref[i])
        for k in range(3):
            s -= A[k][i] * omega[k] - A[i][k] * omega_ref[k]
        out.append(0.5 * s)
    return (out[0], out[1], out[2])


def attitude_error(R_enu_flu: Mat3, R_ref_enu_flu: Mat3) -> Vec3:
    """``e_R = vee((R_ref^T R - R^T R_ref) / 2)`` (PAPER-NOTES.md §3)."""
    return vee(R_ref_enu_flu.T @ R_enu_flu)


def so3_attitude_control(
    R_ref: M, omega_ref: V, R: M, omega: V, k_rot: float, k_omega: float, J_diag: list[float]
) -> tuple[V, V]:
    """The attitude controller on SO(3): ``(w_d, tau_d)`` (PAPER-NOTES.md §3).

    * ``e_R = vee((R_ref^T R - R^T R_ref)/2)``, ``w_d = w_ref - k_rot e_R`` (eqs. (23)-(24));
    * ``tau_d = w x J w + J (w_d' - k_w e_w - 2 e_R)`` (eq. (28)) with ``e_w = w - w_d`` and
      ``w_d' = w_ref' - k_rot e_R'``, ``w_ref' = 0`` (the paper's ``R_ref'' = 0``) and ``e_R'``
      exact (:func:`attitude_error_rate`). Then ``V_att' = -k_w |e_w|^2 - 2 k_rot |e_R|^2``.

    Rates in body FLU (rad/s), ``J_diag`` the diagonal inertia (kg m^2), torque in N m.
    """
    A = v3.mtm(R_ref, R)
    e_R = v3.skew_vee(A)
    omega_d = (
        omega_ref[0] - k_rot * e_R[0],
        omega_ref[1] - k_rot * e_R[1],
        omega_ref[2] - k_rot * e_R[2],
    )
    e_R_dot = attitude_error_rate(A, omega, omega_ref)
    Jw: V = (J_diag[0] * omega[0], J_diag[1] * omega[1], J_diag[2] * omega[2])
    gyro = v3.cross(omega, Jw)
    tau = tuple(
        gyro[i]
        + J_diag[i] * (-k_rot * e_R_dot[i] - k_omega * (omega[i] - omega_d[i]) - 2.0 * e_R[i])
        for i in range(3)
    )
    return omega_d, tau  # type: ignore[return-value]


def lyapunov_position(
    e_x_enu_m: Vec3, e_v_enu_m_s: Vec3, e_b_enu_m_s2: Vec3, gains: PaperGains
) -> float:
    """``V_pos2`` of PAPER.md eq. (10): ``|e_v|^2/2 + e_x^T K0 e_x + e_b^T Kb^-1 e_b / 2``.

    ``e_v`` is the backstepping velocity error of eq. (7a); ``e_b = (b_est - b)/m``.
    """
    v = 0.5 * float(e_v_enu_m_s @ e_v_enu_m_s) + float(e_x_enu_m @ (gains.k0 * e_x_enu_m))
    kb = np.where(gains.kb > 0.0, gains.kb, np.inf)
    return v + 0.5 * float(np.sum(e_b_enu_m_s2**2 / kb))


def lyapunov_attitude(
    R_enu_flu: Mat3, R_ref_enu_flu: Mat3, omega_flu_rad_s: Vec3, omega_d_flu_rad_s: Vec3
) -> float:
    """``V_att`` of PAPER.md eq. (27): ``|e_w|^2/2 + 3 - tr(R R_ref^T)``."""
    e_w = omega_flu_rad_s - omega_d_flu_rad_s
    return 0.5 * float(e_w @ e_w) + 3.0 - float(np.trace(R_enu_flu @ R_ref_enu_flu.T))


class PaperController:
    """The paper's position + attitude controller (see the module docstring).

    ``step`` returns both command paths: ``omega_d`` + thrust for PX4 attitude-rate
    setpoints, and ``tau_d`` + thrust for the actuator path (then :mod:`allocation`).
    """

    name = "paper"

    def __init__(self, vehicle: VehicleParams, gains: PaperGains) -> None:
        self.vehicle = vehicle
        self.gains = gains
        self.m = vehicle.mass_kg
        self.J = vehicle.J_kg_m2
        self._two_k0 = 2.0 * gains.k0
        self._k = gains.k.copy()
        self._kb = gains.kb.copy()
        # coefficients of F' and F'' (PAPER-NOTES.md §1-2)
        self._c_ev = self.m * (
            self._two_k0 + self._k
        )  # on (v - v_ref) in F'; on (a - a_ref) in F''
        self._c_ex = self.m * 2.0 * (self._k * gains.k0 + gains.k0)  # on e_x in F'; on e_x' in F''
        self._two_k0_t = self._two_k0.tolist()
        self._c_ev_t = self._c_ev.tolist()
        self._c_ex_t = self._c_ex.tolist()
        self._kb_t = self._kb.tolist()
        self._J_diag = [float(x) for x in vehicle.inertia_kg_m2]
        self._b = [0.0, 0.0, 0.0]
        self._t_prev: float | None = None

    @property
    def b_est_enu_N(self) -> Vec3:
        """Disturbance estimate ``b_est`` (N, world ENU)."""
        return np.array(self._b)

    def velocity_error(self, state: VehicleState, ref: Reference) -> Vec3:
        """``e_v = v - v_ref + 2 K0 e_x`` (PAPER.md eq. (7a)), for diagnostics and tests."""
        return np.asarray(
            state.v_enu_m_s - ref.v_enu_m_s + self._two_k0 * (state.p_enu_m - ref.p_enu_m)
        )

    def reset(self) -> None:
        self._b = [0.0, 0.0, 0.0]
        self._t_prev = None

    def step(
        self, state: VehicleState, ref: Reference, t_s: float, *, on_ground: bool = False
    ) -> ControlOutput:
        g = self.gains
        m = self.m
        dt = 0.0 if self._t_prev is None else min(max(t_s - self._t_prev, 0.0), MAX_DT_S)
        self._t_prev = t_s
        two_k0, c_ev, c_ex, kb = self._two_k0_t, self._c_ev_t, self._c_ex_t, self._kb_t

        p = state.p_enu_m.tolist()
        v = state.v_enu_m_s.tolist()
        a = state.a_enu_m_s2.tolist()
        w: V = tuple(state.omega_flu_rad_s.tolist())  # type: ignore[assignment]
        R: M = tuple(map(tuple, state.R_enu_flu.tolist()))  # type: ignore[assignment]
        p_r = ref.p_enu_m.tolist()
        v_r = ref.v_enu_m_s.tolist()
        a_r = ref.a_enu_m_s2.tolist()
        j_r = ref.j_enu_m_s3.tolist()

        e_x = [p[i] - p_r[i] for i in range(3)]
        dv = [v[i] - v_r[i] for i in range(3)]
        e_v = [dv[i] + two_k0[i] * e_x[i] for i in range(3)]  # PAPER.md eq. (7a)

        # PAPER.md eq. (11): b_est' = m Kb e_v, bounded per axis, frozen on the ground;
        # no integration into a bound (anti-windup).
        observing = not on_ground or g.observer_on_ground
        b = self._b
        b_dot = [0.0, 0.0, 0.0]
        if observing:
            b_max = g.b_est_max_N
            for i in range(3):
                b_dot[i] = m * kb[i] * e_v[i]
                if dt > 0.0:
                    b[i] = min(b_max, max(-b_max, b[i] + b_dot[i] * dt))
                if abs(b[i]) >= b_max:
                    b_dot[i] = 0.0

        # PAPER.md eq. (9) with -b_est (PAPER-NOTES.md §1), expanded:
        # F' = m g e3 - b_est + m a_ref - m (2K0 + K)(v - v_ref) - 2 m (K K0 + K0) e_x
        F0: V = (
            m * a_r[0] - b[0] - c_ev[0] * dv[0] - c_ex[0] * e_x[0],
            m * a_r[1] - b[1] - c_ev[1] * dv[1] - c_ex[1] * e_x[1],
            m * (GRAVITY_M_S2 + a_r[2]) - b[2] - c_ev[2] * dv[2] - c_ex[2] * e_x[2],
        )
        F = _limit_tilt(F0, g.max_tilt_rad, g.min_thrust_N)
        T = v3.norm(F)
        r3_ref = v3.scale(F, 1.0 / T)  # eq. (12)
        R_ref = _gram_schmidt(r3_ref, R)  # eq. (13)

        # PAPER-NOTES.md §2: F'' = m j_ref - m (2K0 + K)(a - a_ref) - 2m (K K0 + K0)(v - v_ref)
        #                          - b_est'
        F_dot: V = tuple(  # type: ignore[assignment]
            m * j_r[i] - c_ev[i] * (a[i] - a_r[i]) - c_ex[i] * dv[i] - b_dot[i] for i in range(3)
        )
        h = v3.mtv(R_ref, F_dot)
        psi = math.atan2(R[1][0], R[0][0])
        omega_ref: V = (-h[1] / T, h[0] / T, g.k_yaw * wrap_angle(ref.yaw_enu_rad - psi))  # (31)

        omega_d, tau = so3_attitude_control(
            R_ref, omega_ref, R, w, g.k_rot, g.k_omega, self._J_diag
        )

        return ControlOutput(
            thrust_N=T,
            omega_d_flu_rad_s=np.array(omega_d),
            tau_d_flu_N_m=np.array(tau),
            R_ref_enu_flu=np.array(R_ref),
            e_x_enu_m=np.array(e_x),
            b_est_enu_N=np.array(b),
        )
