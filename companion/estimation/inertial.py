"""The inertial filter: IMU strapdown propagation, mocap corrections with delay compensation.

Owns the nominal state history (a ring buffer of :data:`~._state.Entry`, one per accepted IMU
sample), the accelerometer and gyro bias estimates (body FLU), the error-state covariances
and the output low-pass filters. Order checks, gating decisions and mode switches belong to
:class:`~companion.estimation.estimator.StateEstimator`, which drives this filter while the
IMU is present.

Nominal state and propagation
-----------------------------
``p, v`` (ENU), ``q_enu_flu``, accelerometer bias ``b_a`` and gyro bias ``b_g`` (FLU). Each
IMU sample propagates it (strapdown, trapezoidal)::

    q <- q ⊗ Exp((omega_prev + omega_m)/2 - b_g) dt)
    a  = R(q) (f_m - b_a) - g e3                  kinematic acceleration, ENU
    v <- v + (a_prev + a) dt / 2
    p <- p + v_prev dt + (2 a_prev + a) dt^2 / 6

Error-state Kalman filter
-------------------------
An error-state Kalman filter corrects it from mocap. Its error state per world axis is
``(dp, dv, da)`` with ``da = R (b_a_hat - b_a)`` the acceleration error that a bias error
causes, and ``(dth, dw)`` with ``dth`` the world-frame attitude error
(``R_true = Exp(dth) R_hat``) and ``dw = R (b_g_hat - b_g)``::

    dp' = dv,  dv' = da + n_a,  da' = n_ba          (white accel noise, bias random walk)
    dth' = dw + n_g,  dw' = n_bg                    (white gyro noise, bias random walk)

The error dynamics are identical for the three axes, so one 3x3 and one 2x2 covariance are
shared by x, y and z (:mod:`._math`; the measurement noise is isotropic too). This is exact
for the position/velocity part; for the biases it treats ``R`` as constant over the filter's
memory (the bias is stored in the body frame and rotated with ``R`` at each update, so a
constant body bias is still tracked while the vehicle yaws). The covariance depends only on
time, not on the state, so it is propagated in closed form from one mocap stamp to the next
and never touches the IMU path. Measurement: ``z_p = p + n_p``, ``z_q = Exp(n_q) q``
(``n_p ~ sigma_p``, ``n_q ~ sigma_q`` per axis). Attitude correction is multiplicative
(``q <- Exp(K_th e) ⊗ q``, ``e = Log(z_q ⊗ q^*)``), which is a complementary filter whose
gain and gyro-bias integral gain come from the Kalman covariance.

Delay compensation
------------------
The ring buffer keeps the nominal state at every IMU stamp. A mocap sample stamped ``t_m`` is
compared with the buffered state interpolated at ``t_m``; the correction ``dx(t_m) = K y`` is
then carried to every newer buffered state ``t_j`` (and so to "now") with the error-state
transition ``Phi(t_j - t_m)``::

    dp_j = (k0 + k1 tau + k2 tau^2 / 2) y,   dv_j = (k1 + k2 tau) y,   tau = t_j - t_m
    dth_j = (c0 + c1 tau) e   (q_j <- Exp(dth_j) ⊗ q_j)

This equals correcting the state at ``t_m`` and re-integrating the IMU samples up to now at
a fraction of the cost (a few dozen float operations per buffered sample newer than
``t_m``): exactly for position, velocity and the biases; for attitude to first order. The
velocity change that the attitude correction would cause over the latency,
``c0 e x (R f) tau``, is left out: with gated corrections of ~1e-4 rad it is ~1e-5 m/s.

Reset to the mocap pose
-----------------------
When the gate declares a sustained offset, the states newer than the stamp are moved rigidly
so that the state at the stamp becomes the mocap pose (as for a moved mocap frame,
:meth:`InertialFilter._move`); the position and attitude variances drop to one mocap
sample's (their correlations to zero), the velocity and bias parts are kept, and so are the
bias estimates.

Outputs
-------
Acceleration ``a = R (f - b_a) - g e3`` low-passed at ``accel_lpf_hz`` (first order, dt
aware), body rate ``omega_m - b_g`` low-passed at ``rate_lpf_hz`` (0 = raw).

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

from companion.config import GRAVITY_M_S2, EstimatorParams
from companion.estimation._math import (
    Cov2,
    Cov3,
    clamp,
    cov2_predict,
    cov2_update,
    cov3_predict,
    cov3_update,
    lpf_alpha,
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

_G = GRAVITY_M_S2
_sqrt = math.sqrt


class InertialFilter:
    """Strapdown propagation and delayed mocap corrections (see the module docstring).

    :meth:`start` it from a pose, then :meth:`propagate` with every accepted IMU sample and
    :meth:`correct` with every mocap sample, in any interleaving. Not thread-safe.
    """

    def __init__(self, params: EstimatorParams) -> None:
        self._params = params
        self._qv = params.accel_noise_m_s2_rthz**2
        self._qba = params.accel_bias_walk_m_s3_rthz**2
        self._qg = params.gyro_noise_rad_s_rthz**2
        self._qbg = params.gyro_bias_walk_rad_s2_rthz**2
        self._r_p = params.mocap_position_noise_m**2
        self._r_q = params.mocap_attitude_noise_rad**2
        self._cap = params.imu_history_samples
        self._hist: list[Entry] = [EMPTY] * self._cap
        self.clear()

    def clear(self) -> None:
        """Forget the state and the bias estimates (they return to zero)."""
        #: Bias estimates, body FLU: accelerometer (m/s^2) and gyro (rad/s).
        self.accel_bias_flu_m_s2 = (0.0, 0.0, 0.0)
        self.gyro_bias_flu_rad_s = (0.0, 0.0, 0.0)
        #: Distance (m) the newest state's position moved at the latest :data:`RESET`.
        self.reset_jump_m = math.nan
        self._imu_prev = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # raw gyro, f of the newest sample
        self._head = 0  # buffer index of the newest state
        self._count = 0  # states in the buffer
        self._a_f = (0.0, 0.0, 0.0)  # low-passed kinematic acceleration, ENU (m/s^2)
        self._w_f = (0.0, 0.0, 0.0)  # low-passed body rate, FLU (rad/s)
        # shared per-axis error covariances of (dp, dv, da) and (dth, dw), at t_cov
        self._P_pos: Cov3 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._P_att: Cov2 = (0.0, 0.0, 0.0)
        self._t_cov = -math.inf

    # --- start ------------------------------------------------------------------------

    def start(
        self,
        t: float,
        p_enu_m: tuple[float, float, float],
        v_enu_m_s: tuple[float, float, float],
        q_enu_flu: tuple[float, float, float, float],
        P_pv: Cov3,
        P_th: Cov2,
        imu: tuple[float, float, float, float, float, float],
    ) -> None:
        """Start at IMU stamp ``t`` from a pose and velocity and the IMU sample there.

        ``P_pv`` and ``P_th`` are the per-axis covariances of the pose's source; their
        position/velocity and attitude parts are kept, the bias parts start at
        ``initial_*_bias_std``. ``imu`` is the raw sample (gyro rad/s, specific force m/s^2,
        body FLU); the bias estimates are kept from before.
        """
        pr = self._params
        qw, qx, qy, qz = q_enu_flu
        gx, gy, gz, fx, fy, fz = imu
        self._imu_prev = imu
        bax, bay, baz = self.accel_bias_flu_m_s2
        bgx, bgy, bgz = self.gyro_bias_flu_rad_s
        rx, ry, rz = qrot(qw, qx, qy, qz, fx - bax, fy - bay, fz - baz)
        a = (rx, ry, rz - _G)
        w = (gx - bgx, gy - bgy, gz - bgz)
        self._hist[0] = (t, *p_enu_m, *v_enu_m_s, qw, qx, qy, qz, *a, *w)
        self._head = 0
        self._count = 1
        self._a_f = a
        self._w_f = w
        P00, P01, _, P11, _, _ = P_pv
        self._P_pos = (P00, P01, 0.0, P11, 0.0, pr.initial_accel_bias_std_m_s2**2)
        A00, _, _ = P_th
        self._P_att = (A00, 0.0, pr.initial_gyro_bias_std_rad_s**2)
        self._t_cov = t

    # --- IMU --------------------------------------------------------------------------

    def propagate(
        self, t: float, gx: float, gy: float, gz: float, fx: float, fy: float, fz: float
    ) -> None:
        """Strapdown step (trapezoidal, module docstring) to IMU stamp ``t`` (newer than the
        newest state) with gyro ``g`` (rad/s) and specific force ``f`` (m/s^2), body FLU."""
        pr = self._params
        hist = self._hist
        (t0, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax0, ay0, az0, _, _, _) = hist[self._head]
        dt = t - t0
        gx0, gy0, gz0, _, _, _ = self._imu_prev
        self._imu_prev = (gx, gy, gz, fx, fy, fz)
        bgx, bgy, bgz = self.gyro_bias_flu_rad_s
        bax, bay, baz = self.accel_bias_flu_m_s2
        # q <- q ⊗ Exp(omega_mid dt)
        hdt = 0.5 * dt
        rx = ((gx0 + gx) - 2.0 * bgx) * hdt
        ry = ((gy0 + gy) - 2.0 * bgy) * hdt
        rz = ((gz0 + gz) - 2.0 * bgz) * hdt
        dw, dx, dy, dz = qexp(rx, ry, rz)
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
        k = lpf_alpha(dt, pr.accel_lpf_hz)
        afx, afy, afz = self._a_f
        self._a_f = (afx + k * (ax - afx), afy + k * (ay - afy), afz + k * (az - afz))
        if pr.rate_lpf_hz > 0.0:
            k = lpf_alpha(dt, pr.rate_lpf_hz)
            wfx, wfy, wfz = self._w_f
            self._w_f = (wfx + k * (wx - wfx), wfy + k * (wy - wfy), wfz + k * (wz - wfz))
        else:
            self._w_f = (wx, wy, wz)

    # --- mocap ------------------------------------------------------------------------

    def _lookup(self, t: float) -> tuple[int, int]:
        """(buffer index of the newest state at or before ``t``, states newer than ``t``).

        If ``t`` precedes the whole buffer, the index is the oldest state.
        """
        hist = self._hist
        j = self._head
        n = 0
        count = self._count
        while n < count and hist[j][T_S] > t:
            j = j - 1 if j > 0 else self._cap - 1
            n += 1
        if n == count:
            j = j + 1 if j + 1 < self._cap else 0
        return j, n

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
        :data:`TOO_OLD` (more than ``imu_timeout_s`` before the buffer; never gated).
        """
        pr = self._params
        hist = self._hist
        cap = self._cap
        j, n = self._lookup(t)
        (tb, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax, ay, az, wx, wy, wz) = hist[j]
        tau = t - tb
        if tau < -pr.imu_timeout_s:
            return TOO_OLD
        # buffered state interpolated to the stamp t
        h = 0.5 * tau * tau
        pmx, pmy, pmz = px + vx * tau + ax * h, py + vy * tau + ay * h, pz + vz * tau + az * h
        mw, mx, my, mz = qmul(qw, qx, qy, qz, *qexp(wx * tau, wy * tau, wz * tau))
        # innovations: position (ENU), attitude e = Log(z ⊗ q_m^*) (world frame)
        yx, yy, yz = zx - pmx, zy - pmy, zz - pmz
        ex, ey, ez = qlog(
            zw * mw + zqx * mx + zqy * my + zqz * mz,
            -zw * mx + zqx * mw - zqy * mz + zqz * my,
            -zw * my + zqx * mz + zqy * mw - zqz * mx,
            -zw * mz - zqx * my + zqy * mx + zqz * mw,
        )
        d = t - self._t_cov
        if d < 0.0:
            d = 0.0
        P = cov3_predict(self._P_pos, d, self._qv, self._qba)
        A = cov2_predict(self._P_att, d, self._qg, self._qbg)
        P00, _, _, P11, P12, P22 = P
        A00, _, A11 = A
        verdict = gate(yx, yy, yz, ex, ey, ez, P00 + self._r_p, A00 + self._r_q)
        if verdict == REJECT:
            return REJECT
        if verdict == RESET:
            self._P_pos = (self._r_p, 0.0, 0.0, P11, P12, P22)
            self._P_att = (self._r_q, 0.0, A11)
            if t > self._t_cov:
                self._t_cov = t
            self._move(n, zx, zy, zz, pmx, pmy, pmz, ex, ey, ez)
            return RESET
        k0, k1, k2, self._P_pos = cov3_update(P, self._r_p)
        c0, c1, self._P_att = cov2_update(A, self._r_q)
        if t > self._t_cov:
            self._t_cov = t
        # bias corrections (world-frame error states rotated into the body frame)
        dax, day, daz = k2 * yx, k2 * yy, k2 * yz
        dwx, dwy, dwz = c1 * ex, c1 * ey, c1 * ez
        bx, by, bz = qrot(mw, -mx, -my, -mz, dax, day, daz)
        lim = pr.accel_bias_max_m_s2
        bax, bay, baz = self.accel_bias_flu_m_s2
        self.accel_bias_flu_m_s2 = (
            clamp(bax - bx, lim),
            clamp(bay - by, lim),
            clamp(baz - bz, lim),
        )
        gbx, gby, gbz = qrot(mw, -mx, -my, -mz, dwx, dwy, dwz)
        lim = pr.gyro_bias_max_rad_s
        bgx, bgy, bgz = self.gyro_bias_flu_rad_s
        self.gyro_bias_flu_rad_s = (
            clamp(bgx - gbx, lim),
            clamp(bgy - gby, lim),
            clamp(bgz - gbz, lim),
        )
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
            (tj, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax, ay, az, wx, wy, wz) = hist[idx]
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
        return FUSE

    def _move(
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
        (the newest if ``n == 0``) rigidly so that the state at the stamp, ``p_m``, becomes the
        mocap pose ``z``: ``p_j <- z + dR (p_j - p_m)``, ``v_j <- dR v_j``,
        ``a_j <- dR (a_j + g e3) - g e3`` (the specific force turns, gravity does not),
        ``q_j <- dq ⊗ q_j`` with ``dq = Exp(e)`` (world frame), as for a moved mocap frame;
        the low-passed acceleration turns likewise. Biases are kept. Records how far the
        newest state's position moved in :attr:`reset_jump_m`."""
        hist = self._hist
        cap = self._cap
        newest_before = KinematicState._make(hist[self._head])
        cw, cx, cy, cz = qexp(ex, ey, ez)
        if n == 0:
            idx = self._head
            n = 1
        else:
            idx = self._head - n + 1
            if idx < 0:
                idx += cap
        for _ in range(n):
            (tj, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax, ay, az, wx, wy, wz) = hist[idx]
            rx, ry, rz = qrot(cw, cx, cy, cz, px - pmx, py - pmy, pz - pmz)
            vx, vy, vz = qrot(cw, cx, cy, cz, vx, vy, vz)
            ax, ay, az = qrot(cw, cx, cy, cz, ax, ay, az + _G)
            nw, nx, ny, nz = qmul(cw, cx, cy, cz, qw, qx, qy, qz)
            inv = 1.0 / _sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            hist[idx] = (
                tj,
                zx + rx,
                zy + ry,
                zz + rz,
                vx,
                vy,
                vz,
                nw * inv,
                nx * inv,
                ny * inv,
                nz * inv,
                ax,
                ay,
                az - _G,
                wx,
                wy,
                wz,
            )
            idx = idx + 1 if idx + 1 < cap else 0
        afx, afy, afz = self._a_f
        afx, afy, afz = qrot(cw, cx, cy, cz, afx, afy, afz + _G)
        self._a_f = (afx, afy, afz - _G)
        newest = KinematicState._make(hist[self._head])
        self.reset_jump_m = math.dist(
            (newest.px, newest.py, newest.pz),
            (newest_before.px, newest_before.py, newest_before.pz),
        )

    # --- outputs ----------------------------------------------------------------------

    def output_state(self, t_s: float) -> Entry:
        """The state an output at ``t_s`` is predicted from: the newest one, with the
        low-passed acceleration and body rate; for a ``t_s`` before it, the buffered state at
        or before ``t_s`` (the oldest if none), with its raw ones."""
        hist = self._hist
        e = hist[self._head]
        (t0, px, py, pz, vx, vy, vz, qw, qx, qy, qz, _, _, _, _, _, _) = e
        if t_s - t0 >= 0.0:
            ax, ay, az = self._a_f
            wx, wy, wz = self._w_f
            return (t0, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax, ay, az, wx, wy, wz)
        j, _ = self._lookup(t_s)
        return hist[j]

    def newest(self) -> KinematicState:
        """The newest state, with the low-passed acceleration and body rate."""
        return KinematicState._make(self.output_state(math.inf))

    @property
    def covariances(self) -> tuple[Cov3, Cov2]:
        """Per-axis error covariances of ``(dp, dv, da)`` and ``(dth, dw)`` at the newest
        corrected mocap stamp (or the start)."""
        return self._P_pos, self._P_att

    def variances(self, now_s: float) -> tuple[float, float]:
        """Per-axis position (m^2) and attitude (rad^2) error variances predicted to
        ``now_s`` (not back before the newest mocap stamp)."""
        d = max(0.0, now_s - self._t_cov)
        pos_var, _, _, _, _, _ = cov3_predict(self._P_pos, d, self._qv, self._qba)
        att_var, _, _ = cov2_predict(self._P_att, d, self._qg, self._qbg)
        return pos_var, att_var
