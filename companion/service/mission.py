"""Tasks the service flies, the reference paths they need and their completion (pure).

A :class:`Task` is what the vehicle does while the lifecycle is in TAKEOFF / FLYING /
LANDING: hold a point (``takeoff``, ``hover``, ``goto``), fly to a path's start
(``path_approach``), follow a path (``path``), or descend (``landing``). The flight director
(:mod:`companion.service.flight`, its states' shared
:class:`~companion.service.director.context.Flight`) turns a task into planner calls
(:meth:`companion.pipeline.ControlPipeline.set_waypoint` / ``set_path``) and checks its
completion here: :class:`Arrival` (at a point, or settled near it) and :class:`Landing`
(settle, descend on a :class:`LandingRamp`, touch down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.frames import Vec3
from companion.planning.references import FigureEight
from companion.records import TaskRecord
from companion.service.settings import MissionSettings
from companion.types import VehicleState

LANDING_SETTLE_MAX_S = 3.0  # `land`: hover at most this long for the vehicle to slow down
TOUCHDOWN_DEBOUNCE_S = 0.2  # near the ground and slow this long: touchdown
LANDING_FLOOR_BELOW_GROUND_M = 0.05  # the descent ends this far below the ground
#: no ground height known (a take-over): the descent stalled this long against something
DESCENT_STALL_S = 1.0


@dataclass
class Task:
    """One task; ``kind`` in takeoff, hover, goto, path_approach, path, landing, idle."""

    kind: str
    t_start_s: float
    p_enu_m: Vec3 | None = None  # target of takeoff / hover / goto / path_approach
    yaw_enu_rad: float = 0.0
    path: FigureEight | None = None  # path_approach (the path to follow next) and path
    params: dict[str, Any] = field(default_factory=dict)

    def log_record(self) -> TaskRecord:
        """The ``/task`` flight-log record, logged when the task starts."""
        p = None if self.p_enu_m is None else np.asarray(self.p_enu_m, dtype=float).tolist()
        path = self.path if self.kind == "path" else None
        return TaskRecord(
            t_s=self.t_start_s,
            kind=self.kind,
            yaw_enu_rad=self.yaw_enu_rad,
            p_enu_m=p,
            name=None if path is None else "figure8",
            speed_m_s=None if path is None else path.speed_m_s,
            duration_s=None if path is None else path.duration_s,
            center_enu_m=None if path is None else path.center_enu_m.tolist(),
            start_t_s=None if path is None else path.start_time_s,
            params=dict(self.params),
        )

    def telemetry(self, now_s: float) -> dict[str, Any]:
        """Telemetry's ``task``: the ``/task`` record's fields (no ``t_s``) and its age."""
        out = self.log_record().as_dict()
        del out["t_s"]
        out["age_s"] = now_s - self.t_start_s
        return out


def arrived(state: VehicleState, target_enu_m: Vec3, tolerance_m: float, speed_m_s: float) -> bool:
    """Within ``tolerance_m`` of the target and slower than ``speed_m_s``."""
    return bool(
        np.linalg.norm(state.p_enu_m - target_enu_m) <= tolerance_m
        and np.linalg.norm(state.v_enu_m_s) <= speed_m_s
    )


class Arrival:
    """At the target (``arrival_tolerance_m``, ``arrival_speed_m_s``), or settled near it:
    slower than the arrival speed for ``arrival_settle_s`` within
    ``arrival_settled_tolerance_m`` (a controller without integral action keeps a steady
    offset: the Lee controller's is about 7 cm in z for a 6 % mass error)."""

    def __init__(self, m: MissionSettings) -> None:
        self.m = m
        self._settled_since: float | None = None

    def reset(self) -> None:
        """A new target: the settle time starts again."""
        self._settled_since = None

    def check(self, est: VehicleState, target_enu_m: Vec3, now_s: float) -> bool:
        m = self.m
        if arrived(est, target_enu_m, m.arrival_tolerance_m, m.arrival_speed_m_s):
            return True
        if arrived(est, target_enu_m, m.arrival_settled_tolerance_m, m.arrival_speed_m_s):
            if self._settled_since is None:
                self._settled_since = now_s
            return now_s - self._settled_since >= m.arrival_settle_s
        self._settled_since = None
        return False


class Landing:
    """The landing sequence of ``land`` in offboard.

    Settle first: hold where the command found the vehicle until it is slower than
    ``arrival_speed_m_s``, at most :data:`LANDING_SETTLE_MAX_S` (starting a descent while
    the vehicle still moves asks the path-mode planner for full jerk, whose feed-forward
    saturates the body rates). Then descend on a :class:`LandingRamp` at
    ``land_speed_m_s`` to just below the ground (contact, without pressing the vehicle
    into it: a controller pushing against the ground with little thrust left tips it
    over). Touchdown: near the ground (``touchdown_height_m`` above the take-off height)
    and slow for :data:`TOUCHDOWN_DEBOUNCE_S` (a bounce is not a touchdown); with no
    ground height known (a take-over), PX4's land detector, or a descent stalled against
    the ground.
    """

    def __init__(self, m: MissionSettings) -> None:
        self.m = m
        self.ramp: LandingRamp | None = None
        self._touchdown_since: float | None = None
        self._stalled_since: float | None = None

    def start(self) -> None:
        self.ramp = None
        self._touchdown_since = None
        self._stalled_since = None

    def descent(
        self,
        est: VehicleState,
        start_enu_m: Vec3,
        now_s: float,
        settling_for_s: float,
        ground_z_m: float | None,
        yaw_enu_rad: float,
    ) -> LandingRamp | None:
        """The descent from ``start_enu_m`` (the landing's hold point) to start now (once:
        ``None`` while settling and after it started)."""
        if self.ramp is not None:
            return None
        slow = float(np.linalg.norm(est.v_enu_m_s)) < self.m.arrival_speed_m_s
        if not slow and settling_for_s < LANDING_SETTLE_MAX_S:
            return None
        floor = ground_z_m if ground_z_m is not None else float(est.p_enu_m[2]) - 5.0
        self.ramp = LandingRamp(
            start_enu_m,
            now_s,
            self.m.land_speed_m_s,
            floor - LANDING_FLOOR_BELOW_GROUND_M,
            yaw_enu_rad,
        )
        return self.ramp

    def near_ground(self, est: VehicleState, ground_z_m: float | None) -> bool:
        return (
            ground_z_m is not None
            and float(est.p_enu_m[2]) - ground_z_m < self.m.touchdown_height_m
        )

    def touchdown(
        self,
        est: VehicleState,
        now_s: float,
        ground_z_m: float | None,
        px4_landed_state: str | None,
        reference_enu_m: Vec3 | None,
    ) -> bool:
        if self.ramp is None:
            return False  # still settling
        vz = abs(float(est.v_enu_m_s[2]))
        if self.near_ground(est, ground_z_m) and vz < 0.3:
            if self._touchdown_since is None:
                self._touchdown_since = now_s
            return now_s - self._touchdown_since >= TOUCHDOWN_DEBOUNCE_S
        self._touchdown_since = None
        if ground_z_m is not None:
            return False  # PX4's land detector alone is not trusted when the ground is known
        if px4_landed_state == "ON_GROUND" and vz < 0.1:
            return True
        # no ground height known (a take-over): the descent stopped against the ground
        stalled = (
            reference_enu_m is not None
            and float(reference_enu_m[2]) < float(est.p_enu_m[2]) - 0.15
            and vz < 0.05
        )
        if not stalled:
            self._stalled_since = None
            return False
        if self._stalled_since is None:
            self._stalled_since = now_s
        return now_s - self._stalled_since > DESCENT_STALL_S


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
