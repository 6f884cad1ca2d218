"""An EKF2-like estimate fed by external vision, with EKF2's timing and gating rules.

An error-state model, not a full EKF: the estimate is the truth plus an error ``e`` that
only the vision fusion changes (between samples the estimate moves with the IMU, as a
good inertial integration does), so what EKF2 gets wrong with the companion's data is what
the estimate gets wrong here (PX4 v1.15 ``src/modules/ekf2``):

* a vision sample is fused when ``EKF2_EV_CTRL`` has the horizontal (bit 0) or vertical
  (bit 1) position bit, at its *sample time*: the message's ``time_usec`` mapped to PX4's
  clock once PX4's TIMESYNC filter converged (``mavlink_receiver.cpp``
  ``_mavlink_timesync.sync_stamp()``; before that the arrival time), less
  ``EKF2_EV_DELAY`` (``estimator_interface.cpp`` ``setExtVisionData``). The innovation is
  the sample against where the estimate *was* at that time; a wrong delay shows as a lag
  of the estimate (speed times the delay error), as on a real vehicle;
* fusion: ``e += K (innovation)`` with ``K`` the steady-state Kalman gain of EKF2's
  position and velocity states (accelerometer noise ``EKF2_ACC_NOISE`` 0.35 m/s^2)
  against the vision noise ``max(EKF2_EVP_NOISE, the message's variance)``; so vision noise
  is smoothed and a step is followed over a few samples, not at once;
* the innovation gate (``ev_pos_control.cpp``, ``updateAidSourceStatus``): a sample whose
  innovation exceeds ``EKF2_EVP_GATE`` standard deviations of the innovation is rejected;
  after 1 s without a fused sample (``common.h`` ``no_aid_timeout_max``) the next sample
  resets the position to vision (``reset_counter`` + 1);
* a changed ``reset_counter`` in the vision message (``ev_control.cpp``: ``ev_reset``)
  resets the position to the sample, ungated;
* fusion starts, and restarts after a stop, only on a sample less than ``EV_MAX_INTERVAL``
  (200 ms, ``common.h``) after the previous one (``ev_control.cpp``
  ``starting_conditions_passing``): a lone sample, or samples 5 Hz or slower, never start it;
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

import functools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from companion.frames import Vec3

#: EKF2 stops fusing external vision this long after the last sample (s).
EV_FUSION_TIMEOUT_S = 0.4
#: EKF/common.h EV_MAX_INTERVAL (200 ms): vision fusion starts (or restarts after a stop)
#: only on a sample less than this after the one before it (ev_control.cpp
#: ``starting_conditions_passing``); the stop is at 2 x EV_MAX_INTERVAL (the 0.4 s above)
EV_MAX_INTERVAL_S = 0.2

#: common.h no_aid_timeout_max: a gated-out source resets after this long without fusion
EV_GATE_RESET_S = 1.0
#: EKF2_ACC_NOISE default (m/s^2): the process noise of the position/velocity states
ACC_NOISE_M_S2 = 0.35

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
    ev_delay_s: float = 0.0  # EKF2_EV_DELAY
    evp_noise_m: float = 0.1  # EKF2_EVP_NOISE
    evp_gate_sd: float = 5.0  # EKF2_EVP_GATE
    #: EKF2_DELAY_MAX: a sample older than this plus 100 ms at arrival is never fused
    delay_max_s: float = 0.2

    @classmethod
    def from_px4(cls, param: Callable[[str], float]) -> EstimatorParams:
        """From PX4's EKF2_* parameters (``param``: a name's value, in PX4's units)."""
        return cls(
            ev_ctrl=int(param("EKF2_EV_CTRL")),
            no_aid_timeout_s=param("EKF2_NOAID_TOUT") * 1e-6,
            ev_delay_s=param("EKF2_EV_DELAY") * 1e-3,
            evp_noise_m=param("EKF2_EVP_NOISE"),
            evp_gate_sd=param("EKF2_EVP_GATE"),
            delay_max_s=param("EKF2_DELAY_MAX") * 1e-3,
        )


