"""Tasks the service flies and the reference paths they need (pure).

A :class:`Task` is what the vehicle does while the lifecycle is in TAKEOFF / FLYING /
LANDING: hold a point (``takeoff``, ``hover``, ``goto``), fly to a path's start
(``path_approach``), follow a path (``path``), or descend (``landing``). The service turns a
task into planner calls (:meth:`companion.pipeline.ControlPipeline.set_waypoint` /
``set_path``) and checks its completion (:func:`arrived`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.frames import Vec3
from companion.planning.references import FigureEight
from companion.types import VehicleState


@dataclass
class Task:
    """One task; ``kind`` in takeoff, hover, goto, path_approach, path, landing, idle."""

    kind: str
    t_start_s: float
    p_enu_m: Vec3 | None = None  # target of takeoff / hover / goto / path_approach
    yaw_enu_rad: float = 0.0
    path: FigureEight | None = None  # path_approach (the path to follow next) and path
    params: dict[str, Any] = field(default_factory=dict)

    def log_record(self) -> dict[str, Any]:
        """The ``/task`` flight-log payload (companion.flightlog)."""
        rec: dict[str, Any] = {"kind": self.kind, "yaw_enu_rad": self.yaw_enu_rad}
        if self.p_enu_m is not None:
            rec["p_enu_m"] = np.asarray(self.p_enu_m, dtype=float).tolist()
        if self.path is not None and self.kind == "path":
            rec.update(
                name="figure8",
                speed_m_s=self.path.speed_m_s,
                duration_s=self.path.duration_s,
                center_enu_m=self.path.center_enu_m.tolist(),
                start_t_s=self.path.start_time_s,
            )
        rec.update(self.params)
        return rec

    def telemetry(self, now_s: float) -> dict[str, Any]:
        out = self.log_record()
        out["age_s"] = now_s - self.t_start_s
        return out


def arrived(state: VehicleState, target_enu_m: Vec3, tolerance_m: float, speed_m_s: float) -> bool:
    """Within ``tolerance_m`` of the target and slower than ``speed_m_s``."""
    return bool(
        np.linalg.norm(state.p_enu_m - target_enu_m) <= tolerance_m
        and np.linalg.norm(state.v_enu_m_s) <= speed_m_s
    )


class LandingRamp:
    """Descent profile of ``land`` (a position path for the planner's path mode).

    From ``p0`` straight down, starting at ``t0_s``: the speed rises smoothly to
    ``speed_m_s`` over ``accel_s`` (``v(tau) = V smoothstep(tau / accel_s)``, so position,
    velocity and acceleration are continuous and the planner needs no jerk spike), then
    stays there down to ``floor_z_m`` (below the ground, so the vehicle is pressed onto
    it), where it holds. The service starts it once the vehicle has settled (hovering).
    """

    def __init__(
        self,
        p0_enu_m: ArrayLike,
        t0_s: float,
        speed_m_s: float,
        floor_z_m: float,
        yaw_enu_rad: float = 0.0,
        accel_s: float = 1.0,
    ) -> None:
        p0 = np.asarray(p0_enu_m, dtype=float)
        if p0.shape != (3,) or not np.all(np.isfinite(p0)):
            raise ValueError(f"p0_enu_m = {p0_enu_m!r} must be 3 finite numbers")
        if not (
            speed_m_s > 0.0 and accel_s > 0.0 and math.isfinite(floor_z_m) and math.isfinite(t0_s)
        ):
            raise ValueError("speed and accel_s must be > 0, floor and t0 finite")
        self.p0_enu_m = p0
        self.t0_s = float(t0_s)
        self.speed_m_s = float(speed_m_s)
        self.accel_s = float(accel_s)
        self.floor_z_m = float(min(floor_z_m, p0[2]))
        self.yaw_enu_rad = float(yaw_enu_rad)

    def descent_m(self, tau_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance descended after ``tau_s`` seconds (>= 0): the integral of the speed."""
        T, V = self.accel_s, self.speed_m_s
        tau = np.clip(tau_s, 0.0, None)
        s = np.clip(tau / T, 0.0, 1.0)
        ramp = V * T * (s**3 - 0.5 * s**4)  # integral of 3 s^2 - 2 s^3 over the ramp
        return np.where(tau <= T, ramp, V * T * 0.5 + V * (tau - T))

    def positions(self, t_s: ArrayLike) -> NDArray[np.float64]:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        z = self.p0_enu_m[2] - self.descent_m(t - self.t0_s)
        out = np.tile(self.p0_enu_m, (t.size, 1))
        out[:, 2] = np.maximum(z, self.floor_z_m)
        return out

    def position(self, t_s: float) -> Vec3:
        return np.asarray(self.positions([t_s])[0], dtype=float)
