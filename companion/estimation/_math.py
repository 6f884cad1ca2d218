"""Float helpers of the state estimator: quaternions, the shared covariances, low-pass gains.

Owns no state. Plain Python floats and tuples, not numpy: each call is a handful of
operations, where numpy's per-call overhead would dominate. Quaternions are Hamilton,
scalar first (w, x, y, z), as in :mod:`companion.frames`; ``Exp``/``Log`` map rotation
vectors (rad) to unit quaternions and back.

Shared covariances
------------------
Both filters' error dynamics are identical for the three world axes and the mocap noise is
isotropic, so one covariance serves x, y and z: a 3x3 one for a chain ``(p, v, a)`` driven
by white noise on ``v`` and on ``a`` (:data:`Cov3`), and a 2x2 one for ``(th, w)`` driven by
white noise on ``th`` and on ``w`` (:data:`Cov2`). They depend only on time, never on the
state, so they are predicted in closed form over any interval (``Phi P Phi^T + Q`` with the
exact integral of the continuous noise) and updated by the scalar Kalman equations for a
direct measurement of the first component.
"""

from __future__ import annotations

import math

import numpy as np

_sqrt = math.sqrt

#: Upper triangle of the shared per-axis covariance of ``(p, v, a)``:
#: ``(P00, P01, P02, P11, P12, P22)``.
Cov3 = tuple[float, float, float, float, float, float]
#: Upper triangle of the shared per-axis covariance of ``(th, w)``: ``(P00, P01, P11)``.
Cov2 = tuple[float, float, float]


# --- quaternions (Hamilton, scalar first; the conventions of companion.frames) ------------


def qmul(
    aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    """``a ⊗ b`` (``frames.quat_multiply`` on floats)."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qexp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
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


def qlog(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Rotation vector (rad, norm <= pi) of a unit quaternion: ``Log(q)``."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = _sqrt(x * x + y * y + z * z)
    if n < 1e-9:
        return 2.0 * x, 2.0 * y, 2.0 * z
    f = 2.0 * math.atan2(n, w) / n
    return f * x, f * y, f * z


def qrot(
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


def R_from_q(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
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


# --- shared covariances ---------------------------------------------------------------------


def cov3_predict(P: Cov3, d: float, qv: float, qa: float) -> Cov3:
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


def cov3_update(P: Cov3, r: float) -> tuple[float, float, float, Cov3]:
    """Kalman gain ``(k0, k1, k2)`` and posterior for ``z = p + n``, ``var(n) = r``."""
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


def cov2_predict(P: Cov2, d: float, q0: float, q1: float) -> Cov2:
    """Shared covariance of ``(th, w)``, ``th' = w + n0``, ``w' = n1`` over ``d`` seconds.

    ``Phi = [[1, d], [0, 1]]``; ``q0`` and ``q1`` are the densities of ``n0`` and ``n1``.
    """
    P00, P01, P11 = P
    return (
        P00 + 2.0 * d * P01 + d * d * P11 + q0 * d + q1 * d * d * d / 3.0,
        P01 + d * P11 + q1 * 0.5 * d * d,
        P11 + q1 * d,
    )


def cov2_update(P: Cov2, r: float) -> tuple[float, float, Cov2]:
    """Kalman gain ``(c0, c1)`` and posterior for ``z = th + n``, ``var(n) = r``."""
    P00, P01, P11 = P
    s = P00 + r
    c0, c1 = P00 / s, P01 / s
    return c0, c1, (P00 - c0 * P00, P01 - c0 * P01, P11 - c1 * P01)


# --- scalars --------------------------------------------------------------------------------


def lpf_alpha(dt: float, cutoff_hz: float) -> float:
    """Smoothing factor of a first-order low-pass for a step of ``dt`` (1 = pass through)."""
    if cutoff_hz <= 0.0:
        return 1.0
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


def clamp(x: float, lim: float) -> float:
    """``x`` limited to ``[-lim, lim]``."""
    return lim if x > lim else (-lim if x < -lim else x)
