"""State estimator: delayed motion-capture poses fused with the flight controller's IMU.

Pure (no I/O, no clock): time is the sample stamps and the ``t_s`` argument of
:meth:`StateEstimator.estimate`, all on the receiver's monotonic clock. World ENU, body FLU,
quaternions (w, x, y, z) as in :mod:`companion.frames`. Why it matters: with a filter on
mocap alone and 8 ms of latency the paper controller's figure-eight error grows from 0.8 cm
to 5 cm (FACTS.md, "Where tracking error comes from"); the controller also needs the
kinematic acceleration ``a = dv/dt`` (PAPER-NOTES.md §2, ``F''``).

Inputs
------
* :class:`~companion.types.MocapSample` -- position and attitude, stamped with the time of
  *measurement* (so a sample arrives ``latency`` after its stamp), ~120 Hz, with dropouts.
* :class:`~companion.types.ImuSample` -- gyro ``omega_m`` (rad/s) and specific force ``f_m``
  (m/s^2), body FLU, at any (irregular) rate.

Two modes
---------
**Inertial** (IMU present). Nominal state ``p, v`` (ENU), ``q_enu_flu``, accelerometer bias
``b_a`` and gyro bias ``b_g`` (FLU). Each IMU sample propagates it (strapdown, trapezoidal)::

    q <- q ⊗ Exp((omega_prev + omega_m)/2 - b_g) dt)
    a  = R(q) (f_m - b_a) - g e3                  kinematic acceleration, ENU
    v <- v + (a_prev + a) dt / 2
    p <- p + v_prev dt + (2 a_prev + a) dt^2 / 6

An error-state Kalman filter corrects it from mocap. Its error state per world axis is
``(dp, dv, da)`` with ``da = R (b_a_hat - b_a)`` the acceleration error that a bias error
causes, and ``(dth, dw)`` with ``dth`` the world-frame attitude error
(``R_true = Exp(dth) R_hat``) and ``dw = R (b_g_hat - b_g)``::

    dp' = dv,  dv' = da + n_a,  da' = n_ba          (white accel noise, bias random walk)
    dth' = dw + n_g,  dw' = n_bg                    (white gyro noise, bias random walk)

The error dynamics are identical for the three axes, so one 3x3 and one 2x2 covariance are
shared by x, y and z (the measurement noise is isotropic too). This is exact for the
position/velocity part; for the biases it treats ``R`` as constant over the filter's memory
(the bias is stored in the body frame and rotated with ``R`` at each update, so a constant
body bias is still tracked while the vehicle yaws). The covariance depends only on time,
not on the state, so it is propagated in closed form from one mocap stamp to the next and
never touches the IMU path. Measurement: ``z_p = p + n_p``, ``z_q = Exp(n_q) q``
(``n_p ~ sigma_p``, ``n_q ~ sigma_q`` per axis). Attitude correction is multiplicative
(``q <- Exp(K_th e) ⊗ q``, ``e = Log(z_q ⊗ q^*)``), which is a complementary filter whose
gain and gyro-bias integral gain come from the Kalman covariance.

**Delay compensation.** A ring buffer keeps the nominal state at every IMU stamp. A mocap
sample stamped ``t_m`` is compared with the buffered state interpolated at ``t_m``; the
correction ``dx(t_m) = K y`` is then carried to every newer buffered state ``t_j`` (and so
to "now") with the error-state transition ``Phi(t_j - t_m)``::

    dp_j = (k0 + k1 tau + k2 tau^2 / 2) y,   dv_j = (k1 + k2 tau) y,   tau = t_j - t_m
    dth_j = (c0 + c1 tau) e   (q_j <- Exp(dth_j) ⊗ q_j)

This equals correcting the state at ``t_m`` and re-integrating the IMU samples up to now at
a fraction of the cost (a few dozen float operations per buffered sample newer than
``t_m``): exactly for position, velocity and the biases; for attitude to first order. The
velocity change that the attitude correction would cause over the latency,
``c0 e x (R f) tau``, is left out: with gated corrections of ~1e-4 rad it is ~1e-5 m/s.

**Mocap-only** (no IMU yet, or the IMU lost for ``imu_timeout_s``): a constant-acceleration
Kalman filter per axis on ``(p, v, a)`` driven by white jerk, and a constant-rate filter on
attitude ``(th, omega)`` (body frame) driven by white angular acceleration; again one shared
covariance. ``estimate(t)`` predicts from the last mocap stamp to ``t``, which compensates the
delay in this mode as well. Switching to inertial (first IMU sample) starts the inertial
filter from this state; losing the IMU starts this filter from the inertial state.

Outputs (``estimate(t)``)
-------------------------
``p, v, q`` predicted from the newest state to ``t`` (at most ``max_extrapolation_s``),
acceleration ``a = R (f - b_a) - g e3`` low-passed at ``accel_lpf_hz`` (first order, dt
aware), body rate ``omega_m - b_g`` low-passed at ``rate_lpf_hz`` (0 = raw).

Robustness at the entry
-----------------------
Samples are rejected and counted (:class:`EstimatorStats`) when non-finite, when the
quaternion norm is off by more than ``quaternion_norm_tolerance`` (smaller deviations are
normalised), for a duplicate or out-of-order stamp, for an IMU value beyond the sensor's
full scale, for a mocap stamp older than the buffer, and by the innovation gate:
``|y| > max(gate_sigma sqrt(S), position_gate_min_m)`` (and the same for attitude). A gated
sample never moves the estimate. When ``reset_after_rejections`` consecutive gated samples
agree with each other (successive innovations within ``reset_consistency_m`` /
``reset_consistency_rad``), the offset is real (the mocap frame moved, the filter diverged):
the last of them resets position and attitude to the mocap pose; velocity and acceleration
are turned by the attitude jump (as for a moved mocap frame), biases are kept. Random
outliers do not agree with each other and never reset.

Tuning (``config/estimator.toml``)
----------------------------------
``*_rthz`` are noise densities (unit/sqrt(Hz)); a sampled white noise of standard deviation
sigma at rate f has density sigma/sqrt(f). The IMU densities are deliberately larger than a
datasheet's, for vibration: larger accel/gyro noise means more trust in mocap (more of its
noise passes, less drift during dropouts); larger bias walks mean faster, noisier bias
estimates. With the shipped values, 1 mm / 0.3 deg mocap at 120 Hz and the IMU at 250 Hz,
the steady-state position gain is 0.16 per mocap sample and the attitude gain 0.018; the
1-sigma are 0.4 mm, 6 mm/s, 0.04 deg, 0.015 m/s^2 (accel bias) and 0.001 rad/s (gyro bias).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import GRAVITY_M_S2, EstimatorParams
from companion.frames import matrix_to_quat
from companion.types import ImuSample, MocapSample, VehicleState

__all__ = [
    "EstimatorHealth",
    "EstimatorNotReady",
    "EstimatorStats",
    "StateEstimator",
]

_G = GRAVITY_M_S2
_sqrt = math.sqrt
_isfinite = math.isfinite

#: Mode names (``StateEstimator.mode``).
MODE_NONE = "uninitialised"
MODE_MOCAP_ONLY = "mocap_only"
MODE_INERTIAL = "inertial"

# Layout of one buffered inertial state (a tuple of 17 floats):
# t, p(3) ENU m, v(3) ENU m/s, q(4) enu_flu, a(3) ENU m/s^2 (kinematic), omega(3) FLU rad/s
# (bias-corrected). a and omega are those at the stamp; used to interpolate within a step.
_Entry = tuple[float, ...]
_EMPTY: _Entry = (-math.inf,) + (0.0,) * 16

Cov3 = tuple[float, float, float, float, float, float]  # P00, P01, P02, P11, P12, P22
Cov2 = tuple[float, float, float]  # P00, P01, P11


class EstimatorNotReady(RuntimeError):
    """``estimate()`` was called before the first accepted mocap sample."""


@dataclass(frozen=True, slots=True)
class EstimatorStats:
    """Counts of samples accepted and rejected, by reason, since construction."""

    mocap_accepted: int
    mocap_resets: int  # sustained offset: reset to the mocap pose (not counted as accepted)
    mocap_rejected_nonfinite: int
    mocap_rejected_bad_quaternion: int
    mocap_rejected_duplicate: int
    mocap_rejected_out_of_order: int
    mocap_rejected_too_old: int  # older than the IMU buffer
    mocap_rejected_gated: int  # innovation outside the gate
    imu_accepted: int
    imu_rejected_nonfinite: int
    imu_rejected_out_of_range: int
    imu_rejected_duplicate: int
    imu_rejected_out_of_order: int
    imu_rejected_too_old: int  # older than the mocap-only state (a late backlog)
    imu_gaps: int  # the IMU went silent for longer than imu_timeout_s
    mode_switches: int

    @property
    def mocap_rejected(self) -> int:
        return (
            self.mocap_rejected_nonfinite
            + self.mocap_rejected_bad_quaternion
            + self.mocap_rejected_duplicate
            + self.mocap_rejected_out_of_order
            + self.mocap_rejected_too_old
            + self.mocap_rejected_gated
        )

    @property
    def imu_rejected(self) -> int:
        return (
            self.imu_rejected_nonfinite
            + self.imu_rejected_out_of_range
            + self.imu_rejected_duplicate
            + self.imu_rejected_out_of_order
            + self.imu_rejected_too_old
        )


@dataclass(frozen=True, slots=True)
class EstimatorHealth:
    """What a safety supervisor needs, evaluated at ``now_s`` (receiver monotonic clock)."""

    now_s: float
    initialised: bool
    mode: str  # "uninitialised", "mocap_only" or "inertial"
    mocap_age_s: float  # now - stamp of the last accepted mocap sample (inf if none)
    imu_age_s: float  # now - stamp of the last accepted IMU sample (inf if none)
    mocap_fresh: bool  # mocap_age_s <= mocap_timeout_s
    imu_fresh: bool  # imu_age_s <= imu_timeout_s
    position_std_m: float  # 1-sigma per axis, predicted to now (inf before initialisation)
    attitude_std_rad: float  # 1-sigma per axis, predicted to now
    consecutive_rejections: int  # gated mocap samples in a row
    ok: bool  # initialised, mocap fresh, std within bound, IMU fresh if inertial
    # (gated samples do not refresh the mocap age, so a rejection streak ends "ok")
    problems: tuple[str, ...] = ()  # why ``ok`` is False, for operators (empty when ok)


# --- float helpers (Hamilton, scalar first; the conventions of companion.frames) ----------


def _qmul(
    aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    """``a ⊗ b`` (``frames.quat_multiply`` on floats)."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qexp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of the rotation vector ``r`` (rad): ``Exp(r)``."""
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-12:
        c = 1.0 - th2 / 8.0
        s = 0.5 - th2 / 48.0
    else:
        th = _sqrt(th2)
        c = math.cos(0.5 * th)
        s = math.sin(0.5 * th) / th
    return c, s * rx, s * ry, s * rz


