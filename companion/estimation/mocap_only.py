"""The mocap-only filter: the fallback while there is no IMU (not yet, or lost).

Owns one state (an :data:`~._state.Entry`: a :class:`~._state.KinematicState` as a plain
tuple) at the newest fused mocap stamp and its shared per-axis covariances. Order checks,
gating decisions and mode switches belong to
:class:`~companion.estimation.estimator.StateEstimator`.

Model
-----
A constant-acceleration Kalman filter per axis on ``(p, v, a)`` (world ENU) driven by white
jerk (density ``mocap_only_jerk_m_s3_rthz``), and a constant-rate filter on attitude
``(th, omega)`` (body frame) driven by white angular acceleration
(``mocap_only_angular_accel_rad_s2_rthz``); again one covariance shared by the three axes
(:mod:`._math`). Prediction over ``d`` seconds::

    p <- p + v d + a d^2 / 2,   v <- v + a d,   q <- q ⊗ Exp(omega d)

Measurement ``z_p = p + n_p``, ``z_q = q ⊗ Exp(n_q)`` with the body-frame innovation
``e = Log(q^* ⊗ z_q)``; the attitude update is ``q <- q ⊗ Exp(c0 e)``, ``omega <- omega + c1 e``.
``estimate(t)`` predicts from the last mocap stamp to ``t``, which compensates the delay in
this mode as well. On a sustained offset the state jumps to the mocap pose, and velocity and
acceleration turn with the attitude jump (as for a moved mocap frame).
"""

from __future__ import annotations

import math

from companion.config import EstimatorParams
from companion.estimation._math import (
    Cov2,
    Cov3,
    cov2_predict,
    cov2_update,
    cov3_predict,
    cov3_update,
    qexp,
    qlog,
    qmul,
    qrot,
)
from companion.estimation._state import (
    EMPTY,
    FUSE,
    REJECT,
    RESET,
    T_S,
    TOO_OLD,
    Entry,
    Gate,
    KinematicState,
)

_sqrt = math.sqrt
_Vec3 = tuple[float, float, float]
_Quat = tuple[float, float, float, float]


