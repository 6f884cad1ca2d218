"""The ideal rigid-body model: docs/paper.md eqs. (1a)-(1d) with the rotor map of eq. (4),
integrated with classic RK4. Shares :class:`sim.vehicle.PhysicsModel` with the JSBSim
model so a test can swap them.

State: position and velocity (world ENU), attitude quaternion ``q_enu_flu`` (w, x, y, z),
body rate (FLU), and the rotor speeds, which follow their commands with first-order lag
``tau w' = w_cmd - w`` (``TrueVehicle.motor_time_constant_s``; 0 means instantaneous).

Forces and moments: rotor thrust ``c_T w^2`` along body z at each rotor position relative
to the centre of gravity (so a CG offset produces a moment), reaction torques
``c_Q w^2``, linear body drag and an external force (world ENU) as the disturbance ``b``
of eq. (1b). The ground is the plane z = 0: below it the vehicle rests (no bounce).
"""

from __future__ import annotations

import math

import numpy as np

from companion.config import GRAVITY_M_S2
from companion.frames import R_from_euler_zyx, matrix_to_quat, quat_to_matrix
from companion.types import ImuSample, RotorCommand, VehicleState
from sim.vehicle import TrueVehicle


class IdealModel:
    """Rigid body + rotor lag, RK4, no aerodynamics beyond linear drag."""

    def __init__(
        self,
        vehicle: TrueVehicle,
        state: VehicleState | None = None,
        *,
        physics_dt_s: float = 0.0025,
    ) -> None:
        self.vehicle = vehicle
        self._base_vehicle = vehicle
        self._payloads: dict[int, tuple[float, np.ndarray]] = {}
        self.physics_dt_s = physics_dt_s
        self._f_ext = [0.0, 0.0, 0.0]
        self._wind = [0.0, 0.0, 0.0]
        self._supply = 1.0
        self._configure(vehicle)
        self.reset(
            state
            or VehicleState(
                t_s=0.0,
                p_enu_m=np.zeros(3),
                v_enu_m_s=np.zeros(3),
                R_enu_flu=np.eye(3),
                omega_flu_rad_s=np.zeros(3),
            )
        )

    def _configure(self, vehicle: TrueVehicle) -> None:
        self.vehicle = vehicle
        nom = vehicle.nominal
        self._pos = (
            np.array([[m.x_flu_m, m.y_flu_m, 0.0] for m in nom.motors]) - vehicle.cg_offset_flu_m
        )
        self._yaw_sign = np.array([m.yaw_sign for m in nom.motors])
        k = vehicle.thrust_scale * self._supply
        self._c_T = nom.c_T_N_s2 * k * np.asarray(vehicle.motor_efficiency, dtype=float)
        self._c_Q = nom.c_Q_N_m_s2 * k * np.asarray(vehicle.motor_efficiency, dtype=float)
        self._J = np.diag(vehicle.inertia_kg_m2)
        self._J_inv = np.diag(1.0 / np.asarray(vehicle.inertia_kg_m2))
        self._m = vehicle.mass_kg
        self._w_lo = nom.rotor_speed_min_rad_s
        self._w_hi = nom.rotor_speed_max_rad_s
        self._c_T_l = self._c_T.tolist()
        self._pos_x = self._pos[:, 0].tolist()
        self._pos_y = self._pos[:, 1].tolist()
        self._yaw_c_Q = (self._yaw_sign * self._c_Q).tolist()
        self._J_l = [float(j) for j in vehicle.inertia_kg_m2]
        self._body_drag = [float(d) for d in vehicle.body_drag_N_s_m]
        self._rotor_drag = float(vehicle.rotor_drag_N_s_m)

    def set_vehicle(self, vehicle: TrueVehicle) -> None:
        """Change mass, inertia, CG or motor efficiency at run time."""
        self._base_vehicle = vehicle
        self._payloads.clear()
        self._configure(vehicle)

    @property
    def external_force_enu_N(self) -> np.ndarray:
        """The disturbance ``b`` of eq. (1b), world ENU, N."""
        return np.array(self._f_ext)

    @external_force_enu_N.setter
    def external_force_enu_N(self, force: np.ndarray) -> None:
        self._f_ext = [float(f) for f in force]

    @property
    def wind_enu_m_s(self) -> np.ndarray:
        return np.array(self._wind)

    @wind_enu_m_s.setter
    def wind_enu_m_s(self, wind: np.ndarray) -> None:
        self._wind = [float(w) for w in wind]

    # --- sim.disturbances.DisturbanceTarget ----------------------------------------------

    def set_wind_enu_m_s(self, wind_enu_m_s: np.ndarray) -> None:
        self.wind_enu_m_s = np.asarray(wind_enu_m_s, dtype=float)

    def set_external_force_enu_N(self, force_enu_N: np.ndarray) -> None:
        self.external_force_enu_N = np.asarray(force_enu_N, dtype=float)

    @property
    def mass_kg(self) -> float:
        """The flown mass, payload included (kg)."""
        return float(self.vehicle.mass_kg)

    def resting_state(
        self, x_m: float = 0.0, y_m: float = 0.0, yaw_enu_rad: float = 0.0, t_s: float = 0.0
    ) -> VehicleState:
        """Level, at rest on the ground (CG at height 0) at ``(x_m, y_m)``."""
        return VehicleState(
            t_s=t_s,
            p_enu_m=np.array([x_m, y_m, 0.0]),
            v_enu_m_s=np.zeros(3),
            R_enu_flu=R_from_euler_zyx(0.0, 0.0, yaw_enu_rad),
            omega_flu_rad_s=np.zeros(3),
        )

    def set_payload(self, mass_kg: float, position_flu_m: np.ndarray, *, slot: int = 0) -> None:
        """A point mass (kg) at a body position (FLU, m, from the geometric centre).

        Mass and CG change; the inertia is kept (a point payload near the centre adds
        little), unlike the JSBSim model which adds the point mass's inertia too.
        """
        self._payloads[slot] = (float(mass_kg), np.asarray(position_flu_m, dtype=float))
        base = self._base_vehicle
        m0 = base.mass_kg
        total = m0 + sum(m for m, _ in self._payloads.values())
        cg = (m0 * base.cg_offset_flu_m + sum(m * p for m, p in self._payloads.values())) / total
        self._configure(base.with_changes(mass_kg=total, cg_offset_flu_m=cg))

    def set_motor_efficiency(self, motor_number: int, efficiency: float) -> None:
        eff = np.asarray(self.vehicle.motor_efficiency, dtype=float).copy()
        eff[motor_number - 1] = efficiency
        self._base_vehicle = self._base_vehicle.with_changes(motor_efficiency=eff)
        self._configure(self.vehicle.with_changes(motor_efficiency=eff))

    def set_supply_scale(self, scale: float) -> None:
        if not (math.isfinite(scale) and 0.0 < scale <= 1.5):
            raise ValueError(f"supply scale {scale} must be in (0, 1.5]")
        if scale != self._supply:
            self._supply = float(scale)
            self._configure(self.vehicle)

    def reset(self, state: VehicleState, rotor_speeds_rad_s: np.ndarray | None = None) -> None:
        self._t = state.t_s
        rotors = np.zeros(4) if rotor_speeds_rad_s is None else rotor_speeds_rad_s
        self._xl: list[float] = [
            *state.p_enu_m.tolist(),
            *state.v_enu_m_s.tolist(),
            *matrix_to_quat(state.R_enu_flu).tolist(),
            *state.omega_flu_rad_s.tolist(),
            *np.asarray(rotors, dtype=float).tolist(),
        ]
        self._w_cmd_l = self._xl[13:17]
        self._accel_l = [0.0, 0.0, 0.0]
        self._on_ground = bool(state.p_enu_m[2] <= 0.0)

    # --- dynamics (plain floats: numpy costs ~1 us per op on 3-vectors) ----------------

    def _derivative(self, x: list[float]) -> list[float]:
        vx, vy, vz = x[3], x[4], x[5]
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        wx, wy, wz = x[10], x[11], x[12]
        rotor = x[13:17]
        # R(q) (companion.frames.quat_to_matrix, inlined; q is kept normalised)
        r00 = 1 - 2 * (qy * qy + qz * qz)
        r01 = 2 * (qx * qy - qw * qz)
        r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz)
        r11 = 1 - 2 * (qx * qx + qz * qz)
        r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy)
        r21 = 2 * (qy * qz + qw * qx)
        r22 = 1 - 2 * (qx * qx + qy * qy)
        w2 = [r * r for r in rotor]
        f = [c * s for c, s in zip(self._c_T_l, w2, strict=True)]  # thrust per rotor, N
        thrust = f[0] + f[1] + f[2] + f[3]
        # moments of the thrusts about the CG: r x (0, 0, f) = (y f, -x f, 0), and reactions
        tx = sum(y * fi for y, fi in zip(self._pos_y, f, strict=True))
        ty = -sum(xx * fi for xx, fi in zip(self._pos_x, f, strict=True))
        tz = sum(k * s for k, s in zip(self._yaw_c_Q, w2, strict=True))
        # air-relative velocity in body FLU (R^T (v - wind)), linear body and rotor drag
        ax_, ay_, az_ = vx - self._wind[0], vy - self._wind[1], vz - self._wind[2]
        ub = r00 * ax_ + r10 * ay_ + r20 * az_
        vb = r01 * ax_ + r11 * ay_ + r21 * az_
        wb = r02 * ax_ + r12 * ay_ + r22 * az_
        dbx, dby, dbz = self._body_drag
        kr = 4.0 * self._rotor_drag
        fbx = -(dbx + kr) * ub
        fby = -(dby + kr) * vb
        fbz = thrust - dbz * wb
        fe = self._f_ext
        inv_m = 1.0 / self._m
        # eq. (1b): m v' = -m g e3 + R F + b
        axw = (r00 * fbx + r01 * fby + r02 * fbz + fe[0]) * inv_m
        ayw = (r10 * fbx + r11 * fby + r12 * fbz + fe[1]) * inv_m
        azw = (r20 * fbx + r21 * fby + r22 * fbz + fe[2]) * inv_m - GRAVITY_M_S2
        # eq. (1d): J w' = -w x J w + tau (J diagonal)
        Jx, Jy, Jz = self._J_l
        dwx = (tx - (wy * Jz * wz - wz * Jy * wy)) / Jx
        dwy = (ty - (wz * Jx * wx - wx * Jz * wz)) / Jy
        dwz = (tz - (wx * Jy * wy - wy * Jx * wx)) / Jz
        # eq. (1c) in quaternions: q' = q ⊗ (0, w) / 2
        dq = (
            0.5 * (-qx * wx - qy * wy - qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy - qx * wz + qz * wx),
            0.5 * (qw * wz + qx * wy - qy * wx),
        )
        tau_m = self.vehicle.motor_time_constant_s
        if tau_m > 0.0:
            drot = [(c - r) / tau_m for c, r in zip(self._w_cmd_l, rotor, strict=True)]
        else:
            drot = [0.0, 0.0, 0.0, 0.0]
        return [vx, vy, vz, axw, ayw, azw, *dq, dwx, dwy, dwz, *drot]

    def _rk4(self, h: float) -> None:
        x = self._xl
        k1 = self._derivative(x)
        k2 = self._derivative([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)])
        k3 = self._derivative([a + 0.5 * h * b for a, b in zip(x, k2, strict=True)])
        k4 = self._derivative([a + h * b for a, b in zip(x, k3, strict=True)])
        h6 = h / 6.0
        xn = [
            a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
        ]
        n = math.sqrt(xn[6] ** 2 + xn[7] ** 2 + xn[8] ** 2 + xn[9] ** 2)
        xn[6:10] = [c / n for c in xn[6:10]]
        self._accel_l = [(xn[3 + i] - x[3 + i]) / h for i in range(3)]
        self._xl = xn
        self._ground_contact()

    def _ground_contact(self) -> None:
        x = self._xl
        if x[2] > 0.0 or (x[5] > 0.0 and self._net_up_force() > 0.0):
            self._on_ground = False
            return
        # resting on the ground: no penetration, no sinking, attitude kept
        self._on_ground = True
        x[2] = 0.0
        x[3:6] = [0.0, 0.0, 0.0]
        x[10:13] = [0.0, 0.0, 0.0]
        self._accel_l = [0.0, 0.0, 0.0]

    def _net_up_force(self) -> float:
        R = quat_to_matrix(np.array(self._xl[6:10]))
        thrust = sum(c * r * r for c, r in zip(self._c_T_l, self._xl[13:17], strict=True))
        return float(R[2, 2] * thrust + self._f_ext[2] - self._m * GRAVITY_M_S2)

    # --- PhysicsModel --------------------------------------------------------------------

    @property
    def on_ground(self) -> bool:
        return self._on_ground

    @property
    def state(self) -> VehicleState:
        x = self._xl
        return VehicleState(
            t_s=self._t,
            p_enu_m=np.array(x[0:3]),
            v_enu_m_s=np.array(x[3:6]),
            R_enu_flu=quat_to_matrix(np.array(x[6:10])),
            omega_flu_rad_s=np.array(x[10:13]),
            a_enu_m_s2=np.array(self._accel_l),
        )

    @property
    def rotor_speeds_rad_s(self) -> np.ndarray:
        return np.array(self._xl[13:17])

    def step(self, command: RotorCommand, dt_s: float) -> VehicleState:
        """Hold the rotor commands (clipped to the rotor limits) for ``dt_s``."""
        if not command.is_finite():
            raise ValueError(f"non-finite rotor command {command.omega_rad_s!r}")
        self._w_cmd_l = np.clip(
            np.asarray(command.omega_rad_s, dtype=float), 0.0, self._w_hi
        ).tolist()
        if self.vehicle.motor_time_constant_s <= 0.0:
            self._xl[13:17] = list(self._w_cmd_l)
        n = max(1, round(dt_s / self.physics_dt_s))
        h = dt_s / n
        for _ in range(n):
            self._rk4(h)
            self._t += h
        return self.state

    def imu(self) -> ImuSample:
        """Gyro and specific force ``R^T (a + g e3)`` (accelerometer reading), body FLU."""
        R = quat_to_matrix(np.array(self._xl[6:10]))
        f = R.T @ (np.array(self._accel_l) + GRAVITY_M_S2 * np.array([0.0, 0.0, 1.0]))
        return ImuSample(t_s=self._t, omega_flu_rad_s=np.array(self._xl[10:13]), f_flu_m_s2=f)