@functools.lru_cache(maxsize=64)
def steady_state_gain(
    dt_s: float, meas_sd_m: float, acc_sd: float = ACC_NOISE_M_S2
) -> tuple[float, float]:
    """(position gain, innovation standard deviation) of a steady-state Kalman filter on
    one axis's position and velocity driven by white acceleration ``acc_sd``, measuring the
    position with ``meas_sd_m`` every ``dt_s`` (EKF2's vision position fusion, per axis).
    Cached: a sender that fills in its own variance gets it solved once per value, not per
    sample."""
    F = np.array([[1.0, dt_s], [0.0, 1.0]])
    G = np.array([[0.5 * dt_s * dt_s], [dt_s]])
    Q = (G @ G.T) * acc_sd * acc_sd
    R = meas_sd_m * meas_sd_m
    P = np.eye(2)
    k = 0.0
    s = R
    for _ in range(2000):
        P = F @ P @ F.T + Q
        s = float(P[0, 0] + R)
        K = P[:, 0] / s
        k = float(K[0])
        P = P - np.outer(K, P[0, :])
    return k, math.sqrt(s)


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
        self.gated = 0  # rejected by the innovation gate
        self.reset_counter = 0
        self._error_ned_m = np.zeros(3)  # estimate - truth while fusing
        self._truth: deque[tuple[float, np.ndarray]] = deque(maxlen=400)
        self._last_fused_s = -math.inf
        self._last_arrival_s: float | None = None
        self._prev_sample_s: float | None = None  # ev_control.cpp _ev_sample_prev.time_us
        self.not_started = 0  # samples that could not start fusion (EV_MAX_INTERVAL)
        self._msg_reset_counter: int | None = None

    def set_params(self, params: EstimatorParams) -> None:
        self.params = params

    def _truth_at(self, t_s: float) -> np.ndarray | None:
        """The true position at ``t_s``, interpolated between the last second's ticks (and
        extrapolated from the last two past the newest)."""
        h = self._truth
        if not h:
            return None
        if len(h) == 1 or t_s <= h[0][0]:
            return h[0][1] if t_s <= h[0][0] else h[-1][1]
        newer = h[-1]
        for older in reversed(h):
            if older[0] <= t_s or older is h[0]:
                break
            newer = older
        if older is newer:
            older = h[-2]
        span = newer[0] - older[0]
        if span <= 0.0:
            return newer[1]
        w = (t_s - older[0]) / span
        between: np.ndarray = older[1] + w * (newer[1] - older[1])
        return between

    @property
    def uses_position(self) -> bool:
        return bool(self.params.ev_ctrl & (EV_CTRL_HPOS | EV_CTRL_VPOS))

    def on_vision(
        self,
        t_s: float,
        p_ned_m: Vec3,
        *,
        sample_time_s: float | None = None,
        reset_counter: int | None = None,
        variance_m2: float = math.nan,
    ) -> bool:
        """Offer one vision position arriving at ``t_s``, measured at ``sample_time_s``
        (PX4's clock; the arrival time when None, as PX4 before its TIMESYNC converged),
        with the message's ``reset_counter`` and position variance; returns whether it was
        fused. ``EKF2_EV_DELAY`` is subtracted here."""
        p = np.asarray(p_ned_m, dtype=float)
        if p.shape != (3,) or not bool(np.all(np.isfinite(p))) or not self.uses_position:
            self.rejected += 1
            return False
        prm = self.params
        t_sample = (t_s if sample_time_s is None else sample_time_s) - prm.ev_delay_s
        if t_s - t_sample > prm.delay_max_s + 0.1:
            self.rejected += 1  # RingBuffer::pop_first_older_than: behind the horizon
            return False
        # EKF2 restarts vision fusion (a reset) when the *data* stopped for 0.4 s; samples
        # that arrive but fail the gate keep it running until no_aid_timeout_max
        last_arrival = self._last_arrival_s
        self._last_arrival_s = t_s
        restart = last_arrival is None or t_s - last_arrival > prm.fusion_timeout_s
        prev_sample = self._prev_sample_s
        self._prev_sample_s = t_sample
        if restart and (prev_sample is None or t_sample - prev_sample >= EV_MAX_INTERVAL_S):
            # ev_control.cpp: starting needs this sample < EV_MAX_INTERVAL after the last
            self.not_started += 1
            self.rejected += 1
            self._last_arrival_s = None  # still stopped: the next sample may start it
            return False
        msg_reset = (
            reset_counter is not None
            and self._msg_reset_counter is not None
            and reset_counter != self._msg_reset_counter
        )
        if reset_counter is not None:
            self._msg_reset_counter = reset_counter
        truth = self._truth_at(t_sample)
        if truth is None:
            truth = p
        innovation = p - (truth + self._error_ned_m)
        if restart or msg_reset:
            # EKF2 resets the position to vision when fusion (re)starts or the source reset
            self._error_ned_m = p - truth
            self.reset_counter += 1
        else:
            noise = prm.evp_noise_m
            if math.isfinite(variance_m2) and variance_m2 > 0.0:
                noise = max(noise, math.sqrt(variance_m2))
            k, innov_sd = steady_state_gain(0.01, noise)
            if float(np.max(np.abs(innovation))) > max(prm.evp_gate_sd, 1.0) * innov_sd:
                if t_s - self._last_fused_s <= EV_GATE_RESET_S:
                    self.gated += 1
                    self.rejected += 1
                    return False
                # gated out for longer than no_aid_timeout_max: reset to vision
                self._error_ned_m = p - truth
                self.reset_counter += 1
            else:
                self._error_ned_m = self._error_ned_m + k * innovation
        self._last_fused_s = t_s
        self._last = _Sample(t_s, p.copy())
        self.accepted += 1
        return True

    def last_vision_age_s(self, t_s: float) -> float:
        return math.inf if self._last is None else t_s - self._last.t_s

    def fusing(self, t_s: float) -> bool:
        return self._last is not None and t_s - self._last.t_s <= self.params.fusion_timeout_s

    def fusing_yaw(self, t_s: float) -> bool:
        """Vision yaw is fused: only with ``EKF2_EV_CTRL`` bit 3 (``ev_yaw_control.cpp``)."""
        return bool(self.params.ev_ctrl & EV_CTRL_YAW) and self.fusing(t_s)

    def update(
        self, t_s: float, dt_s: float, p_true_ned_m: Vec3, v_true_ned_m_s: Vec3, a_true_ned: Vec3
    ) -> PositionEstimate:
        """Advance to ``t_s`` given the truth (the inertial propagation between vision
        samples is exact; the error ``e`` changes only at fusion)."""
        self._truth.append((t_s, np.array(p_true_ned_m, dtype=float)))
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
            # fused: the truth plus the fusion's error, carried by the inertial propagation
            self._dr_since_s = None
            self._v_ned_m_s = np.asarray(v_true_ned_m_s, dtype=float).copy()
            self._p_ned_m = np.asarray(p_true_ned_m, dtype=float) + self._error_ned_m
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