def _qlog(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Rotation vector (rad, norm <= pi) of a unit quaternion: ``Log(q)``."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = _sqrt(x * x + y * y + z * z)
    if n < 1e-9:
        return 2.0 * x, 2.0 * y, 2.0 * z
    f = 2.0 * math.atan2(n, w) / n
    return f * x, f * y, f * z


def _qrot(
    qw: float, qx: float, qy: float, qz: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """``R(q) v`` for a unit quaternion: ``v + w t + u x t`` with ``t = 2 u x v``."""
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return (
        vx + qw * tx + qy * tz - qz * ty,
        vy + qw * ty + qz * tx - qx * tz,
        vz + qw * tz + qx * ty - qy * tx,
    )


def _R_from_q(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """``R_a_b`` of a unit quaternion ``q_a_b`` (``frames.quat_to_matrix`` on floats)."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return np.array(
        (
            (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
            (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
            (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
        )
    )


def _cov3_predict(P: Cov3, d: float, qv: float, qa: float) -> Cov3:
    """Shared per-axis covariance of ``(p, v, a)``: ``Phi P Phi^T + Q`` over ``d`` seconds.

    ``Phi = [[1, d, d^2/2], [0, 1, d], [0, 0, 1]]``; ``qv`` (unit^2/s) is the white-noise
    density driving ``v``, ``qa`` the one driving ``a`` (jerk, or bias random walk).
    """
    P00, P01, P02, P11, P12, P22 = P
    h = 0.5 * d * d
    A00 = P00 + d * P01 + h * P02
    A01 = P01 + d * P11 + h * P12
    A02 = P02 + d * P12 + h * P22
    A11 = P11 + d * P12
    A12 = P12 + d * P22
    d2 = d * d
    d3 = d2 * d
    return (
        A00 + d * A01 + h * A02 + qv * d3 / 3.0 + qa * d3 * d2 / 20.0,
        A01 + d * A02 + qv * 0.5 * d2 + qa * d2 * d2 / 8.0,
        A02 + qa * d3 / 6.0,
        A11 + d * A12 + qv * d + qa * d3 / 3.0,
        A12 + qa * h,
        P22 + qa * d,
    )


def _cov3_update(P: Cov3, r: float) -> tuple[float, float, float, Cov3]:
    """Kalman gain and posterior for ``z = p + n``, ``var(n) = r``."""
    P00, P01, P02, P11, P12, P22 = P
    s = P00 + r
    k0, k1, k2 = P00 / s, P01 / s, P02 / s
    return (
        k0,
        k1,
        k2,
        (
            P00 - k0 * P00,
            P01 - k0 * P01,
            P02 - k0 * P02,
            P11 - k1 * P01,
            P12 - k1 * P02,
            P22 - k2 * P02,
        ),
    )


def _cov2_predict(P: Cov2, d: float, q0: float, q1: float) -> Cov2:
    """Shared covariance of ``(th, w)``, ``th' = w + n0``, ``w' = n1`` over ``d`` seconds."""
    P00, P01, P11 = P
    return (
        P00 + 2.0 * d * P01 + d * d * P11 + q0 * d + q1 * d * d * d / 3.0,
        P01 + d * P11 + q1 * 0.5 * d * d,
        P11 + q1 * d,
    )


def _cov2_update(P: Cov2, r: float) -> tuple[float, float, Cov2]:
    P00, P01, P11 = P
    s = P00 + r
    c0, c1 = P00 / s, P01 / s
    return c0, c1, (P00 - c0 * P00, P01 - c0 * P01, P11 - c1 * P01)


def _lpf_alpha(dt: float, cutoff_hz: float) -> float:
    """Smoothing factor of a first-order low-pass for a step of ``dt`` (1 = pass through)."""
    if cutoff_hz <= 0.0:
        return 1.0
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


def _as_list(x: object) -> list[float]:
    """Components of a sample's vector as Python numbers (fast path for ndarrays)."""
    if isinstance(x, np.ndarray):
        out: list[float] = x.tolist()
        return out
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def _clamp(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


class StateEstimator:
    """Mocap + IMU state estimator with delay compensation (see the module docstring).

    Feed it with :meth:`add_imu` / :meth:`add_mocap` (in arrival order; each stream's stamps
    must increase), ask :meth:`estimate` at the control time. Not thread-safe.
    """

    def __init__(self, params: EstimatorParams) -> None:
        self._params = params
        pr = params
        self._qv = pr.accel_noise_m_s2_rthz**2
        self._qba = pr.accel_bias_walk_m_s3_rthz**2
        self._qg = pr.gyro_noise_rad_s_rthz**2
        self._qbg = pr.gyro_bias_walk_rad_s2_rthz**2
        self._qj = pr.mocap_only_jerk_m_s3_rthz**2
        self._qal = pr.mocap_only_angular_accel_rad_s2_rthz**2
        self._r_p = pr.mocap_position_noise_m**2
        self._r_q = pr.mocap_attitude_noise_rad**2
        self._gate2 = pr.gate_sigma**2
        self._gate_p_min2 = pr.position_gate_min_m**2
        self._gate_q_min2 = pr.attitude_gate_min_rad**2
        self._cons_p2 = pr.reset_consistency_m**2
        self._cons_q2 = pr.reset_consistency_rad**2
        self._cap = pr.imu_history_samples
        self._hist: list[_Entry] = [_EMPTY] * self._cap
        # counters (lifetime; reset() keeps them)
        self._n_m_ok = 0
        self._n_m_reset = 0
        self._n_m_nonfinite = 0
        self._n_m_badq = 0
        self._n_m_dup = 0
        self._n_m_ooo = 0
        self._n_m_old = 0
        self._n_m_gated = 0
        self._n_i_ok = 0
        self._n_i_nonfinite = 0
        self._n_i_range = 0
        self._n_i_dup = 0
        self._n_i_ooo = 0
        self._n_i_old = 0
        self._n_i_gap = 0
        self._n_switch = 0
        self.reset()

    # --- lifecycle --------------------------------------------------------------------

    def reset(self, state: VehicleState | None = None, *, velocity_std_m_s: float = 0.1) -> None:
        """Forget everything (counters excepted). With ``state``: start from it.

        The mocap-only filter starts at ``state`` (pose, velocity, acceleration, body rate,
        at ``state.t_s``, position and attitude as uncertain as one mocap sample, velocity
        ``velocity_std_m_s``); the inertial filter starts from it at the next IMU sample.
        Bias estimates return to zero.
        """
        pr = self._params
        self._mode = MODE_NONE
        self._t_mocap_seen = -math.inf  # newest valid mocap stamp (order check)
        self._t_mocap_ok = -math.inf  # newest accepted mocap stamp
        self._t_imu = -math.inf  # newest accepted IMU stamp
        self._imu_prev = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # raw gyro, f of the newest IMU sample
        self._ba = (0.0, 0.0, 0.0)
        self._bg = (0.0, 0.0, 0.0)
        # inertial filter
        self._head = 0
        self._count = 0
        self._a_f = (0.0, 0.0, 0.0)
        self._w_f = (0.0, 0.0, 0.0)
        self._P_pos: Cov3 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._P_att: Cov2 = (0.0, 0.0, 0.0)
        self._t_cov = -math.inf
        # mocap-only filter: (t, p3, v3, a3, q4, w3)
        self._ca: _Entry = _EMPTY
        self._P_ca: Cov3 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._Pq_ca: Cov2 = (0.0, 0.0, 0.0)
        # gating / reset bookkeeping
        self._rej_run = 0
        self._rej_y = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if state is not None:
            if not state.is_finite():
                raise ValueError("reset: the state is not finite")
            if not (0.0 < velocity_std_m_s < math.inf):
                raise ValueError(f"reset: velocity_std_m_s = {velocity_std_m_s} must be > 0")
            q = matrix_to_quat(state.R_enu_flu)
            p, v, a, w = state.p_enu_m, state.v_enu_m_s, state.a_enu_m_s2, state.omega_flu_rad_s
            self._ca = (
                float(state.t_s),
                *(float(x) for x in p),
                *(float(x) for x in v),
                *(float(x) for x in a),
                *(float(x) for x in q),
                *(float(x) for x in w),
            )
            self._P_ca = (
                self._r_p,
                0.0,
                0.0,
                velocity_std_m_s**2,
                0.0,
                pr.initial_accel_std_m_s2**2,
            )
            self._Pq_ca = (self._r_q, 0.0, pr.initial_rate_std_rad_s**2)
            self._mode = MODE_MOCAP_ONLY
            self._t_mocap_ok = float(state.t_s)

    # --- properties -------------------------------------------------------------------

    @property
    def params(self) -> EstimatorParams:
        return self._params

    @property
    def initialised(self) -> bool:
        """True once a pose is known (first accepted mocap sample or ``reset(state)``)."""
        return self._mode != MODE_NONE

    @property
    def mode(self) -> str:
        """``"uninitialised"``, ``"mocap_only"`` or ``"inertial"``."""
        return self._mode

    @property
    def gyro_bias_flu_rad_s(self) -> np.ndarray:
        return np.array(self._bg)

    @property
    def accel_bias_flu_m_s2(self) -> np.ndarray:
        return np.array(self._ba)

    @property
    def stats(self) -> EstimatorStats:
        return EstimatorStats(
            mocap_accepted=self._n_m_ok,
            mocap_resets=self._n_m_reset,
            mocap_rejected_nonfinite=self._n_m_nonfinite,
            mocap_rejected_bad_quaternion=self._n_m_badq,
            mocap_rejected_duplicate=self._n_m_dup,
            mocap_rejected_out_of_order=self._n_m_ooo,
            mocap_rejected_too_old=self._n_m_old,
            mocap_rejected_gated=self._n_m_gated,
            imu_accepted=self._n_i_ok,
            imu_rejected_nonfinite=self._n_i_nonfinite,
            imu_rejected_out_of_range=self._n_i_range,
            imu_rejected_duplicate=self._n_i_dup,
            imu_rejected_out_of_order=self._n_i_ooo,
            imu_rejected_too_old=self._n_i_old,
            imu_gaps=self._n_i_gap,
            mode_switches=self._n_switch,
        )

    def age_of_last_mocap_s(self, now_s: float) -> float:
        """``now_s`` minus the stamp (measurement time) of the last accepted mocap sample.

        Includes the transport latency; ``inf`` before the first one.
        """
        return now_s - self._t_mocap_ok

    def health(self, now_s: float) -> EstimatorHealth:
        """Freshness, uncertainty and gating state at ``now_s``, for a safety supervisor."""
        pr = self._params
        mocap_age = now_s - self._t_mocap_ok
        imu_age = now_s - self._t_imu
        if self._mode == MODE_INERTIAL:
            d = max(0.0, now_s - self._t_cov)
            pos_var = _cov3_predict(self._P_pos, d, self._qv, self._qba)[0]
            att_var = _cov2_predict(self._P_att, d, self._qg, self._qbg)[0]
        elif self._mode == MODE_MOCAP_ONLY:
            d = max(0.0, now_s - self._ca[0])
            pos_var = _cov3_predict(self._P_ca, d, 0.0, self._qj)[0]
            att_var = _cov2_predict(self._Pq_ca, d, 0.0, self._qal)[0]
        else:
            pos_var = att_var = math.inf
        mocap_fresh = mocap_age <= pr.mocap_timeout_s
        imu_fresh = imu_age <= pr.imu_timeout_s
        pos_std = _sqrt(pos_var)
        problems: list[str] = []
        if self._mode == MODE_NONE:
            problems.append("not initialised (no mocap sample fused yet)")
        if not mocap_fresh:
            problems.append(f"mocap {mocap_age:.3f} s old (limit {pr.mocap_timeout_s:g} s)")
        if pos_std > pr.max_position_std_m and self._mode != MODE_NONE:
            problems.append(f"position 1-sigma {pos_std:.3f} m (limit {pr.max_position_std_m:g} m)")
        if self._mode == MODE_INERTIAL and not imu_fresh:
            problems.append(f"IMU {imu_age:.3f} s old (limit {pr.imu_timeout_s:g} s)")
        ok = not problems
        return EstimatorHealth(
            now_s=now_s,
            initialised=self._mode != MODE_NONE,
            mode=self._mode,
            mocap_age_s=mocap_age,
            imu_age_s=imu_age,
            mocap_fresh=mocap_fresh,
            imu_fresh=imu_fresh,
            position_std_m=pos_std,
            attitude_std_rad=_sqrt(att_var),
            consecutive_rejections=self._rej_run,
            ok=ok,
            problems=tuple(problems),
        )

    # --- IMU ----------------------------------------------------------------------------

    def add_imu(self, sample: ImuSample) -> bool:
        """Propagate with one IMU sample (body FLU). Returns False if it was rejected."""
        w = _as_list(sample.omega_flu_rad_s)
        f = _as_list(sample.f_flu_m_s2)
        if len(w) != 3 or len(f) != 3:
            raise ValueError("ImuSample: omega_flu_rad_s and f_flu_m_s2 must have 3 components")
        return self._imu(
            float(sample.t_s),
            float(w[0]),
            float(w[1]),
            float(w[2]),
            float(f[0]),
            float(f[1]),
            float(f[2]),
        )

    def add_imu_values(
        self, t: float, gx: float, gy: float, gz: float, fx: float, fy: float, fz: float
    ) -> bool:
        """:meth:`add_imu` on numbers: stamp (s), gyro (rad/s), specific force (m/s^2)."""
        return self._imu(float(t), float(gx), float(gy), float(gz), float(fx), float(fy), float(fz))

    def _imu(
        self, t: float, gx: float, gy: float, gz: float, fx: float, fy: float, fz: float
    ) -> bool:
        pr = self._params
        if not (
            _isfinite(t)
            and _isfinite(gx)
            and _isfinite(gy)
            and _isfinite(gz)
            and _isfinite(fx)
            and _isfinite(fy)
            and _isfinite(fz)
        ):
            self._n_i_nonfinite += 1
            return False
        wm = pr.gyro_max_rad_s
        fm = pr.accel_max_m_s2
        if (
            abs(gx) > wm
            or abs(gy) > wm
            or abs(gz) > wm
            or abs(fx) > fm
            or abs(fy) > fm
            or abs(fz) > fm
        ):
            self._n_i_range += 1
            return False
        t_prev = self._t_imu
        if t <= t_prev:
            if t == t_prev:
                self._n_i_dup += 1
            else:
                self._n_i_ooo += 1
            return False
        mode = self._mode
        if mode == MODE_MOCAP_ONLY and t < self._ca[0] - pr.imu_timeout_s:
            # far older than the mocap-only state: a backlog that arrived after the mocap of
            # the same time (a stalled process catching up). The inertial filter starts at
            # a sample's stamp from that state predicted back to it, which is accurate only
            # over a short span (an IMU lagging the mocap by up to its own timeout, e.g. a
            # slower link); an older sample would put the newest pose at an old stamp.
            self._n_i_old += 1
            return False
        self._n_i_ok += 1
        self._t_imu = t
        if mode == MODE_INERTIAL and t - t_prev > pr.imu_timeout_s:
            # The IMU was silent too long to integrate across: restart from the pose.
            self._n_i_gap += 1
            self._ca_from_ins()
            mode = MODE_MOCAP_ONLY
        if mode != MODE_INERTIAL:
            self._imu_prev = (gx, gy, gz, fx, fy, fz)
            if mode == MODE_MOCAP_ONLY:
                self._ins_from_ca(t)
            return True

        # --- strapdown propagation (trapezoidal), module docstring -----------------------
        hist = self._hist
        (
            t0,
            px,
            py,
            pz,
            vx,
            vy,
            vz,
            qw,
            qx,
            qy,
            qz,
            ax0,
            ay0,
            az0,
            _,
            _,
            _,
        ) = hist[self._head]
        dt = t - t0
        gx0, gy0, gz0, _, _, _ = self._imu_prev
        self._imu_prev = (gx, gy, gz, fx, fy, fz)
        bgx, bgy, bgz = self._bg
        bax, bay, baz = self._ba
        # q <- q ⊗ Exp(omega_mid dt)
        hdt = 0.5 * dt
        rx = ((gx0 + gx) - 2.0 * bgx) * hdt
        ry = ((gy0 + gy) - 2.0 * bgy) * hdt
        rz = ((gz0 + gz) - 2.0 * bgz) * hdt
        th2 = rx * rx + ry * ry + rz * rz
        if th2 < 1e-12:
            dw = 1.0 - th2 / 8.0
            s = 0.5 - th2 / 48.0
        else:
            th = _sqrt(th2)
            dw = math.cos(0.5 * th)
            s = math.sin(0.5 * th) / th
        dx, dy, dz = s * rx, s * ry, s * rz
        nw = qw * dw - qx * dx - qy * dy - qz * dz
        nx = qw * dx + qx * dw + qy * dz - qz * dy
        ny = qw * dy - qx * dz + qy * dw + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * dw
        n = 1.0 / _sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        nw *= n
        nx *= n
        ny *= n
        nz *= n
        # a = R (f - b_a) - g e3
        ux, uy, uz = fx - bax, fy - bay, fz - baz
        tx = 2.0 * (ny * uz - nz * uy)
        ty = 2.0 * (nz * ux - nx * uz)
        tz = 2.0 * (nx * uy - ny * ux)
        ax = ux + nw * tx + ny * tz - nz * ty
        ay = uy + nw * ty + nz * tx - nx * tz
        az = uz + nw * tz + nx * ty - ny * tx - _G
        dt6 = dt * dt / 6.0
        head = self._head + 1
        if head == self._cap:
            head = 0
        wx, wy, wz = gx - bgx, gy - bgy, gz - bgz
        hist[head] = (
            t,
            px + vx * dt + (2.0 * ax0 + ax) * dt6,
            py + vy * dt + (2.0 * ay0 + ay) * dt6,
            pz + vz * dt + (2.0 * az0 + az) * dt6,
            vx + (ax0 + ax) * hdt,
            vy + (ay0 + ay) * hdt,
            vz + (az0 + az) * hdt,
            nw,
            nx,
            ny,
            nz,
            ax,
            ay,
            az,
            wx,
            wy,
            wz,
        )
        self._head = head
        if self._count < self._cap:
            self._count += 1
        # output low-pass filters
        k = _lpf_alpha(dt, pr.accel_lpf_hz)
        afx, afy, afz = self._a_f
        self._a_f = (afx + k * (ax - afx), afy + k * (ay - afy), afz + k * (az - afz))
        if pr.rate_lpf_hz > 0.0:
            k = _lpf_alpha(dt, pr.rate_lpf_hz)
            wfx, wfy, wfz = self._w_f
            self._w_f = (wfx + k * (wx - wfx), wfy + k * (wy - wfy), wfz + k * (wz - wfz))
        else:
            self._w_f = (wx, wy, wz)
        return True

    # --- mocap ----------------------------------------------------------------------------

    def add_mocap(self, sample: MocapSample) -> bool:
        """Fuse one mocap pose (ENU/FLU, stamped at measurement). True if it was used."""
        p = _as_list(sample.p_enu_m)
        q = _as_list(sample.q_enu_flu)
        if len(p) != 3 or len(q) != 4:
            raise ValueError("MocapSample: p_enu_m needs 3 components and q_enu_flu 4 (w, x, y, z)")
        return self._mocap(
            float(sample.t_s),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(q[0]),
            float(q[1]),
            float(q[2]),
            float(q[3]),
        )

    def add_mocap_values(
        self,
        t: float,
        zx: float,
        zy: float,
        zz: float,
        zqw: float,
        zqx: float,
        zqy: float,
        zqz: float,
    ) -> bool:
        """:meth:`add_mocap` on numbers: stamp (s), p_enu (m), q_enu_flu (w, x, y, z)."""
        return self._mocap(
            float(t),
            float(zx),
            float(zy),
            float(zz),
            float(zqw),
            float(zqx),
            float(zqy),
            float(zqz),
        )

    def _mocap(
        self,
        t: float,
        zx: float,
        zy: float,
        zz: float,
        zqw: float,
        zqx: float,
        zqy: float,
        zqz: float,
    ) -> bool:
        pr = self._params
        if not (
            _isfinite(t)
            and _isfinite(zx)
            and _isfinite(zy)
            and _isfinite(zz)
            and _isfinite(zqw)
            and _isfinite(zqx)
            and _isfinite(zqy)
            and _isfinite(zqz)
        ):
            self._n_m_nonfinite += 1
            return False
        nq = _sqrt(zqw * zqw + zqx * zqx + zqy * zqy + zqz * zqz)
        if abs(nq - 1.0) > pr.quaternion_norm_tolerance:
            self._n_m_badq += 1
            return False
        nq = 1.0 / nq
        zqw *= nq
        zqx *= nq
        zqy *= nq
        zqz *= nq
        if t <= self._t_mocap_seen:
            if t == self._t_mocap_seen:
                self._n_m_dup += 1
            else:
                self._n_m_ooo += 1
            return False
        self._t_mocap_seen = t

        mode = self._mode
        if mode == MODE_INERTIAL and t - self._t_imu > pr.imu_timeout_s:
            self._n_i_gap += 1
            self._ca_from_ins()  # IMU lost: fall back to mocap only
            mode = MODE_MOCAP_ONLY
        if mode == MODE_INERTIAL:
            return self._mocap_inertial(t, zx, zy, zz, zqw, zqx, zqy, zqz)
        if mode == MODE_MOCAP_ONLY:
            return self._mocap_only(t, zx, zy, zz, zqw, zqx, zqy, zqz)
        # first pose: start the mocap-only filter at rest with a wide velocity prior
        self._ca = (t, zx, zy, zz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, zqw, zqx, zqy, zqz, 0.0, 0.0, 0.0)
        self._P_ca = (
            self._r_p,
            0.0,
            0.0,
            pr.initial_velocity_std_m_s**2,
            0.0,
            pr.initial_accel_std_m_s2**2,
        )
        self._Pq_ca = (self._r_q, 0.0, pr.initial_rate_std_rad_s**2)
        self._mode = MODE_MOCAP_ONLY
        self._n_switch += 1
        self._accept(t)
        return True

    def _accept(self, t: float) -> None:
        self._n_m_ok += 1
        self._t_mocap_ok = t
        self._rej_run = 0

    def _gate(
        self,
        yx: float,
        yy: float,
        yz: float,
        ex: float,
        ey: float,
        ez: float,
        s_p: float,
        s_q: float,
    ) -> int:
        """0: accept; 1: reject; 2: reject, and the offset is sustained: reset to the pose."""
        y2 = yx * yx + yy * yy + yz * yz
        e2 = ex * ex + ey * ey + ez * ez
        if y2 <= max(self._gate2 * s_p, self._gate_p_min2) and e2 <= max(
            self._gate2 * s_q, self._gate_q_min2
        ):
            return 0
        px, py, pz, qx, qy, qz = self._rej_y
        if (
            self._rej_run > 0
            and (yx - px) ** 2 + (yy - py) ** 2 + (yz - pz) ** 2 <= self._cons_p2
            and (ex - qx) ** 2 + (ey - qy) ** 2 + (ez - qz) ** 2 <= self._cons_q2
        ):
            self._rej_run += 1
        else:
            self._rej_run = 1
        self._rej_y = (yx, yy, yz, ex, ey, ez)
        if self._rej_run >= self._params.reset_after_rejections:
            self._n_m_reset += 1
            self._t_mocap_ok = self._t_mocap_seen
            self._rej_run = 0
            return 2
        self._n_m_gated += 1
        return 1

    def _lookup(self, t: float) -> tuple[int, int]:
        """(buffer index of the newest state at or before ``t``, states newer than ``t``).

        If ``t`` precedes the whole buffer, the index is the oldest state.
        """
        hist = self._hist
        j = self._head
        n = 0
        count = self._count
        while n < count and hist[j][0] > t:
            j = j - 1 if j > 0 else self._cap - 1
            n += 1
        if n == count:
            j = j + 1 if j + 1 < self._cap else 0
        return j, n

    def _mocap_inertial(
        self,
        t: float,
        zx: float,
        zy: float,
        zz: float,
        zw: float,
        zqx: float,
        zqy: float,
        zqz: float,
    ) -> bool:
        pr = self._params
        hist = self._hist
        cap = self._cap
        j, n = self._lookup(t)
        (
            tb,
            px,
            py,
            pz,
            vx,
            vy,
            vz,
            qw,
            qx,
            qy,
            qz,
            ax,
            ay,
            az,
            wx,
            wy,
            wz,
        ) = hist[j]
        tau = t - tb
        if tau < -pr.imu_timeout_s:
            self._n_m_old += 1
            return False
        # buffered state interpolated to the stamp t
        h = 0.5 * tau * tau
        pmx, pmy, pmz = px + vx * tau + ax * h, py + vy * tau + ay * h, pz + vz * tau + az * h
        mw, mx, my, mz = _qmul(qw, qx, qy, qz, *_qexp(wx * tau, wy * tau, wz * tau))
        # innovations: position (ENU), attitude e = Log(z ⊗ q_m^*) (world frame)
        yx, yy, yz = zx - pmx, zy - pmy, zz - pmz
        ex, ey, ez = _qlog(
            zw * mw + zqx * mx + zqy * my + zqz * mz,
            -zw * mx + zqx * mw - zqy * mz + zqz * my,
            -zw * my + zqx * mz + zqy * mw - zqz * mx,
            -zw * mz - zqx * my + zqy * mx + zqz * mw,
        )
        d = t - self._t_cov
        if d < 0.0:
            d = 0.0
        P = _cov3_predict(self._P_pos, d, self._qv, self._qba)
        A = _cov2_predict(self._P_att, d, self._qg, self._qbg)
        verdict = self._gate(yx, yy, yz, ex, ey, ez, P[0] + self._r_p, A[0] + self._r_q)
        if verdict == 1:
            return False
        if verdict == 2:
            self._P_pos = (self._r_p, 0.0, 0.0, P[3], P[4], P[5])
            self._P_att = (self._r_q, 0.0, A[2])
            if t > self._t_cov:
                self._t_cov = t
            self._move_buffer(n, zx, zy, zz, pmx, pmy, pmz, ex, ey, ez)
            return True
        k0, k1, k2, self._P_pos = _cov3_update(P, self._r_p)
        c0, c1, self._P_att = _cov2_update(A, self._r_q)
        self._accept(t)
        if t > self._t_cov:
            self._t_cov = t
        # bias corrections (world-frame error states rotated into the body frame)
        dax, day, daz = k2 * yx, k2 * yy, k2 * yz
        dwx, dwy, dwz = c1 * ex, c1 * ey, c1 * ez
        bx, by, bz = _qrot(mw, -mx, -my, -mz, dax, day, daz)
        lim = pr.accel_bias_max_m_s2
        bax, bay, baz = self._ba
        self._ba = (_clamp(bax - bx, lim), _clamp(bay - by, lim), _clamp(baz - bz, lim))
        gbx, gby, gbz = _qrot(mw, -mx, -my, -mz, dwx, dwy, dwz)
        lim = pr.gyro_bias_max_rad_s
        bgx, bgy, bgz = self._bg
        self._bg = (_clamp(bgx - gbx, lim), _clamp(bgy - gby, lim), _clamp(bgz - gbz, lim))
        # carry the correction to every buffered state newer than t (or to the newest one
        # when t is ahead of the buffer): Phi(t_j - t) applied to (K y, C e)
        if n == 0:
            idx = self._head
            n = 1
        else:
            idx = self._head - n + 1
            if idx < 0:
                idx += cap
        hc0, hc1 = 0.5 * c0, 0.5 * c1
        for _ in range(n):
            (
                tj,
                px,
                py,
                pz,
                vx,
                vy,
                vz,
                qw,
                qx,
                qy,
                qz,
                ax,
                ay,
                az,
                wx,
                wy,
                wz,
            ) = hist[idx]
            tau = tj - t
            kp = k0 + (k1 + 0.5 * k2 * tau) * tau
            kv = k1 + k2 * tau
            # q <- Exp((c0 + c1 tau) e) ⊗ q, first order in the (small, gated) correction
            kth = hc0 + hc1 * tau
            rx, ry, rz = kth * ex, kth * ey, kth * ez
            nw = qw - rx * qx - ry * qy - rz * qz
            nx = qx + rx * qw + ry * qz - rz * qy
            ny = qy - rx * qz + ry * qw + rz * qx
            nz = qz + rx * qy - ry * qx + rz * qw
            inv = 1.0 / _sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            hist[idx] = (
                tj,
                px + kp * yx,
                py + kp * yy,
                pz + kp * yz,
                vx + kv * yx,
                vy + kv * yy,
                vz + kv * yz,
                nw * inv,
                nx * inv,
                ny * inv,
                nz * inv,
                ax + dax,
                ay + day,
                az + daz,
                wx + gbx,
                wy + gby,
                wz + gbz,
            )
            idx = idx + 1 if idx + 1 < cap else 0
        afx, afy, afz = self._a_f
        self._a_f = (afx + dax, afy + day, afz + daz)
        wfx, wfy, wfz = self._w_f
        self._w_f = (wfx + gbx, wfy + gby, wfz + gbz)
        return True

    def _move_buffer(
        self,
        n: int,
        zx: float,
        zy: float,
        zz: float,
        pmx: float,
        pmy: float,
        pmz: float,
        ex: float,
        ey: float,
        ez: float,
    ) -> None:
        """Reset after a sustained offset: move the ``n`` buffered states newer than the stamp
        (the newest if ``n == 0``) rigidly so that the state at the stamp becomes the mocap
        pose: ``p_j <- z + dR (p_j - p_m)``, ``v_j <- dR v_j``, ``q_j <- dq ⊗ q_j`` with
        ``dR = Exp(e)`` (world frame), as for a moved mocap frame. Biases are kept."""
        hist = self._hist
        cap = self._cap
        cw, cx, cy, cz = _qexp(ex, ey, ez)
        if n == 0:
            idx = self._head
            n = 1
        else:
            idx = self._head - n + 1
            if idx < 0:
                idx += cap
        for _ in range(n):
            e = hist[idx]
            rx, ry, rz = _qrot(cw, cx, cy, cz, e[1] - pmx, e[2] - pmy, e[3] - pmz)
            v = _qrot(cw, cx, cy, cz, e[4], e[5], e[6])
            ax, ay, az = _qrot(cw, cx, cy, cz, e[11], e[12], e[13] + _G)
            nw, nx, ny, nz = _qmul(cw, cx, cy, cz, e[7], e[8], e[9], e[10])
            inv = 1.0 / _sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            hist[idx] = (
                e[0],
                zx + rx,
                zy + ry,
                zz + rz,
                *v,
                nw * inv,
                nx * inv,
                ny * inv,
                nz * inv,
                ax,
                ay,
                az - _G,
                *e[14:17],
            )
            idx = idx + 1 if idx + 1 < cap else 0
        afx, afy, afz = _qrot(cw, cx, cy, cz, self._a_f[0], self._a_f[1], self._a_f[2] + _G)
        self._a_f = (afx, afy, afz - _G)

    def _mocap_only(
        self,
        t: float,
        zx: float,
        zy: float,
        zz: float,
        zw: float,
        zqx: float,
        zqy: float,
        zqz: float,
    ) -> bool:
        (tc, px, py, pz, vx, vy, vz, ax, ay, az, qw, qx, qy, qz, wx, wy, wz) = self._ca
        d = t - tc
        if d <= 0.0:  # older than a reset(state)
            self._n_m_old += 1
            return False
        h = 0.5 * d * d
        px, py, pz = px + vx * d + ax * h, py + vy * d + ay * h, pz + vz * d + az * h
        vx, vy, vz = vx + ax * d, vy + ay * d, vz + az * d
        qw, qx, qy, qz = _qmul(qw, qx, qy, qz, *_qexp(wx * d, wy * d, wz * d))
        P = _cov3_predict(self._P_ca, d, 0.0, self._qj)
        A = _cov2_predict(self._Pq_ca, d, 0.0, self._qal)
        yx, yy, yz = zx - px, zy - py, zz - pz
        # body-frame attitude innovation e = Log(q^* ⊗ z)
        ex, ey, ez = _qlog(
            qw * zw + qx * zqx + qy * zqy + qz * zqz,
            qw * zqx - qx * zw - qy * zqz + qz * zqy,
            qw * zqy + qx * zqz - qy * zw - qz * zqx,
            qw * zqz - qx * zqy + qy * zqx - qz * zw,
        )
        verdict = self._gate(yx, yy, yz, ex, ey, ez, P[0] + self._r_p, A[0] + self._r_q)
        if verdict == 1:
            return False
        if verdict == 2:
            # sustained offset: jump to the pose; velocity and acceleration turn with it
            dw, dx, dy, dz = _qmul(zw, zqx, zqy, zqz, qw, -qx, -qy, -qz)
            vx, vy, vz = _qrot(dw, dx, dy, dz, vx, vy, vz)
            ax, ay, az = _qrot(dw, dx, dy, dz, ax, ay, az)
            self._ca = (t, zx, zy, zz, vx, vy, vz, ax, ay, az, zw, zqx, zqy, zqz, wx, wy, wz)
            self._P_ca = (self._r_p, 0.0, 0.0, P[3], P[4], P[5])
            self._Pq_ca = (self._r_q, 0.0, A[2])
            return True
        k0, k1, k2, self._P_ca = _cov3_update(P, self._r_p)
        c0, c1, self._Pq_ca = _cov2_update(A, self._r_q)
        qw, qx, qy, qz = _qmul(qw, qx, qy, qz, *_qexp(c0 * ex, c0 * ey, c0 * ez))
        n = 1.0 / _sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self._ca = (
            t,
            px + k0 * yx,
            py + k0 * yy,
            pz + k0 * yz,
            vx + k1 * yx,
            vy + k1 * yy,
            vz + k1 * yz,
            ax + k2 * yx,
            ay + k2 * yy,
            az + k2 * yz,
            qw * n,
            qx * n,
            qy * n,
            qz * n,
            wx + c1 * ex,
            wy + c1 * ey,
            wz + c1 * ez,
        )
        self._accept(t)
        return True

    # --- mode switches ----------------------------------------------------------------

    def _ins_from_ca(self, t: float) -> None:
        """Start the inertial filter at IMU stamp ``t`` from the mocap-only state, predicted
        to ``t`` (forward, or back when the IMU arrives later than the mocap: a slower link,
        a backlog), at most ``max_extrapolation_s`` either way."""
        pr = self._params
        (tc, px, py, pz, vx, vy, vz, ax, ay, az, qw, qx, qy, qz, wx, wy, wz) = self._ca
        xmax = pr.max_extrapolation_s
        d = min(max(t - tc, -xmax), xmax)
        h = 0.5 * d * d
        qw, qx, qy, qz = _qmul(qw, qx, qy, qz, *_qexp(wx * d, wy * d, wz * d))
        gx, gy, gz, fx, fy, fz = self._imu_prev
        bax, bay, baz = self._ba
        bgx, bgy, bgz = self._bg
        rx, ry, rz = _qrot(qw, qx, qy, qz, fx - bax, fy - bay, fz - baz)
        a = (rx, ry, rz - _G)
        w = (gx - bgx, gy - bgy, gz - bgz)
        self._hist[0] = (
            t,
            px + vx * d + ax * h,
            py + vy * d + ay * h,
            pz + vz * d + az * h,
            vx + ax * d,
            vy + ay * d,
            vz + az * d,
            qw,
            qx,
            qy,
            qz,
            *a,
            *w,
        )
        self._head = 0
        self._count = 1
        self._a_f = a
        self._w_f = w
        # uncertainty grows whichever way the state is predicted (|d|: conservative back)
        P = _cov3_predict(self._P_ca, abs(d), 0.0, self._qj)
        A = _cov2_predict(self._Pq_ca, abs(d), 0.0, self._qal)
        self._P_pos = (P[0], P[1], 0.0, P[3], 0.0, pr.initial_accel_bias_std_m_s2**2)
        self._P_att = (A[0], 0.0, pr.initial_gyro_bias_std_rad_s**2)
        self._t_cov = t
        self._mode = MODE_INERTIAL
        self._n_switch += 1
        self._rej_run = 0

    def _ca_from_ins(self) -> None:
        """Start the mocap-only filter from the newest inertial state (IMU lost)."""
        pr = self._params
        e = self._hist[self._head]
        self._ca = (*e[0:7], *self._a_f, *e[7:11], *self._w_f)
        P = self._P_pos
        self._P_ca = (P[0], P[1], 0.0, P[3], 0.0, pr.initial_accel_std_m_s2**2)
        self._Pq_ca = (self._P_att[0], 0.0, pr.initial_rate_std_rad_s**2)
        self._mode = MODE_MOCAP_ONLY
        self._n_switch += 1
        self._rej_run = 0

    # --- output -------------------------------------------------------------------------

    def estimate(self, t_s: float) -> VehicleState:
        """State at ``t_s`` (receiver clock): ENU position, velocity, kinematic acceleration,
        ``R_enu_flu`` and FLU body rate.

        Predicted from the newest state (at most ``max_extrapolation_s`` ahead); a ``t_s``
        inside the IMU buffer is interpolated there (raw, unfiltered ``a`` and ``omega``).
        Raises :class:`EstimatorNotReady` before initialisation.
        """
        mode = self._mode
        xmax = self._params.max_extrapolation_s
        if mode == MODE_INERTIAL:
            e = self._hist[self._head]
            tau = t_s - e[0]
            if tau >= 0.0:
                ax, ay, az = self._a_f
                wx, wy, wz = self._w_f
            else:
                j, _ = self._lookup(t_s)
                e = self._hist[j]
                tau = t_s - e[0]
                ax, ay, az = e[11], e[12], e[13]
                wx, wy, wz = e[14], e[15], e[16]
            px, py, pz, vx, vy, vz, qw, qx, qy, qz = e[1:11]
        elif mode == MODE_MOCAP_ONLY:
            (tc, px, py, pz, vx, vy, vz, ax, ay, az, qw, qx, qy, qz, wx, wy, wz) = self._ca
            tau = t_s - tc
        else:
            raise EstimatorNotReady("no mocap pose yet: the estimator is not initialised")
        if tau > xmax:
            tau = xmax
        elif tau < -xmax:
            tau = -xmax
        h = 0.5 * tau * tau
        qw, qx, qy, qz = _qmul(qw, qx, qy, qz, *_qexp(wx * tau, wy * tau, wz * tau))
        n = 1.0 / _sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        return VehicleState(
            t_s=t_s,
            p_enu_m=np.array(
                (px + vx * tau + ax * h, py + vy * tau + ay * h, pz + vz * tau + az * h)
            ),
            v_enu_m_s=np.array((vx + ax * tau, vy + ay * tau, vz + az * tau)),
            R_enu_flu=_R_from_q(qw * n, qx * n, qy * n, qz * n),
            omega_flu_rad_s=np.array((wx, wy, wz)),
            a_enu_m_s2=np.array((ax, ay, az)),
        )
