"""The paper's controller: backstepping position control with a disturbance observer and
attitude control on SO(3) (docs/paper.md section III, re-derived in docs/paper.md §1-3).

World ENU, body FLU, SI units throughout. The controller knows only the nominal vehicle
(``VehicleParams``: mass, inertia); everything else it must observe.

One :meth:`PaperController.step`:

1. position errors ``e_x = x - x_ref``, ``e_v = v - v_ref + 2 K0 e_x``   (docs/paper.md eq. (7a))
2. disturbance observer ``b_est' = m Kb e_v`` (docs/paper.md eq. (11), docs/paper.md §1),
   bounded per axis (anti-windup) and frozen on the ground; with
   ``observer_freeze_when_limited`` also frozen while the commanded force of step 3 is
   tilt- or thrust-limited (conditional integration, a second anti-windup: the loop is open
   there, and what ``e_v`` would integrate is the saturation, not a disturbance)
3. commanded force (docs/paper.md eq. (9) with the sign of ``b_est`` corrected, docs/paper.md §1)::

       F' = m g e3 - b_est + m a_ref - m 2K0 (v - v_ref) - m K e_v - m 2K0 e_x

   tilt-limited, ``T = |F'|``, ``r3_ref = F'/|F'|`` (eq. (12)), Gram-Schmidt (eq. (13))
4. reference body rate from ``F''`` (docs/paper.md §2, the corrected eq. (29)-(31), with
   the planner's jerk and the observer rate). ``R_ref`` is built from the *limited* force,
   so ``F''`` is taken through the limit (chain rule, :func:`_limit_tilt_rate`): then
   ``w_ref`` is the rotation rate of ``R_ref`` as §2 requires, also on the tilt limit or at
   the minimum thrust; the unlimited ``F''`` divided by the small limited ``T`` gave
   reference rates of 100+ rad/s and tumbling in recoveries from large upsets
5. SO(3) attitude control: ``e_R = vee((R_ref^T R - R^T R_ref)/2)``,
   ``w_d = w_ref - k_rot e_R`` (eq. (23)-(24)), and the torque of eq. (28)
   ``tau_d = w x J w + J (w_d' - k_w e_w - 2 e_R)`` (docs/paper.md §3), with
   ``w_d' = w_ref' - k_rot e_R'``.

``w_ref'`` (actuator path only; the rates path sends ``w_d`` and never uses it): the paper
assumes ``R_ref'' = 0``, i.e. ``w_ref' = 0``. docs/paper.md §3 allows a filtered numerical
derivative instead, and this controller uses one when ``omega_ref_rate_lpf_hz > 0``
(``config/gains/*.toml``): the backward difference of ``w_ref`` between control steps,
clamped to ``omega_ref_rate_max_rad_s2`` per component and low-passed at that cutoff
(:class:`companion.control._derivative.FilteredDerivative`). Why it matters: ``w_ref``
carries the feedback ``-m (2K0 + K)(a - a_ref)`` of ``F''`` (docs/paper.md §2); the
horizontal acceleration follows the tilt, so its derivative adds rate damping
``~ (2k0 + k) w`` to the torque loop, which with 50 ms motors is otherwise too lightly
damped for the position gains the rates path carries (``config/gains/default.toml``).
"""

from __future__ import annotations

import math

import numpy as np

from companion.config import GRAVITY_M_S2, PaperGains, VehicleParams
from companion.control import _v3 as v3
from companion.control._derivative import FilteredDerivative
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