#: time constant of EKF2's attitude aiding (tilt from gravity, heading from vision), s
ATT_AIDING_TAU_S = 0.5
#: noise of one aiding sample (rad): the accelerometer's tilt (0.05 m/s^2 / g) and vision yaw
ATT_AIDING_NOISE_RAD = 0.005
#: heading from the magnetometer (EKF2 without vision yaw, ``EKF2_EV_CTRL`` bit 3 clear): an
#: indoor field's deviation (a constant heading error, about world down) and its noise per
#: sample (rad); the shim's values, not PX4's
MAG_HEADING_BIAS_RAD = math.radians(3.0)
MAG_HEADING_NOISE_RAD = 0.02


class AttitudeEstimator:
    """EKF2's attitude (``vehicle_attitude``, from its output predictor) as an error model:
    the gyro PX4 reads (noise, the bias EKF2 has not removed) integrated at the IMU rate,
    pulled toward the aiding (tilt from the accelerometer, heading from vision) with time
    constant :data:`ATT_AIDING_TAU_S`, the aiding itself noisy. So the attitude PX4 reports
    and flies on (ATTITUDE, ATTITUDE_QUATERNION, ODOMETRY, its attitude controller) carries
    the gyro's integrated noise and bias, about 0.05 deg here, instead of being the truth.
    Starts at the truth (after EKF2's tilt alignment at boot). World NED, body FRD;
    quaternions (w, x, y, z), float arithmetic (``companion.estimation._math``: this runs
    every 400 Hz tick)."""

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)
        self._noise = self._rng.standard_normal((4096, 3)) * ATT_AIDING_NOISE_RAD
        self._i = 0
        self._q: tuple[float, float, float, float] | None = None

    def reset(self) -> None:
        self._q = None

    @property
    def q_ned_frd(self) -> np.ndarray | None:
        return None if self._q is None else np.array(self._q)

    @property
    def R_ned_frd(self) -> np.ndarray | None:
        from companion.frames import quat_to_matrix

        return None if self._q is None else quat_to_matrix(np.array(self._q))

    def update(
        self,
        now_s: float,
        dt_s: float,
        q_true_ned_frd: np.ndarray,
        gyro_frd_rad_s: Vec3,
        *,
        heading_from_vision: bool = True,
    ) -> None:
        """One IMU period. ``heading_from_vision``: EKF2 fuses vision yaw (``EKF2_EV_CTRL``
        bit 3 and vision fusing, ``ev_yaw_control.cpp``); otherwise the heading aiding is
        the magnetometer's (:data:`MAG_HEADING_BIAS_RAD` off the truth, noisier)."""
        qt = tuple(float(c) for c in q_true_ned_frd)
        if not heading_from_vision:
            from companion.estimation._math import qmul as _qmul

            h = 0.5 * MAG_HEADING_BIAS_RAD  # the truth turned about world down by the bias
            qt = _qmul(math.cos(h), 0.0, 0.0, math.sin(h), *qt)
        if self._q is None:
            self._q = (qt[0], qt[1], qt[2], qt[3])
            return
        from companion.estimation._math import qexp, qmul

        g = gyro_frd_rad_s
        q = qmul(*self._q, *qexp(float(g[0]) * dt_s, float(g[1]) * dt_s, float(g[2]) * dt_s))
        # the aiding: the rotation from the estimate to the truth, measured with noise
        e = qmul(q[0], -q[1], -q[2], -q[3], qt[0], qt[1], qt[2], qt[3])
        s = 2.0 if e[0] >= 0.0 else -2.0
        if self._i >= len(self._noise):
            self._noise = self._rng.standard_normal((4096, 3)) * ATT_AIDING_NOISE_RAD
            self._i = 0
        n = self._noise[self._i]
        self._i += 1
        yaw_noise = (
            0.0
            if heading_from_vision
            else float(n[2]) * (MAG_HEADING_NOISE_RAD / ATT_AIDING_NOISE_RAD - 1.0)
        )
        k = min(1.0, dt_s / ATT_AIDING_TAU_S)
        q = qmul(
            *q,
            *qexp(
                k * (s * e[1] + float(n[0])),
                k * (s * e[2] + float(n[1])),
                k * (s * e[3] + float(n[2]) + yaw_noise),
            ),
        )
        norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self._q = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)