class MocapOnlyFilter:
    """Constant-acceleration / constant-rate filter on mocap poses (module docstring).

    :meth:`start` (or :meth:`take_over`) it, then :meth:`correct` with every mocap sample.
    Not thread-safe.
    """

    def __init__(self, params: EstimatorParams) -> None:
        self._params = params
        self._qj = params.mocap_only_jerk_m_s3_rthz**2
        self._qal = params.mocap_only_angular_accel_rad_s2_rthz**2
        self._r_p = params.mocap_position_noise_m**2
        self._r_q = params.mocap_attitude_noise_rad**2
        self.clear()

    def clear(self) -> None:
        """Forget the state."""
        self._state: Entry = EMPTY  # at the newest mocap stamp used (or the start)
        #: Distance (m) the position moved at the latest :data:`RESET` (from the state
        #: predicted to the sample's stamp to the pose).
        self.reset_jump_m = math.nan
        # shared per-axis covariances of (p, v, a) and (th, omega)
        self._P: Cov3 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._Pq: Cov2 = (0.0, 0.0, 0.0)

    # --- start ------------------------------------------------------------------------

    def start(self, state: KinematicState, velocity_std_m_s: float) -> None:
        """Start from ``state``: position and attitude as uncertain as one mocap sample,
        velocity ``velocity_std_m_s``, acceleration and body rate ``initial_*_std``."""
        pr = self._params
        self._state = state
        self._P = (self._r_p, 0.0, 0.0, velocity_std_m_s**2, 0.0, pr.initial_accel_std_m_s2**2)
        self._Pq = (self._r_q, 0.0, pr.initial_rate_std_rad_s**2)

    def take_over(self, state: KinematicState, P_pv: Cov3, P_th: Cov2) -> None:
        """Start from the inertial filter's newest ``state`` and its covariances: their
        position/velocity and attitude parts are kept, the acceleration and body-rate
        uncertainties start at ``initial_*_std``."""
        pr = self._params
        self._state = state
        P00, P01, _, P11, _, _ = P_pv
        self._P = (P00, P01, 0.0, P11, 0.0, pr.initial_accel_std_m_s2**2)
        A00, _, _ = P_th
        self._Pq = (A00, 0.0, pr.initial_rate_std_rad_s**2)

    # --- prediction -------------------------------------------------------------------

    def predicted(self, t: float) -> tuple[_Vec3, _Vec3, _Quat, Cov3, Cov2]:
        """Position, velocity, attitude and the covariances of ``(p, v, a)`` and
        ``(th, omega)`` predicted to ``t`` (forward, or back when the IMU arrives later than
        the mocap: a slower link, a backlog), at most ``max_extrapolation_s`` either way;
        the uncertainty grows whichever way (``|d|``: conservative back)."""
        (tc, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax, ay, az, wx, wy, wz) = self._state
        xmax = self._params.max_extrapolation_s
        d = min(max(t - tc, -xmax), xmax)
        h = 0.5 * d * d
        p = (px + vx * d + ax * h, py + vy * d + ay * h, pz + vz * d + az * h)
        v = (vx + ax * d, vy + ay * d, vz + az * d)
        q = qmul(qw, qx, qy, qz, *qexp(wx * d, wy * d, wz * d))
        P = cov3_predict(self._P, abs(d), 0.0, self._qj)
        A = cov2_predict(self._Pq, abs(d), 0.0, self._qal)
        return p, v, q, P, A

    @property
    def t_s(self) -> float:
        """Stamp of the state (s): the newest mocap sample used, or the start."""
        return self._state[T_S]

    def output_state(self) -> Entry:
        """The state an output is predicted from."""
        return self._state

    def variances(self, now_s: float) -> tuple[float, float]:
        """Per-axis position (m^2) and attitude (rad^2) variances predicted to ``now_s``
        (not back before the state)."""
        d = max(0.0, now_s - self.t_s)
        pos_var, _, _, _, _, _ = cov3_predict(self._P, d, 0.0, self._qj)
        att_var, _, _ = cov2_predict(self._Pq, d, 0.0, self._qal)
        return pos_var, att_var

    # --- mocap ------------------------------------------------------------------------

    def correct(
        self,
        t: float,
        zx: float,
        zy: float,
        zz: float,
        zw: float,
        zqx: float,
        zqy: float,
        zqz: float,
        gate: Gate,
    ) -> int:
        """Fuse the mocap pose ``z`` (ENU, m) / ``zq`` (``q_enu_flu``, unit) stamped ``t``.

        Returns :data:`FUSE`, :data:`REJECT` or :data:`RESET` as ``gate`` decided, or
        :data:`TOO_OLD` (not after the state, e.g. older than a ``reset(state)``).
        """
        (tc, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax, ay, az, wx, wy, wz) = self._state
        d = t - tc
        if d <= 0.0:
            return TOO_OLD
        h = 0.5 * d * d
        px, py, pz = px + vx * d + ax * h, py + vy * d + ay * h, pz + vz * d + az * h
        vx, vy, vz = vx + ax * d, vy + ay * d, vz + az * d
        qw, qx, qy, qz = qmul(qw, qx, qy, qz, *qexp(wx * d, wy * d, wz * d))
        P = cov3_predict(self._P, d, 0.0, self._qj)
        A = cov2_predict(self._Pq, d, 0.0, self._qal)
        yx, yy, yz = zx - px, zy - py, zz - pz
        # body-frame attitude innovation e = Log(q^* ⊗ z)
        ex, ey, ez = qlog(
            qw * zw + qx * zqx + qy * zqy + qz * zqz,
            qw * zqx - qx * zw - qy * zqz + qz * zqy,
            qw * zqy + qx * zqz - qy * zw - qz * zqx,
            qw * zqz - qx * zqy + qy * zqx - qz * zw,
        )
        P00, _, _, P11, P12, P22 = P
        A00, _, A11 = A
        verdict = gate(yx, yy, yz, ex, ey, ez, P00 + self._r_p, A00 + self._r_q)
        if verdict == REJECT:
            return REJECT
        if verdict == RESET:
            # sustained offset: jump to the pose; velocity and acceleration turn with it
            dw, dx, dy, dz = qmul(zw, zqx, zqy, zqz, qw, -qx, -qy, -qz)
            vx, vy, vz = qrot(dw, dx, dy, dz, vx, vy, vz)
            ax, ay, az = qrot(dw, dx, dy, dz, ax, ay, az)
            self._state = (t, zx, zy, zz, vx, vy, vz, zw, zqx, zqy, zqz, ax, ay, az, wx, wy, wz)
            self._P = (self._r_p, 0.0, 0.0, P11, P12, P22)
            self._Pq = (self._r_q, 0.0, A11)
            self.reset_jump_m = math.hypot(yx, yy, yz)
            return RESET
        k0, k1, k2, self._P = cov3_update(P, self._r_p)
        c0, c1, self._Pq = cov2_update(A, self._r_q)
        qw, qx, qy, qz = qmul(qw, qx, qy, qz, *qexp(c0 * ex, c0 * ey, c0 * ez))
        n = 1.0 / _sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self._state = (
            t,
            px + k0 * yx,
            py + k0 * yy,
            pz + k0 * yz,
            vx + k1 * yx,
            vy + k1 * yy,
            vz + k1 * yz,
            qw * n,
            qx * n,
            qy * n,
            qz * n,
            ax + k2 * yx,
            ay + k2 * yy,
            az + k2 * yz,
            wx + c1 * ex,
            wy + c1 * ey,
            wz + c1 * ez,
        )
        return FUSE
