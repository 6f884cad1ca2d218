"""Reference generators: hover/waypoint, the paper's figure-eight, any sampled path.

Pure functions of time (s) in world ENU metres. Every generator implements
:class:`ReferenceSource`:

* ``sample(t_s) -> Reference``: position, velocity, acceleration and jerk at ``t_s``
  (what the Lee baseline is fed: docs/paper.md section IV-A, "analytic solutions of the
  velocity and acceleration references");
* ``position(t_s) -> p_enu_m`` and its vectorised form ``positions(t_s) -> (n, 3)``
  (all the MPC planner is given in path mode: docs/paper.md section IV-A, "we only passed
  the position reference (40)").

The figure-eight (docs/paper.md eqs. (40)-(41) with docs/paper.md §6's correction
``sigma' = V sqrt(sin^2 sigma + 1)``) is evaluated in closed form: ``sigma(t)`` is the
Jacobi amplitude ``am(V t | m = -1)``, so ``sin sigma = sn``, ``cos sigma = cn`` and
``sigma' = V dn``; the derivatives are analytic (chain rule), not finite differences.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline
from scipy.special import ellipj, ellipk

from companion.frames import Vec3
from companion.types import Reference

FloatArray = NDArray[np.float64]


@runtime_checkable
class PositionPath(Protocol):
    """Anything the MPC planner can follow in path mode: a position per time."""

    def position(self, t_s: float) -> Vec3:
        """Reference position (m, ENU) at time ``t_s`` (s)."""
        ...


@runtime_checkable
class ReferenceSource(PositionPath, Protocol):
    """A full reference generator (see the module docstring)."""

    def sample(self, t_s: float) -> Reference:
        """Position, velocity, acceleration and jerk (ENU, SI) and yaw at ``t_s``."""
        ...

    def positions(self, t_s: ArrayLike) -> FloatArray:
        """Positions (m, ENU) at each time of ``t_s``, shape ``(n, 3)``."""
        ...


def _check_time(t_s: float) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError(f"time t_s = {t_s!r} is not finite")
    return t


def _check_times(t_s: ArrayLike) -> FloatArray:
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError(f"times t_s must be a finite 1-D array, got {t_s!r}")
    return t


def _check_vec3(name: str, v: ArrayLike) -> Vec3:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {v!r} must be 3 finite numbers")
    return a.copy()


def _check_scalar(name: str, x: float) -> float:
    value = float(x)
    if not math.isfinite(value):
        raise ValueError(f"{name} = {x!r} is not finite")
    return value


class Hover:
    """Hold a point (a waypoint): constant position, zero derivatives, constant yaw."""

    def __init__(self, p_enu_m: ArrayLike, yaw_enu_rad: float = 0.0) -> None:
        self.p_enu_m = _check_vec3("p_enu_m", p_enu_m)
        self.yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)

    def position(self, t_s: float) -> Vec3:
        _check_time(t_s)
        return self.p_enu_m.copy()

    def positions(self, t_s: ArrayLike) -> FloatArray:
        t = _check_times(t_s)
        return np.tile(self.p_enu_m, (t.size, 1))

    def sample(self, t_s: float) -> Reference:
        _check_time(t_s)
        return Reference(p_enu_m=self.p_enu_m.copy(), yaw_enu_rad=self.yaw_enu_rad)


#: Alias: a waypoint is a point to go to and hold.
Waypoint = Hover


def _rot_x(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(angle_rad: float) -> FloatArray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class FigureEight:
    """The eight-shape path of docs/paper.md eq. (40), flown at constant speed ``V`` (eq. (41)).

    ``P_d(t) = Rx(pi/6) Rz(pi/12) f(sigma(t)) + c`` with the lemniscate
    ``f(sigma) = (sin s cos s / (sin^2 s + 1), cos s / (sin^2 s + 1), 0)`` and
    ``sigma' = V sqrt(sin^2 sigma + 1)`` (docs/paper.md §6: eq. (41) prints ``sin^2 t``).
    Since ``|df/dsigma| = 1 / sqrt(sin^2 sigma + 1)``, the speed is exactly ``V``.

    Closed form: ``t(sigma) = F(sigma | -1) / V`` (elliptic integral of the first kind with
    parameter ``m = -1``), so ``sigma(t) = am(V t | -1)``, ``sin sigma = sn``,
    ``cos sigma = cn``, ``sigma' = V dn``; the negative parameter is mapped to ``m = 1/2``
    by the imaginary-modulus transformation ``sn(u|-1) = sd(sqrt2 u|1/2)/sqrt2``,
    ``cn(u|-1) = cd(sqrt2 u|1/2)``, ``dn(u|-1) = nd(sqrt2 u|1/2)`` (DLMF §22.17, purely
    imaginary modulus ``k = i``), evaluated with :func:`scipy.special.ellipj` (machine
    precision). Then
    ``sigma'' = V^2 sin sigma cos sigma`` and ``sigma''' = V^2 cos(2 sigma) sigma'``, and
    velocity, acceleration and jerk follow by the chain rule
    ``p' = f' s1``, ``p'' = f'' s1^2 + f' s2``, ``p''' = f''' s1^3 + 3 f'' s1 s2 + f' s3``.

    Time: the path starts at ``start_time_s`` at ``sigma = 0`` (position
    ``Rx Rz (0, 1, 0) + c``, velocity ``V`` along the path); before it, and after
    ``start_time_s + duration_s`` when a duration is given, the reference holds the end
    point with zero derivatives (as the paper hovers before importing the path).

    Args:
        speed_m_s: ``V`` (m/s), > 0.
        center_enu_m: ``c`` (m, ENU); the paper's is ``(0, 0, 1.2)``.
        start_time_s: time (s) at which ``sigma = 0``.
        duration_s: length (s) of the flight along the path; ``None`` for endless.
        yaw_enu_rad: constant yaw reference (rad, ENU).
    """

    #: docs/paper.md eq. (40): ``R_x(pi/6) R_z(pi/12)``.
    ROTATION: FloatArray = _rot_x(math.pi / 6.0) @ _rot_z(math.pi / 12.0)

    def __init__(
        self,
        speed_m_s: float,
        center_enu_m: ArrayLike = (0.0, 0.0, 1.2),
        *,
        start_time_s: float = 0.0,
        duration_s: float | None = None,
        yaw_enu_rad: float = 0.0,
    ) -> None:
        v = _check_scalar("speed_m_s", speed_m_s)
        if v <= 0.0:
            raise ValueError(f"speed_m_s = {speed_m_s!r} must be > 0")
        self.speed_m_s = v
        self.center_enu_m = _check_vec3("center_enu_m", center_enu_m)
        self.start_time_s = _check_scalar("start_time_s", start_time_s)
        if duration_s is not None:
            d = _check_scalar("duration_s", duration_s)
            if d < 0.0:
                raise ValueError(f"duration_s = {duration_s!r} must be >= 0")
            self.duration_s: float | None = d
        else:
            self.duration_s = None
        self.yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)

    @property
    def period_s(self) -> float:
        """Time (s) of one full eight: ``4 K(-1) / V`` with ``K(-1) = K(1/2)/sqrt(2)``."""
        return 4.0 * float(ellipk(0.5)) / math.sqrt(2.0) / self.speed_m_s

    @property
    def length_m(self) -> float:
        """Length (m) of one full eight, ``4 K(-1)`` (about 5.244 m)."""
        return self.period_s * self.speed_m_s

    def _tau(self, t: FloatArray) -> FloatArray:
        """Time along the path (s), clamped to ``[0, duration]``."""
        tau = t - self.start_time_s
        hi = np.inf if self.duration_s is None else self.duration_s
        return np.clip(tau, 0.0, hi)

    def _moving(self, t: FloatArray) -> NDArray[np.bool_]:
        tau = t - self.start_time_s
        moving = tau >= 0.0
        if self.duration_s is not None:
            moving &= tau <= self.duration_s
        return moving

    def _sn_cn_dn(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``sin sigma``, ``cos sigma`` and ``sqrt(1 + sin^2 sigma)`` at path time ``tau``."""
        w = math.sqrt(2.0) * self.speed_m_s * tau
        sn, cn, dn, _ = ellipj(w, 0.5)
        s = sn / dn / math.sqrt(2.0)  # sd(w | 1/2) / sqrt(2)
        c = cn / dn  # cd(w | 1/2)
        d = 1.0 / dn  # nd(w | 1/2)
        return s, c, d

    def derivatives(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration and jerk (ENU, SI), each of shape ``(n, 3)``."""
        t = _check_times(t_s)
        tau = self._tau(t)
        s, c, d = self._sn_cn_dn(tau)
        V = self.speed_m_s
        # sigma derivatives in time (docs/paper.md §6).
        s1 = V * d
        s2 = V * V * s * c
        s3 = V * V * (c * c - s * s) * s1
        # Lemniscate f = N / D with D = 1 + sin^2, derivatives in sigma by Leibniz on q D = N.
        D = d * d
        D1 = 2.0 * s * c
        D2 = 2.0 * (c * c - s * s)
        D3 = -8.0 * s * c
        nums = (
            # N_x = sin cos = sin(2 sigma)/2 and its sigma derivatives
            (s * c, c * c - s * s, -4.0 * s * c, -4.0 * (c * c - s * s)),
            # N_y = cos
            (c, -s, -c, s),
        )
        f = np.zeros((4, t.size, 3))
        for axis, (N0, N1, N2, N3) in enumerate(nums):
            q0 = N0 / D
            q1 = (N1 - q0 * D1) / D
            q2 = (N2 - 2.0 * q1 * D1 - q0 * D2) / D
            q3 = (N3 - 3.0 * q2 * D1 - 3.0 * q1 * D2 - q0 * D3) / D
            f[0, :, axis] = q0
            f[1, :, axis] = q1 * s1
            f[2, :, axis] = q2 * s1 * s1 + q1 * s2
            f[3, :, axis] = q3 * s1**3 + 3.0 * q2 * s1 * s2 + q1 * s3
        out = f @ self.ROTATION.T
        out[0] += self.center_enu_m
        still = ~self._moving(t)
        out[1:, still, :] = 0.0
        return out[0], out[1], out[2], out[3]

    def positions(self, t_s: ArrayLike) -> FloatArray:
        t = _check_times(t_s)
        # With sn, cn, dn at (sqrt2 V tau | 1/2): sin s cos s / D = sn cn / sqrt2 and
        # cos s / D = cn dn (D = 1 + sin^2 sigma = 1 / dn^2). The planner's fast path.
        sn, cn, dn, _ = ellipj(math.sqrt(2.0) * self.speed_m_s * self._tau(t), 0.5)
        x = sn * cn / math.sqrt(2.0)
        y = cn * dn
        R = self.ROTATION
        out = np.empty((t.size, 3))
        for i in range(3):
            out[:, i] = R[i, 0] * x + R[i, 1] * y + self.center_enu_m[i]
        return out

    def position(self, t_s: float) -> Vec3:
        return np.asarray(self.positions([_check_time(t_s)])[0], dtype=float)

    def sample(self, t_s: float) -> Reference:
        p, v, a, j = self.derivatives([_check_time(t_s)])
        return Reference(
            p_enu_m=p[0],
            v_enu_m_s=v[0],
            a_enu_m_s2=a[0],
            j_enu_m_s3=j[0],
            yaw_enu_rad=self.yaw_enu_rad,
        )


class SampledPath:
    """Any path given as samples ``p_enu_m[i]`` at times ``t_s[i]``, interpolated.

    A C2 cubic spline (:class:`scipy.interpolate.CubicSpline`, not-a-knot ends) per axis:
    position, velocity and acceleration are continuous, jerk is piecewise constant.
    Outside ``[t_s[0], t_s[-1]]`` the reference holds the end point with zero derivatives.

    Args:
        t_s: strictly increasing sample times (s), at least 2.
        p_enu_m: positions (m, ENU), shape ``(n, 3)``.
        yaw_enu_rad: constant yaw reference (rad, ENU).
    """

    def __init__(self, t_s: ArrayLike, p_enu_m: ArrayLike, yaw_enu_rad: float = 0.0) -> None:
        t = np.asarray(t_s, dtype=float)
        p = np.asarray(p_enu_m, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise ValueError("t_s must be a 1-D array of at least 2 times")
        if p.shape != (t.size, 3):
            raise ValueError(f"p_enu_m must have shape ({t.size}, 3), got {p.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError("t_s and p_enu_m must be finite")
        if not np.all(np.diff(t) > 0.0):
            raise ValueError("t_s must be strictly increasing")
        self.t_s = t.copy()
        self.p_enu_m = p.copy()
        self.yaw_enu_rad = _check_scalar("yaw_enu_rad", yaw_enu_rad)
        self._spline = CubicSpline(self.t_s, self.p_enu_m, axis=0, bc_type="not-a-knot")

    @property
    def start_time_s(self) -> float:
        return float(self.t_s[0])

    @property
    def end_time_s(self) -> float:
        return float(self.t_s[-1])

    def derivatives(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration and jerk (ENU, SI), each of shape ``(n, 3)``."""
        t = _check_times(t_s)
        inside = (t >= self.t_s[0]) & (t <= self.t_s[-1])
        tc = np.clip(t, self.t_s[0], self.t_s[-1])
        out = [np.asarray(self._spline(tc, nu), dtype=float) for nu in range(4)]
        for k in range(1, 4):
            out[k][~inside] = 0.0
        return out[0], out[1], out[2], out[3]

    def positions(self, t_s: ArrayLike) -> FloatArray:
        t = _check_times(t_s)
        tc = np.clip(t, self.t_s[0], self.t_s[-1])
        return np.asarray(self._spline(tc), dtype=float)

    def position(self, t_s: float) -> Vec3:
        return np.asarray(self.positions([_check_time(t_s)])[0], dtype=float)

    def sample(self, t_s: float) -> Reference:
        p, v, a, j = self.derivatives([_check_time(t_s)])
        return Reference(
            p_enu_m=p[0],
            v_enu_m_s=v[0],
            a_enu_m_s2=a[0],
            j_enu_m_s3=j[0],
            yaw_enu_rad=self.yaw_enu_rad,
        )
