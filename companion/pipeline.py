"""The control pipeline, pure: sensor samples and time in, a command out.

estimator -> planner (50 Hz) -> controller (100 Hz) -> the command for one of two paths,
in the paper's frames and SI units (:data:`companion.types.ControlCommand`):

* ``rates``: :class:`~companion.types.RatesThrustCommand`, the body-rate setpoint (FLU)
  and the collective thrust (N);
* ``actuators``: :class:`~companion.types.TorqueThrustCommand`, ``tau_d`` + thrust and the
  rotor speeds the allocation (docs/paper.md eqs. (3)-(4)) gives for them;
* ``motors``: the same command; the PX4 boundary sends the rotor speeds as per-motor
  outputs (PX4's ``actuator_motors``, through its Zenoh bridge).

Everything PX4-side (FRD, normalised thrust, motor outputs) is done by the PX4 boundary,
:mod:`companion.io.px4`. The service (``companion.service``) and the lockstep simulator
(``sim.lockstep``) both drive this one object, so what is benchmarked is what flies. No
I/O, no clock: every call takes its time argument (monotonic seconds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import EstimatorParams, GainSet, PlannerParams, VehicleParams
from companion.control.allocation import Allocator
from companion.control.base import Controller
from companion.control.geometric import GeometricController
from companion.control.paper import PaperController
from companion.estimation.estimator import StateEstimator
from companion.planning.mpc import MpcPlanner
from companion.planning.plan import Plan
from companion.planning.references import PositionPath, ReferenceSource
from companion.types import (
    ControlCommand,
    ControlOutput,
    ImuSample,
    MocapSample,
    RatesThrustCommand,
    Reference,
    TorqueThrustCommand,
    VehicleState,
)

CONTROLLER_NAMES = ("paper", "geometric")
COMMAND_PATHS = ("rates", "actuators", "motors")
#: the paths that fly the torque + thrust command (``motors``: the same command, sent as
#: per-motor outputs by the PX4 boundary)
TORQUE_PATHS = ("actuators", "motors")


def make_controller(name: str, vehicle: VehicleParams, gains: GainSet) -> Controller:
    if name == "paper":
        return PaperController(vehicle, gains.paper)
    if name == "geometric":
        return GeometricController(vehicle, gains.geometric)
    raise ValueError(f"unknown controller {name!r}; choose one of {CONTROLLER_NAMES}")


@dataclass(frozen=True, slots=True)
class ControlStep:
    """One control step: the command and what it was computed from (diagnostics)."""

    t_s: float
    command: RatesThrustCommand | TorqueThrustCommand
    output: ControlOutput  # the controller's own output
    reference: Reference
    state: VehicleState


class ControlPipeline:
    """Estimator + planner + controller + command conversion for one vehicle."""

    def __init__(
        self,
        vehicle: VehicleParams,
        gains: GainSet,
        planner: PlannerParams,
        estimator: EstimatorParams,
        *,
        controller: str = "paper",
        path: str = "rates",
    ) -> None:
        if path not in COMMAND_PATHS:
            raise ValueError(f"unknown command path {path!r}; choose one of {COMMAND_PATHS}")
        self.vehicle = vehicle
        self.path = path
        self.controller = make_controller(controller, vehicle, gains.for_path(path))
        self.estimator = StateEstimator(estimator)
        self.planner = MpcPlanner(planner)
        self.allocator = Allocator(vehicle)
        self._plan: Plan | None = None
        #: when set, the controller is fed this analytic reference instead of the plan
        #: (the paper fed the Lee baseline the figure-eight's analytic derivatives)
        self.analytic_reference: ReferenceSource | None = None

    # --- sensors -------------------------------------------------------------------------

    def add_imu(self, sample: ImuSample) -> bool:
        return self.estimator.add_imu(sample)

    def add_mocap(self, sample: MocapSample) -> bool:
        return self.estimator.add_mocap(sample)

    # --- mission -------------------------------------------------------------------------

    def start_planner(self, state: VehicleState) -> None:
        """(Re)start the planner from a (measured) state, holding that position."""
        self.planner.reset(state.t_s, state.p_enu_m, state.v_enu_m_s, np.zeros(3))
        yaw = math.atan2(float(state.R_enu_flu[1, 0]), float(state.R_enu_flu[0, 0]))
        self.planner.set_waypoint(state.p_enu_m, yaw)
        self.analytic_reference = None
        self._plan = self.planner.step(state.t_s)

    def stop_planner(self) -> None:
        """Forget the plan (a new flight): :attr:`plan` is ``None`` until :meth:`start_planner`."""
        self._plan = None
        self.analytic_reference = None

    def set_waypoint(self, p_enu_m: np.ndarray, yaw_enu_rad: float) -> None:
        self.analytic_reference = None
        self.planner.set_waypoint(p_enu_m, yaw_enu_rad)

    def set_path(self, path: PositionPath, *, analytic: ReferenceSource | None = None) -> None:
        self.planner.set_path(path)
        self.analytic_reference = analytic

    @property
    def plan(self) -> Plan | None:
        """The newest plan; ``None`` before :meth:`start_planner` or after :meth:`stop_planner`."""
        return self._plan

    # --- steps ---------------------------------------------------------------------------

    def plan_step(self, t_s: float) -> Plan:
        """Run the MPC (50 Hz). Falls back inside the planner; never raises on a bad solve."""
        self._plan = self.planner.step(t_s)
        return self._plan

    def reference(self, t_s: float) -> Reference:
        if self.analytic_reference is not None:
            return self.analytic_reference.sample(t_s)
        if self._plan is None:
            raise RuntimeError("the planner has not run yet: call start_planner() first")
        return self._plan.sample(t_s)

    def collective_command(self, thrust_N: float) -> ControlCommand:
        """Collective thrust only, no torque and no body rate, on this pipeline's path (idle
        on the ground, the spool-down after touchdown): every rotor at an equal share."""
        if self.path == "rates":
            return RatesThrustCommand(np.zeros(3), thrust_N)
        n = len(self.vehicle.motors)
        w = math.sqrt(max(0.0, thrust_N) / (n * self.vehicle.c_T_N_s2))
        return TorqueThrustCommand(np.zeros(3), thrust_N, np.full(n, w))

    def control_step(
        self,
        t_s: float,
        *,
        on_ground: bool = False,
        state: VehicleState | None = None,
        hold_observer: bool = False,
    ) -> ControlStep:
        """One controller step (100 Hz) on the estimate at ``t_s`` (or the given state).

        ``hold_observer`` keeps the disturbance estimate where it is, as on the ground:
        the service's slow-link mode, where integrating through the link's and PX4's
        attitude-loop lag grew a slow oscillation (fault row 12, measured)."""
        s = self.estimator.estimate(t_s) if state is None else state
        ref = self.reference(t_s)
        out = self.controller.step(s, ref, t_s, on_ground=on_ground or hold_observer)
        command: RatesThrustCommand | TorqueThrustCommand
        if self.path == "rates":
            command = RatesThrustCommand(out.omega_d_flu_rad_s, out.thrust_N)
        else:
            alloc = self.allocator.allocate(out.thrust_N, out.tau_d_flu_N_m)
            command = TorqueThrustCommand(out.tau_d_flu_N_m, out.thrust_N, alloc.omega_rad_s)
        return ControlStep(t_s=t_s, command=command, output=out, reference=ref, state=s)