def _limit_tilt_rate(F: V, F_dot: V, max_tilt_rad: float, min_thrust_N: float) -> V:
    """Time derivative of ``_limit_tilt(F)`` given ``F' = F_dot`` (chain rule, N/s).

    ``R_ref`` is built from the *limited* force, so its rotation rate (docs/paper.md §2,
    eq. (31)) must come from the derivative of the limited force: where the vertical part
    is held at ``min_thrust_N`` it does not move, and where the tilt is clamped only the
    direction of the horizontal part moves (its length follows the vertical part). Using
    the unlimited ``F''`` there instead divides a large rate by a small thrust.
    """
    held = F[2] <= min_thrust_N
    fz = min_thrust_N if held else F[2]
    dfz = 0.0 if held else F_dot[2]
    h = math.hypot(F[0], F[1])
    tan_max = math.tan(max_tilt_rad)
    h_max = fz * tan_max
    if h <= h_max:
        return (F_dot[0], F_dot[1], dfz)
    ux, uy = F[0] / h, F[1] / h
    dh = ux * F_dot[0] + uy * F_dot[1]
    dux, duy = (F_dot[0] - ux * dh) / h, (F_dot[1] - uy * dh) / h
    dh_max = dfz * tan_max
    return (dux * h_max + ux * dh_max, duy * h_max + uy * dh_max, dfz)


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
    """``R_ref`` with third column ``r3_ref`` and heading kept from ``R`` (docs/paper.md eq. (13)).

    ``r2_ref = normalize(r2 - (r2.r3_ref) r3_ref)``, ``r1_ref = r2_ref x r3_ref``
    (equal to eqs. (13c-d) and always right-handed, docs/paper.md §1). If ``r2`` is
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
    """``e_R = vee((R_ref^T R - R^T R_ref) / 2)`` (docs/paper.md §3)."""
    return vee(R_ref_enu_flu.T @ R_enu_flu)


def so3_attitude_control(
    R_ref: M,
    omega_ref: V,
    R: M,
    omega: V,
    k_rot: float,
    k_omega: float,
    J_diag: list[float],
    omega_ref_dot: V = (0.0, 0.0, 0.0),
) -> tuple[V, V]:
    """The attitude controller on SO(3): ``(w_d, tau_d)`` (docs/paper.md §3).

    * ``e_R = vee((R_ref^T R - R^T R_ref)/2)``, ``w_d = w_ref - k_rot e_R`` (eqs. (23)-(24));
    * ``tau_d = w x J w + J (w_d' - k_w e_w - 2 e_R)`` (eq. (28)) with ``e_w = w - w_d`` and
      ``w_d' = w_ref' - k_rot e_R'``, ``e_R'`` exact (:func:`attitude_error_rate`) and
      ``w_ref' = omega_ref_dot`` (default 0: the paper's ``R_ref'' = 0``). Then
      ``V_att' = -k_w |e_w|^2 - 2 k_rot |e_R|^2`` (exactly when ``omega_ref_dot`` is the
      true derivative of ``w_ref``).

    Rates in body FLU (rad/s), ``omega_ref_dot`` in rad/s^2, ``J_diag`` the diagonal
    inertia (kg m^2), torque in N m.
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
        + J_diag[i]
        * (omega_ref_dot[i] - k_rot * e_R_dot[i] - k_omega * (omega[i] - omega_d[i]) - 2.0 * e_R[i])
        for i in range(3)
    )
    return omega_d, tau  # type: ignore[return-value]


def lyapunov_position(
    e_x_enu_m: Vec3, e_v_enu_m_s: Vec3, e_b_enu_m_s2: Vec3, gains: PaperGains
) -> float:
    """``V_pos2`` of docs/paper.md eq. (10): ``|e_v|^2/2 + e_x^T K0 e_x + e_b^T Kb^-1 e_b / 2``.

    ``e_v`` is the backstepping velocity error of eq. (7a); ``e_b = (b_est - b)/m``.
    """
    v = 0.5 * float(e_v_enu_m_s @ e_v_enu_m_s) + float(e_x_enu_m @ (gains.k0 * e_x_enu_m))
    kb = np.where(gains.kb > 0.0, gains.kb, np.inf)
    return v + 0.5 * float(np.sum(e_b_enu_m_s2**2 / kb))


