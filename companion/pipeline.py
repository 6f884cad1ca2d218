"""The control pipeline, pure: sensor samples and time in, a PX4 command out.

estimator -> planner (50 Hz) -> controller (100 Hz) -> command for one of the two paths:

* ``rates``: body rates converted FLU -> FRD (the PX4 boundary) and the thrust in newtons
  converted to PX4's normalised thrust by the vehicle's thrust curve (what MAVSDK's
  ``set_attitude_rate`` carries);
* ``actuators``: ``tau_d`` + thrust -> rotor allocation -> rotor speeds and the
  normalised motor outputs (what SET_ACTUATOR_CONTROL_TARGET carries; PX4 1.13 and older,
  or the simulator). PX4's outputs are *thrust*-linear through ``THR_MDL_FAC`` = k:
  a motor at output ``u`` makes ``f_max ((1 - k) u + k u^2)`` with ``f_max = c_T w_max^2``,
  so ``u`` is the inverse of that at ``f = c_T w^2`` (for k = 0, ``u = (w / w_max)^2``).

The service (``companion.service``) and the lockstep simulator (``sim.lockstep``) both
drive this one object, so what is benchmarked is what flies. No I/O, no clock: every
call takes its time argument (monotonic seconds).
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
from companion.frames import flu_to_frd
from companion.planning.mpc import MpcPlanner, Plan
from companion.planning.references import PositionPath, ReferenceSource
from companion.types import ControlOutput, ImuSample, MocapSample, Reference, VehicleState

CONTROLLER_NAMES = ("paper", "geometric")
COMMAND_PATHS = ("rates", "actuators")


def make_controller(name: str, vehicle: VehicleParams, gains: GainSet) -> Controller:
    if name == "paper":
        return PaperController(vehicle, gains.paper)
    if name == "geometric":
        return GeometricController(vehicle, gains.geometric)
    raise ValueError(f"unknown controller {name!r}; choose one of {CONTROLLER_NAMES}")


@dataclass(frozen=True, slots=True)
class Command:
    """One control step's output, ready for the PX4 boundary."""

    t_s: float
    path: str
    omega_sp_frd_rad_s: np.ndarray  # rates path: body-rate setpoint, FRD
    thrust_norm: float  # PX4 normalised collective thrust, 0..1
    rotor_speeds_rad_s: np.ndarray  # actuators path: rotor speed commands, motor numbering
    motor_norm: np.ndarray  # actuators path: thrust-linear output per motor, 0..1
    output: ControlOutput  # the controller's own output (diagnostics)
    reference: Reference
    state: VehicleState

    def is_finite(self) -> bool:
        return bool(
            math.isfinite(self.thrust_norm)
            and np.all(np.isfinite(self.omega_sp_frd_rad_s))
            and np.all(np.isfinite(self.motor_norm))
        )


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
        self.controller = make_controller(controller, vehicle, gains)
        self.estimator = StateEstimator(estimator)
        self.planner = MpcPlanner(planner)
        self.allocator = Allocator(vehicle)
        self._w_max = vehicle.rotor_speed_max_rad_s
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

    def set_waypoint(self, p_enu_m: np.ndarray, yaw_enu_rad: float) -> None:
        self.analytic_reference = None
        self.planner.set_waypoint(p_enu_m, yaw_enu_rad)

    def set_path(self, path: PositionPath, *, analytic: ReferenceSource | None = None) -> None:
        self.planner.set_path(path)
        self.analytic_reference = analytic

    @property
    def plan(self) -> Plan | None:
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

    def motor_outputs(self, rotor_speeds_rad_s: np.ndarray) -> np.ndarray:
        """PX4 motor outputs (0..1, thrust-linear by ``THR_MDL_FAC``) for rotor speeds."""
        curve = self.vehicle.thrust_curve
        # each motor's thrust as a fraction of its maximum, inverted through the same curve
        y = (np.asarray(rotor_speeds_rad_s, dtype=float) / self._w_max) ** 2
        return np.array([curve.normalised_from_newtons(float(f) * curve.max_thrust_N) for f in y])

    def control_step(
        self,
        t_s: float,
        *,
        on_ground: bool = False,
        state: VehicleState | None = None,
        hold_observer: bool = False,
    ) -> Command:
        """One controller step (100 Hz) on the estimate at ``t_s`` (or the given state).

        ``hold_observer`` keeps the disturbance estimate where it is, as on the ground:
        the service's slow-link mode, where integrating through the link's and PX4's
        attitude-loop lag grew a slow oscillation (fault row 12, measured)."""
        s = self.estimator.estimate(t_s) if state is None else state
        ref = self.reference(t_s)
        out = self.controller.step(s, ref, t_s, on_ground=on_ground or hold_observer)
        curve = self.vehicle.thrust_curve
        if self.path == "rates":
            omega_frd = flu_to_frd(out.omega_d_flu_rad_s)
            rotors = np.zeros(len(self.vehicle.motors))
            motor_norm = rotors
        else:
            alloc = self.allocator.allocate(out.thrust_N, out.tau_d_flu_N_m)
            rotors = alloc.omega_rad_s
            motor_norm = self.motor_outputs(rotors)
            omega_frd = np.zeros(3)
        return Command(
            t_s=t_s,
            path=self.path,
            omega_sp_frd_rad_s=omega_frd,
            thrust_norm=curve.normalised_from_newtons(out.thrust_N),
            rotor_speeds_rad_s=rotors,
            motor_norm=motor_norm,
            output=out,
            reference=ref,
            state=s,
        )
