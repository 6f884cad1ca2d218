"""An EKF2-like position estimate fed by external vision, with EKF2's timing rules.

Not a Kalman filter: the shim's estimate follows the vision samples exactly and keeps the
*timing* behaviour that matters for failsafe tests (PX4 v1.14 ``EKF2``):

* a vision sample is fused when ``EKF2_EV_CTRL`` has the horizontal (bit 0) or vertical
  (bit 1) position bit; between samples the estimate moves with the IMU (here: the true
  velocity, as a perfect IMU integration would);
* vision fusion stops when no sample arrived for ``EV_FUSION_TIMEOUT_S`` = 0.4 s
  (EKF2's ``_params.reset_timeout_max`` / vision timeout); the filter then *dead reckons*:
  it integrates the measured acceleration, with a constant accelerometer bias error, so the
  estimate drifts as a real one does;
* the local position is declared invalid ``EKF2_NOAID_TOUT`` (default 5 s) after the last
  fused sample.

Before any vision sample, ``truth_fallback=True`` makes the estimate equal the true state
(as with a GPS-like aiding source); otherwise the position is invalid and arming is refused.
Everything here is world NED / body FRD (PX4's frames) and SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.frames import Vec3

#: EKF2 stops fusing external vision this long after the last sample (s).
EV_FUSION_TIMEOUT_S = 0.4

EV_CTRL_HPOS = 1
EV_CTRL_VPOS = 2
EV_CTRL_VEL = 4
EV_CTRL_YAW = 8


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    ev_ctrl: int = 15  # EKF2_EV_CTRL
    no_aid_timeout_s: float = 5.0  # EKF2_NOAID_TOUT
    fusion_timeout_s: float = EV_FUSION_TIMEOUT_S
    #: accelerometer bias error integrated while dead reckoning (m/s^2, NED)
    dead_reckoning_bias_ned_m_s2: tuple[float, float, float] = (0.08, -0.05, 0.03)


@dataclass(frozen=True, slots=True)
class PositionEstimate:
    """What LOCAL_POSITION_NED, ODOMETRY and the position controller see (NED, SI)."""

    p_ned_m: Vec3
    v_ned_m_s: Vec3
    valid: bool  # local position usable (xy and z)
    fusing_vision: bool
    dead_reckoning: bool
    source: str  # "vision", "dead_reckoning", "truth" or "none"
    reset_counter: int = 0


@dataclass
class _Sample:
    t_s: float
    p_ned_m: Vec3


@dataclass
class VisionEstimator:
    """Position estimate with EKF2's vision timing (see the module docstring)."""

    params: EstimatorParams = field(default_factory=EstimatorParams)
    truth_fallback: bool = False

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._last: _Sample | None = None
        self._p_ned_m = np.zeros(3)
        self._v_ned_m_s = np.zeros(3)
        self._dr_since_s: float | None = None
        self.accepted = 0
        self.rejected = 0
        self.reset_counter = 0

    def set_params(self, params: EstimatorParams) -> None:
        self.params = params

    @property
    def uses_position(self) -> bool:
        return bool(self.params.ev_ctrl & (EV_CTRL_HPOS | EV_CTRL_VPOS))

    def on_vision(self, t_s: float, p_ned_m: Vec3) -> bool:
        """Offer one vision position (arrival time ``t_s``); returns whether it was fused."""
        p = np.asarray(p_ned_m, dtype=float)
        if p.shape != (3,) or not bool(np.all(np.isfinite(p))) or not self.uses_position:
            self.rejected += 1
            return False
        if self._last is None or t_s - self._last.t_s > self.params.fusion_timeout_s:
            self.reset_counter += 1  # EKF2 resets the position to vision when fusion restarts
        self._last = _Sample(t_s, p.copy())
        self.accepted += 1
        return True

    def last_vision_age_s(self, t_s: float) -> float:
        return math.inf if self._last is None else t_s - self._last.t_s

    def fusing(self, t_s: float) -> bool:
        return self._last is not None and t_s - self._last.t_s <= self.params.fusion_timeout_s

    def update(
        self, t_s: float, dt_s: float, p_true_ned_m: Vec3, v_true_ned_m_s: Vec3, a_true_ned: Vec3
    ) -> PositionEstimate:
        """Advance to ``t_s`` given the truth (the IMU is perfect in the shim)."""
        last = self._last
        if last is None:
            if self.truth_fallback:
                self._p_ned_m = np.array(p_true_ned_m, dtype=float)
                self._v_ned_m_s = np.array(v_true_ned_m_s, dtype=float)
                return self._estimate(True, False, False, "truth")
            self._p_ned_m = np.zeros(3)
            self._v_ned_m_s = np.asarray(v_true_ned_m_s, dtype=float).copy()
            return self._estimate(False, False, False, "none")
        age = t_s - last.t_s
        if age <= self.params.fusion_timeout_s:
            # fused: the vision position carried forward by the (perfect) inertial velocity
            self._dr_since_s = None
            self._v_ned_m_s = np.asarray(v_true_ned_m_s, dtype=float).copy()
            self._p_ned_m = last.p_ned_m + self._v_ned_m_s * max(0.0, age)
            return self._estimate(True, True, False, "vision")
        if self.truth_fallback:
            self._p_ned_m = np.array(p_true_ned_m, dtype=float)
            self._v_ned_m_s = np.array(v_true_ned_m_s, dtype=float)
            return self._estimate(True, False, False, "truth")
        # dead reckoning: integrate the accelerometer with its bias error
        if self._dr_since_s is None:
            self._dr_since_s = t_s
        bias = np.asarray(self.params.dead_reckoning_bias_ned_m_s2, dtype=float)
        a = np.asarray(a_true_ned, dtype=float) + bias
        self._p_ned_m = self._p_ned_m + self._v_ned_m_s * dt_s + 0.5 * a * dt_s * dt_s
        self._v_ned_m_s = self._v_ned_m_s + a * dt_s
        valid = age <= self.params.no_aid_timeout_s
        return self._estimate(valid, False, True, "dead_reckoning")

    def _estimate(self, valid: bool, fusing: bool, dr: bool, source: str) -> PositionEstimate:
        return PositionEstimate(
            p_ned_m=self._p_ned_m.copy(),
            v_ned_m_s=self._v_ned_m_s.copy(),
            valid=valid,
            fusing_vision=fusing,
            dead_reckoning=dr,
            source=source,
            reset_counter=self.reset_counter,
        )
