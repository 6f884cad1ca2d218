"""Rotor allocation: docs/paper.md eqs. (3)-(4) and their inverse (docs/paper.md §4).

The allocation matrix is built from the one motor table of the vehicle config
(``[[motors]]``: position in body FLU and spin direction), so the numbering of eq. (3)
lives in exactly one place. For the "+" layout of ``config/vehicles/quadro_xl.toml`` the
matrix is exactly eq. (4)::

    [T, tau_x, tau_y, tau_z]^T = M [w1^2, w2^2, w3^2, w4^2]^T
    M = [[ c_T,    c_T,    c_T,    c_T  ],
         [ 0,      0,     -d c_T,  d c_T],
         [-d c_T,  d c_T,  0,      0    ],
         [ c_Q,    c_Q,   -c_Q,   -c_Q  ]]

Rows: thrust along FLU z is ``c_T w^2``; the torque of a rotor at ``(x, y)`` is
``(y f, -x f, 0)`` (``r x F`` with ``F = (0, 0, f)``); the reaction torque is
``+c_Q w^2`` about z up for a rotor spinning clockwise seen from above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.config import VehicleParams
from companion.frames import Vec3


def allocation_matrix(vehicle: VehicleParams) -> np.ndarray:
    """The 4x4 matrix ``M`` of docs/paper.md eq. (4) for the vehicle's motor table."""
    c_t, c_q = vehicle.c_T_N_s2, vehicle.c_Q_N_m_s2
    M = np.zeros((4, len(vehicle.motors)))
    for i, m in enumerate(vehicle.motors):
        M[0, i] = c_t
        M[1, i] = c_t * m.y_flu_m
        M[2, i] = -c_t * m.x_flu_m
        M[3, i] = c_q * m.yaw_sign
    return M


@dataclass(frozen=True, slots=True)
class Allocation:
    """Result of :meth:`Allocator.allocate`."""

    omega_rad_s: np.ndarray  # rotor speed commands, motor numbering, rad/s
    thrust_N: float  # what the clipped speeds actually produce
    tau_flu_N_m: Vec3
    saturated: bool


class Allocator:
    """Thrust + body torque (FLU) -> rotor speeds, with saturation priorities.

    When the request does not fit ``[w_min^2, w_max^2]`` per rotor:

    1. roll/pitch torque is kept whole if any collective shift makes it fit (the thrust
       moves only as far as needed), otherwise roll/pitch is scaled down uniformly;
    2. yaw torque gets whatever margin is left (scaled down, never shifting thrust).

    So thrust and roll/pitch come before yaw, as docs/paper.md §4 asks.
    """

    def __init__(self, vehicle: VehicleParams) -> None:
        self.M = allocation_matrix(vehicle)
        self.M_inv = np.linalg.inv(self.M)
        self.u_min = vehicle.rotor_speed_min_rad_s**2
        self.u_max = vehicle.rotor_speed_max_rad_s**2
        # Columns of M_inv: effect of unit thrust / tau_x / tau_y / tau_z on w^2.
        self._col_T = self.M_inv[:, 0].copy()
        self._cols_rp = self.M_inv[:, 1:3].copy()
        self._col_yaw = self.M_inv[:, 3].copy()
        self._col_T_l: list[float] = self._col_T.tolist()
        self._cols_rp_l: list[list[float]] = self._cols_rp.tolist()
        self._col_yaw_l: list[float] = self._col_yaw.tolist()
        self._M_l: list[list[float]] = self.M.tolist()

    def wrench(self, omega_rad_s: np.ndarray) -> tuple[float, Vec3]:
        """Forward map, eq. (4): rotor speeds -> (thrust N, torque FLU N m)."""
        w = self.M @ (np.asarray(omega_rad_s, dtype=float) ** 2)
        return float(w[0]), w[1:4].copy()

    def allocate(self, thrust_N: float, tau_flu_N_m: Vec3) -> Allocation:
        """Inverse of eq. (4) with the saturation priorities above (plain floats: hot path)."""
        lo, hi = self.u_min, self.u_max
        tx, ty, tz = float(tau_flu_N_m[0]), float(tau_flu_N_m[1]), float(tau_flu_N_m[2])
        u_T = [c * thrust_N for c in self._col_T_l]
        d_rp = [cx * tx + cy * ty for cx, cy in self._cols_rp_l]
        d_y = [c * tz for c in self._col_yaw_l]
        saturated = False

        u = [a + b for a, b in zip(u_T, d_rp, strict=True)]
        if min(u) < lo or max(u) > hi:
            saturated = True
            span = max(d_rp) - min(d_rp)
            if span > hi - lo:  # roll/pitch alone does not fit: scale it down
                k = (hi - lo) / span
                u = [a + k * b for a, b in zip(u_T, d_rp, strict=True)]
            # shift the collective only as far as needed (the same for every rotor)
            if min(u) < lo:
                shift = lo - min(u)
                u = [x + shift for x in u]
            elif max(u) > hi:
                shift = max(u) - hi
                u = [x - shift for x in u]

        # yaw: the largest fraction of d_y that keeps every rotor inside the bounds
        beta = 1.0
        for ui, di in zip(u, d_y, strict=True):
            if di > 0.0 and ui + di > hi:
                beta = min(beta, max(0.0, (hi - ui) / di))
            elif di < 0.0 and ui + di < lo:
                beta = min(beta, max(0.0, (lo - ui) / di))
        if beta < 1.0:
            saturated = True
        u = [min(hi, max(lo, x + beta * d)) for x, d in zip(u, d_y, strict=True)]
        wrench = [sum(mij * uj for mij, uj in zip(row, u, strict=True)) for row in self._M_l]
        return Allocation(
            omega_rad_s=np.sqrt(np.array(u)),
            thrust_N=wrench[0],
            tau_flu_N_m=np.array(wrench[1:4]),
            saturated=saturated,
        )