def lyapunov_attitude(
    R_enu_flu: Mat3, R_ref_enu_flu: Mat3, omega_flu_rad_s: Vec3, omega_d_flu_rad_s: Vec3
) -> float:
    """``V_att`` of docs/paper.md eq. (27): ``|e_w|^2/2 + 3 - tr(R R_ref^T)``."""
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
        # coefficients of F' and F'' (docs/paper.md §1-2)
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
        self._tan_max_tilt = math.tan(gains.max_tilt_rad)
        # w_ref' (module docstring, docs/paper.md §3)
        self._w_ref_rate = FilteredDerivative(
            gains.omega_ref_rate_lpf_hz, gains.omega_ref_rate_max_rad_s2 or math.inf
        )

    @property
    def b_est_enu_N(self) -> Vec3:
        """Disturbance estimate ``b_est`` (N, world ENU)."""
        return np.array(self._b)

    def velocity_error(self, state: VehicleState, ref: Reference) -> Vec3:
        """``e_v = v - v_ref + 2 K0 e_x`` (docs/paper.md eq. (7a)), for diagnostics and tests."""
        return np.asarray(
            state.v_enu_m_s - ref.v_enu_m_s + self._two_k0 * (state.p_enu_m - ref.p_enu_m)
        )

    def reset(self) -> None:
        self._b = [0.0, 0.0, 0.0]
        self._t_prev = None
        self._w_ref_rate.reset()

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
        w: V = tuple(state.omega_flu_rad_s.tolist())
        R: M = tuple(map(tuple, state.R_enu_flu.tolist()))  # type: ignore[assignment]
        p_r = ref.p_enu_m.tolist()
        v_r = ref.v_enu_m_s.tolist()
        a_r = ref.a_enu_m_s2.tolist()
        j_r = ref.j_enu_m_s3.tolist()

        e_x = [p[i] - p_r[i] for i in range(3)]
        dv = [v[i] - v_r[i] for i in range(3)]
        e_v = [dv[i] + two_k0[i] * e_x[i] for i in range(3)]  # docs/paper.md eq. (7a)

        # docs/paper.md eq. (11): b_est' = m Kb e_v, bounded per axis, frozen on the ground;
        # no integration into a bound (anti-windup). With observer_freeze_when_limited it is
        # also frozen while the commanded force is tilt- or thrust-limited (conditional
        # integration: the loop is open there, what it would integrate is not a disturbance).
        observing = not on_ground or g.observer_on_ground
        b = self._b
        if observing and g.observer_freeze_when_limited:
            fx = m * a_r[0] - b[0] - c_ev[0] * dv[0] - c_ex[0] * e_x[0]
            fy = m * a_r[1] - b[1] - c_ev[1] * dv[1] - c_ex[1] * e_x[1]
            fz = m * (GRAVITY_M_S2 + a_r[2]) - b[2] - c_ev[2] * dv[2] - c_ex[2] * e_x[2]
            if fz <= g.min_thrust_N or math.hypot(fx, fy) > fz * self._tan_max_tilt:
                observing = False
        b_dot = [0.0, 0.0, 0.0]
        if observing:
            b_max = g.b_est_max_N
            for i in range(3):
                b_dot[i] = m * kb[i] * e_v[i]
                if dt > 0.0:
                    b[i] = min(b_max, max(-b_max, b[i] + b_dot[i] * dt))
                if abs(b[i]) >= b_max:
                    b_dot[i] = 0.0

        # docs/paper.md eq. (9) with -b_est (docs/paper.md §1), expanded:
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

        # docs/paper.md §2: F'' = m j_ref - m (2K0 + K)(a - a_ref) - 2m (K K0 + K0)(v - v_ref)
        #                          - b_est'
        F_dot0: V = tuple(
            m * j_r[i] - c_ev[i] * (a[i] - a_r[i]) - c_ex[i] * dv[i] - b_dot[i] for i in range(3)
        )
        # ... of the tilt-limited force actually used (equal to F'' when no limit is active)
        F_dot = _limit_tilt_rate(F0, F_dot0, g.max_tilt_rad, g.min_thrust_N)
        h = v3.mtv(R_ref, F_dot)
        psi = math.atan2(R[1][0], R[0][0])
        omega_ref: V = (-h[1] / T, h[0] / T, g.k_yaw * wrap_angle(ref.yaw_enu_rad - psi))  # (31)

        omega_ref_dot = self._w_ref_rate.update(omega_ref, t_s)  # docs/paper.md §3
        omega_d, tau = so3_attitude_control(
            R_ref, omega_ref, R, w, g.k_rot, g.k_omega, self._J_diag, omega_ref_dot
        )

        return ControlOutput(
            thrust_N=T,
            omega_d_flu_rad_s=np.array(omega_d),
            tau_d_flu_N_m=np.array(tau),
            R_ref_enu_flu=np.array(R_ref),
            e_x_enu_m=np.array(e_x),
            b_est_enu_N=np.array(b),
        )
