"""The service's inputs (pure): mocap and PX4's IMU into the estimator, and their freshness.

Samples reach this class already checked at their ingest (:mod:`companion.io.mocap` for
mocap: size, CDR, finite, unit quaternion, range, order, age; the PX4 link for the
IMU), on the asyncio loop, in arrival order. It

* keeps the newest mocap sample (the one place the service holds it: pre-arm and the
  in-flight attitude agreement read it here),
* drops frozen repeats (:class:`companion.service.safety.FrozenMocapDetector`: identical
  poses while PX4's IMU shows motion) before they reach the estimator,
* feeds the estimator, and reports when it reset itself to a mocap pose, with the size of
  the jump the estimator measured (:attr:`StateEstimator.last_reset_jump_m`),
* answers what the checks ask: the estimate now, the estimator's health, and how old the
  newest mocap pose and PX4's attitude and IMU are (:class:`VehicleView`: the vehicle
  link's read side).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.estimation.estimator import EstimatorHealth, StateEstimator
from companion.io.px4link.protocol import Px4State
from companion.service.safety import FrozenMocapDetector
from companion.service.safety_settings import SafetySettings
from companion.types import ImuSample, MocapSample, VehicleState

#: What the director and the safety layer read of PX4: the PX4 link's read side
#: (:class:`companion.io.px4link.protocol.Px4State`; modes and landed states as enums)
VehicleView = Px4State


@dataclass(frozen=True, slots=True)
class MocapIntake:
    """What became of one mocap sample."""

    frozen: bool  # a frozen repeat: not given to the estimator
    fused: bool  # the estimator used it (a reset to it included)
    reset_jump_m: float = math.nan  # the estimator reset to it: how far its position moved

    @property
    def reset(self) -> bool:
        return not math.isnan(self.reset_jump_m)


class Inputs:
    """Mocap and IMU samples into the estimator (see the module docstring)."""

    def __init__(
        self, estimator: StateEstimator, safety: SafetySettings, vehicle: VehicleView
    ) -> None:
        self.estimator = estimator
        self.vehicle = vehicle
        self.frozen = FrozenMocapDetector(safety)
        self.last_mocap: MocapSample | None = None
        self.frozen_dropped = 0

    def on_mocap(self, sample: MocapSample, *, airborne: bool) -> MocapIntake:
        """One checked sample (``airborne``: the vehicle flies, so it is never still)."""
        used = self.frozen.on_sample(sample, self.last_mocap, airborne)
        self.last_mocap = sample
        if not used:
            self.frozen_dropped += 1
            return MocapIntake(frozen=True, fused=False)
        est = self.estimator
        resets = est.resets
        fused = est.add_mocap(sample)
        if est.resets != resets:
            return MocapIntake(frozen=False, fused=True, reset_jump_m=est.last_reset_jump_m)
        return MocapIntake(frozen=False, fused=fused)

    def on_imu(self, sample: ImuSample) -> None:
        self.estimator.add_imu(sample)
        self.frozen.on_imu(sample)

    def estimate(self, now: float) -> VehicleState | None:
        """The estimate at ``now``, or ``None`` before the first pose (or if not finite)."""
        est = self.estimator
        if not est.initialised:
            return None
        s = est.estimate(now)
        return s if s.is_finite() else None

    def health(self, now: float) -> EstimatorHealth:
        return self.estimator.health(now)

    def ages(self, now: float) -> tuple[float, float, float]:
        """(mocap age, PX4 attitude age, PX4 IMU age), s."""
        att = self.vehicle.attitude
        imu = self.vehicle.last_imu
        return (
            self.estimator.age_of_last_mocap_s(now),
            (now - att.t_s) if att is not None else math.inf,
            (now - imu.t_s) if imu is not None else math.inf,
        )
