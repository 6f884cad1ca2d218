"""State estimator: delayed motion-capture poses fused with the flight controller's IMU.

Pure (no I/O, no clock): time is the sample stamps and the ``t_s`` argument of
:meth:`StateEstimator.estimate`, all on the receiver's monotonic clock. World ENU, body FLU,
quaternions (w, x, y, z) as in :mod:`companion.frames`. Why it matters: with a filter on
mocap alone and 8 ms of latency the paper controller's figure-eight error grows from 0.8 cm
to 5 cm (docs/facts.md, "Where tracking error comes from"); the controller also needs the
kinematic acceleration ``a = dv/dt`` (docs/paper.md §2, ``F''``).

This module owns the facade :class:`StateEstimator` (entry checks, mode switching, acting on
the gate's verdicts, health, counters) and the types it exports. The float helpers are in
:mod:`~companion.estimation._math`, the state type and the verdicts in
:mod:`~companion.estimation._state`.

Inputs
------
* :class:`~companion.types.MocapSample` -- position and attitude, stamped with the time of
  *measurement* (so a sample arrives ``latency`` after its stamp), ~120 Hz, with dropouts.
* :class:`~companion.types.ImuSample` -- gyro ``omega_m`` (rad/s) and specific force ``f_m``
  (m/s^2), body FLU, at any (irregular) rate.

Two modes
---------
**Inertial** (IMU present; :mod:`~companion.estimation.inertial`): the IMU propagates a
nominal state (position, velocity, attitude, accelerometer and gyro biases), an error-state
Kalman filter corrects it from mocap, and a ring buffer of past states compensates the
mocap delay (a correction is carried to the newer states; a reset moves them rigidly).

**Mocap-only** (no IMU yet, or the IMU lost for ``imu_timeout_s``;
:mod:`~companion.estimation.mocap_only`): a constant-acceleration Kalman filter on position
and a constant-rate one on attitude. Switching to inertial (first IMU sample) starts the
inertial filter from this state; losing the IMU starts this filter from the inertial state.

Outputs (``estimate(t)``)
-------------------------
``p, v, q`` predicted from the newest state to ``t`` (at most ``max_extrapolation_s``)::

    p + v tau + a tau^2 / 2,   v + a tau,   q ⊗ Exp(omega tau)

acceleration ``a = R (f - b_a) - g e3`` low-passed at ``accel_lpf_hz`` (first order, dt
aware), body rate ``omega_m - b_g`` low-passed at ``rate_lpf_hz`` (0 = raw); a ``t`` inside
the IMU buffer is interpolated from the buffered state before it, with raw ``a`` and
``omega``.

Robustness at the entry
-----------------------
Each input is checked once, where it enters the service: a mocap pose at the ingest
(:mod:`companion.io.mocap`: finite, unit quaternion within ``quat_norm_tolerance``, in
range, in order, fresh), an IMU sample at the PX4 boundary
(:func:`companion.io.px4.imu_from_px4`: finite, within the sensor's full scale). The
estimator takes those as given (a pose's quaternion is normalised, not judged) and rejects,
counting (:class:`EstimatorStats`), only what depends on its own state: a stamp that
duplicates or precedes the stream's last, a mocap stamp older than the IMU buffer, an IMU
backlog older than the mocap-only state, and the innovation gate
(:mod:`~companion.estimation.gating`). A gated sample never moves the estimate. When
``reset_after_rejections`` consecutive gated samples agree with each other, the offset is
real (the mocap frame moved, the filter diverged): the last of them resets position and
attitude to the mocap pose; velocity and acceleration are turned by the attitude jump (as
for a moved mocap frame), biases are kept. Random outliers never reset, and neither does a
frozen tracker (a pose repeated bit for bit under new stamps). The estimator counts
the resets (:attr:`StateEstimator.resets`) and measures each one's jump
(:attr:`StateEstimator.last_reset_jump_m`).

Tuning (``config/estimator.toml``): the noise densities and what they trade, in
:mod:`~companion.estimation.inertial`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import EstimatorParams
from companion.estimation._math import R_from_q, qexp, qmul
from companion.estimation._state import EMPTY, FUSE, REJECT, RESET, KinematicState
from companion.estimation.gating import InnovationGate
from companion.estimation.inertial import InertialFilter
from companion.estimation.mocap_only import MocapOnlyFilter
from companion.frames import matrix_to_quat
from companion.types import ImuSample, MocapSample, VehicleState

__all__ = [
    "EstimatorHealth",
    "EstimatorNotReady",
    "EstimatorStats",
    "StateEstimator",
]

_sqrt = math.sqrt

#: Mode names (``StateEstimator.mode``).
MODE_NONE = "uninitialised"
MODE_MOCAP_ONLY = "mocap_only"
MODE_INERTIAL = "inertial"


class EstimatorNotReady(RuntimeError):
    """``estimate()`` was called before the first accepted mocap sample."""


@dataclass(frozen=True, slots=True)
class EstimatorStats:
    """Counts of samples accepted and rejected, by reason, since construction."""

    mocap_accepted: int
    mocap_resets: int  # sustained offset: reset to the mocap pose (not counted as accepted)
    mocap_rejected_duplicate: int
    mocap_rejected_out_of_order: int
    mocap_rejected_too_old: int  # older than the IMU buffer
    mocap_rejected_gated: int  # innovation outside the gate
    imu_accepted: int
    imu_rejected_duplicate: int
    imu_rejected_out_of_order: int
    imu_rejected_too_old: int  # older than the mocap-only state (a late backlog)
    imu_gaps: int  # the IMU went silent for longer than imu_timeout_s
    mode_switches: int

    @property
    def mocap_rejected(self) -> int:
        return (
            self.mocap_rejected_duplicate
            + self.mocap_rejected_out_of_order
            + self.mocap_rejected_too_old
            + self.mocap_rejected_gated
        )

    @property
    def imu_rejected(self) -> int:
        return (
            self.imu_rejected_duplicate + self.imu_rejected_out_of_order + self.imu_rejected_too_old
        )


@dataclass(frozen=True, slots=True)
class EstimatorHealth:
    """What a safety supervisor needs, evaluated at ``now_s`` (receiver monotonic clock)."""

    now_s: float
    initialised: bool
    mode: str  # "uninitialised", "mocap_only" or "inertial"
    mocap_age_s: float  # now - stamp of the last accepted mocap sample (inf if none)
    imu_age_s: float  # now - stamp of the last accepted IMU sample (inf if none)
    mocap_fresh: bool  # mocap_age_s <= mocap_timeout_s
    imu_fresh: bool  # imu_age_s <= imu_timeout_s
    position_std_m: float  # 1-sigma per axis, predicted to now (inf before initialisation)
    attitude_std_rad: float  # 1-sigma per axis, predicted to now
    consecutive_rejections: int  # gated mocap samples in a row
    ok: bool  # initialised, mocap fresh, std within bound, IMU fresh if inertial
    # (gated samples do not refresh the mocap age, so a rejection streak ends "ok")
    problems: tuple[str, ...] = ()  # why ``ok`` is False, for operators (empty when ok)


def _as_list(x: object) -> list[float]:
    """Components of a sample's vector as Python numbers (fast path for ndarrays)."""
    if isinstance(x, np.ndarray):
        out: list[float] = x.tolist()
        return out
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


class StateEstimator:
    """Mocap + IMU state estimator with delay compensation (see the module docstring).

    Feed it with :meth:`add_imu` / :meth:`add_mocap` (in arrival order; each stream's stamps
    must increase), ask :meth:`estimate` at the control time. Not thread-safe.
    """

    def __init__(self, params: EstimatorParams) -> None:
        self._params = params
        self._gate = InnovationGate(params)
        self._ins = InertialFilter(params)
        self._mo = MocapOnlyFilter(params)
        # counters (lifetime; reset() keeps them)
        self._n_m_ok = 0
        self._n_m_reset = 0
        self._n_m_dup = 0
        self._n_m_ooo = 0
        self._n_m_old = 0
        self._n_m_gated = 0
        self._n_i_ok = 0
        self._n_i_dup = 0
        self._n_i_ooo = 0
        self._n_i_old = 0
        self._n_i_gap = 0
        self._n_switch = 0
        self._last_reset_jump_m = math.nan  # of the newest of the _n_m_reset resets
        self.reset()

    # --- lifecycle --------------------------------------------------------------------

    def reset(self, state: VehicleState | None = None, *, velocity_std_m_s: float = 0.1) -> None:
        """Forget everything (counters and :attr:`last_reset_jump_m` excepted). With
        ``state``: start from it.

        The mocap-only filter starts at ``state`` (pose, velocity, acceleration, body rate,
        at ``state.t_s``, position and attitude as uncertain as one mocap sample, velocity
        ``velocity_std_m_s``); the inertial filter starts from it at the next IMU sample.
        Bias estimates return to zero.
        """
        self._mode = MODE_NONE
        self._t_mocap_seen = -math.inf  # newest valid mocap stamp (order check)
        self._t_mocap_ok = -math.inf  # newest accepted mocap stamp
        self._t_imu = -math.inf  # newest accepted IMU stamp
        self._last_pose: tuple[float, ...] = ()  # the previous sample's pose (repeat check)
        self._ins.clear()
        self._mo.clear()
        self._gate.clear()
        if state is not None:
            if not state.is_finite():
                raise ValueError("reset: the state is not finite")
            if not (0.0 < velocity_std_m_s < math.inf):
                raise ValueError(f"reset: velocity_std_m_s = {velocity_std_m_s} must be > 0")
            p, v, q, a, w = (
                [float(x) for x in vec]
                for vec in (
                    state.p_enu_m,
                    state.v_enu_m_s,
                    matrix_to_quat(state.R_enu_flu),
                    state.a_enu_m_s2,
                    state.omega_flu_rad_s,
                )
            )
            self._mo.start(KinematicState(float(state.t_s), *p, *v, *q, *a, *w), velocity_std_m_s)
            self._mode = MODE_MOCAP_ONLY
            self._t_mocap_ok = float(state.t_s)

    # --- properties -------------------------------------------------------------------

    @property
    def params(self) -> EstimatorParams:
        return self._params

    @property
    def initialised(self) -> bool:
        """True once a pose is known (first accepted mocap sample or ``reset(state)``)."""
        return self._mode != MODE_NONE

    @property
    def mode(self) -> str:
        """``"uninitialised"``, ``"mocap_only"`` or ``"inertial"``."""
        return self._mode

    @property
    def gyro_bias_flu_rad_s(self) -> np.ndarray:
        return np.array(self._ins.gyro_bias_flu_rad_s)

    @property
    def accel_bias_flu_m_s2(self) -> np.ndarray:
        return np.array(self._ins.accel_bias_flu_m_s2)

    @property
    def resets(self) -> int:
        """Resets to a mocap pose after a sustained offset since construction
        (``stats.mocap_resets``, without building the stats)."""
        return self._n_m_reset

    @property
    def last_reset_jump_m(self) -> float:
        """How far the newest reset to a mocap pose moved the estimate's position (m), as the
        filter measured it: the newest state's position (``estimate(t)`` is predicted from
        it; in mocap-only mode, predicted to the sample's stamp) before vs after. For a later
        ``t`` the turned velocity adds up to ``|v| (t - t_newest)`` times the attitude jump
        (rad). ``nan`` before the first reset; :meth:`reset` keeps it, as it keeps
        :attr:`resets`: read it when :attr:`resets` changes."""
        return self._last_reset_jump_m

    @property
    def stats(self) -> EstimatorStats:
        return EstimatorStats(
            mocap_accepted=self._n_m_ok,
            mocap_resets=self._n_m_reset,
            mocap_rejected_duplicate=self._n_m_dup,
            mocap_rejected_out_of_order=self._n_m_ooo,
            mocap_rejected_too_old=self._n_m_old,
            mocap_rejected_gated=self._n_m_gated,
            imu_accepted=self._n_i_ok,
            imu_rejected_duplicate=self._n_i_dup,
            imu_rejected_out_of_order=self._n_i_ooo,
            imu_rejected_too_old=self._n_i_old,
            imu_gaps=self._n_i_gap,
            mode_switches=self._n_switch,
        )

    def age_of_last_mocap_s(self, now_s: float) -> float:
        """``now_s`` minus the stamp (measurement time) of the last accepted mocap sample.

        Includes the transport latency; ``inf`` before the first one.
        """
        return now_s - self._t_mocap_ok

    def health(self, now_s: float) -> EstimatorHealth:
        """Freshness, uncertainty and gating state at ``now_s``, for a safety supervisor."""
        pr = self._params
        mocap_age = now_s - self._t_mocap_ok
        imu_age = now_s - self._t_imu
        if self._mode == MODE_INERTIAL:
            pos_var, att_var = self._ins.variances(now_s)
        elif self._mode == MODE_MOCAP_ONLY:
            pos_var, att_var = self._mo.variances(now_s)
        else:
            pos_var = att_var = math.inf
        mocap_fresh = mocap_age <= pr.mocap_timeout_s
        imu_fresh = imu_age <= pr.imu_timeout_s
        pos_std = _sqrt(pos_var)
        problems: list[str] = []
        if self._mode == MODE_NONE:
            problems.append("not initialised (no mocap sample fused yet)")
        if not mocap_fresh:
            problems.append(f"mocap {mocap_age:.3f} s old (limit {pr.mocap_timeout_s:g} s)")
        if pos_std > pr.max_position_std_m and self._mode != MODE_NONE:
            problems.append(f"position 1-sigma {pos_std:.3f} m (limit {pr.max_position_std_m:g} m)")
        if self._mode == MODE_INERTIAL and not imu_fresh:
            problems.append(f"IMU {imu_age:.3f} s old (limit {pr.imu_timeout_s:g} s)")
        ok = not problems
        return EstimatorHealth(
            now_s=now_s,
            initialised=self._mode != MODE_NONE,
            mode=self._mode,
            mocap_age_s=mocap_age,
            imu_age_s=imu_age,
            mocap_fresh=mocap_fresh,
            imu_fresh=imu_fresh,
            position_std_m=pos_std,
            attitude_std_rad=_sqrt(att_var),
            consecutive_rejections=self._gate.run,
            ok=ok,
            problems=tuple(problems),
        )

    # --- IMU ----------------------------------------------------------------------------

    def add_imu(self, sample: ImuSample) -> bool:
        """Propagate with one IMU sample (body FLU), checked where it entered (finite, within
        full scale: :func:`companion.io.px4.imu_from_px4`). False if it was rejected."""
        w = _as_list(sample.omega_flu_rad_s)
        f = _as_list(sample.f_flu_m_s2)
        if len(w) != 3 or len(f) != 3:
            raise ValueError("ImuSample: omega_flu_rad_s and f_flu_m_s2 must have 3 components")
        return self._imu(
            float(sample.t_s),
            float(w[0]),
            float(w[1]),
            float(w[2]),
            float(f[0]),
            float(f[1]),
            float(f[2]),
        )

    def add_imu_values(
        self, t: float, gx: float, gy: float, gz: float, fx: float, fy: float, fz: float
    ) -> bool:
        """:meth:`add_imu` on numbers: stamp (s), gyro (rad/s), specific force (m/s^2)."""
        return self._imu(float(t), float(gx), float(gy), float(gz), float(fx), float(fy), float(fz))

    def _imu(
        self, t: float, gx: float, gy: float, gz: float, fx: float, fy: float, fz: float
    ) -> bool:
        pr = self._params
        t_prev = self._t_imu
        if t <= t_prev:
            if t == t_prev:
                self._n_i_dup += 1
            else:
                self._n_i_ooo += 1
            return False
        mode = self._mode
        if mode == MODE_MOCAP_ONLY and t < self._mo.t_s - pr.imu_timeout_s:
            # far older than the mocap-only state: a backlog that arrived after the mocap of
            # the same time (a stalled process catching up). The inertial filter starts at
            # a sample's stamp from that state predicted back to it, which is accurate only
            # over a short span (an IMU lagging the mocap by up to its own timeout, e.g. a
            # slower link); an older sample would put the newest pose at an old stamp.
            self._n_i_old += 1
            return False
        self._n_i_ok += 1
        self._t_imu = t
        if mode == MODE_INERTIAL and t - t_prev > pr.imu_timeout_s:
            # The IMU was silent too long to integrate across: restart from the pose.
            self._n_i_gap += 1
            self._to_mocap_only()
            mode = MODE_MOCAP_ONLY
        if mode == MODE_INERTIAL:
            self._ins.propagate(t, gx, gy, gz, fx, fy, fz)
        elif mode == MODE_MOCAP_ONLY:
            self._to_inertial(t, (gx, gy, gz, fx, fy, fz))
        return True

    # --- mocap ----------------------------------------------------------------------------

    def add_mocap(self, sample: MocapSample) -> bool:
        """Fuse one mocap pose (ENU/FLU, stamped at measurement), checked where it entered
        (finite, ``|q|`` within 1e-3 of 1: :mod:`companion.io.mocap`). True if it was used."""
        p = _as_list(sample.p_enu_m)
        q = _as_list(sample.q_enu_flu)
        if len(p) != 3 or len(q) != 4:
            raise ValueError("MocapSample: p_enu_m needs 3 components and q_enu_flu 4 (w, x, y, z)")
        return self._mocap(
            float(sample.t_s),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(q[0]),
            float(q[1]),
            float(q[2]),
            float(q[3]),
        )

    def add_mocap_values(
        self,
        t: float,
        zx: float,
        zy: float,
        zz: float,
        zqw: float,
        zqx: float,
        zqy: float,
        zqz: float,
    ) -> bool:
        """:meth:`add_mocap` on numbers: stamp (s), p_enu (m), q_enu_flu (w, x, y, z)."""
        return self._mocap(
            float(t),
            float(zx),
            float(zy),
            float(zz),
            float(zqw),
            float(zqx),
            float(zqy),
            float(zqz),
        )

    def _mocap(
        self,
        t: float,
        zx: float,
        zy: float,
        zz: float,
        zqw: float,
        zqx: float,
        zqy: float,
        zqz: float,
    ) -> bool:
        pr = self._params
        nq = 1.0 / _sqrt(zqw * zqw + zqx * zqx + zqy * zqy + zqz * zqz)  # within 1e-3 of 1
        zqw *= nq
        zqx *= nq
        zqy *= nq
        zqz *= nq
        if t <= self._t_mocap_seen:
            if t == self._t_mocap_seen:
                self._n_m_dup += 1
            else:
                self._n_m_ooo += 1
            return False
        self._t_mocap_seen = t

        mode = self._mode
        if mode == MODE_INERTIAL and t - self._t_imu > pr.imu_timeout_s:
            self._n_i_gap += 1
            self._to_mocap_only()  # IMU lost: fall back to mocap only
            mode = MODE_MOCAP_ONLY
        filt: InertialFilter | MocapOnlyFilter
        if mode == MODE_INERTIAL:
            filt = self._ins
        elif mode == MODE_MOCAP_ONLY:
            filt = self._mo
        else:
            # first pose: start the mocap-only filter at rest with a wide velocity prior
            at_rest = EMPTY._replace(t_s=t, px=zx, py=zy, pz=zz, qw=zqw, qx=zqx, qy=zqy, qz=zqz)
            self._mo.start(at_rest, pr.initial_velocity_std_m_s)
            self._mode = MODE_MOCAP_ONLY
            self._n_switch += 1
            self._accept(t)
            return True
        pose = (zx, zy, zz, zqw, zqx, zqy, zqz)
        self._gate.repeat = pose == self._last_pose
        self._last_pose = pose
        verdict = filt.correct(t, zx, zy, zz, zqw, zqx, zqy, zqz, self._gate.verdict)
        if verdict == FUSE:
            self._accept(t)
            return True
        if verdict == REJECT:
            self._n_m_gated += 1
            return False
        if verdict == RESET:  # to this pose: not counted as accepted
            self._n_m_reset += 1
            self._t_mocap_ok = t
            self._last_reset_jump_m = filt.reset_jump_m
            return True
        self._n_m_old += 1  # TOO_OLD: older than the buffer, or than a reset(state)
        return False

    def _accept(self, t: float) -> None:
        self._n_m_ok += 1
        self._t_mocap_ok = t
        self._gate.run = 0

    # --- mode switches ----------------------------------------------------------------

    def _to_inertial(self, t: float, imu: tuple[float, float, float, float, float, float]) -> None:
        """Start the inertial filter at IMU stamp ``t`` with that sample, from the mocap-only
        state predicted to ``t`` (:meth:`MocapOnlyFilter.predicted`)."""
        p, v, q, P, A = self._mo.predicted(t)
        self._ins.start(t, p, v, q, P, A, imu)
        self._mode = MODE_INERTIAL
        self._n_switch += 1
        self._gate.run = 0

    def _to_mocap_only(self) -> None:
        """Start the mocap-only filter from the newest inertial state (IMU lost)."""
        P, A = self._ins.covariances
        self._mo.take_over(self._ins.newest(), P, A)
        self._mode = MODE_MOCAP_ONLY
        self._n_switch += 1
        self._gate.run = 0

    # --- output -------------------------------------------------------------------------

    def estimate(self, t_s: float) -> VehicleState:
        """State at ``t_s`` (receiver clock): ENU position, velocity, kinematic acceleration,
        ``R_enu_flu`` and FLU body rate.

        Predicted from the newest state (at most ``max_extrapolation_s`` ahead); a ``t_s``
        inside the IMU buffer is interpolated there (raw, unfiltered ``a`` and ``omega``).
        Raises :class:`EstimatorNotReady` before initialisation.
        """
        mode = self._mode
        if mode == MODE_INERTIAL:
            s = self._ins.output_state(t_s)
        elif mode == MODE_MOCAP_ONLY:
            s = self._mo.output_state()
        else:
            raise EstimatorNotReady("no mocap pose yet: the estimator is not initialised")
        (t0, px, py, pz, vx, vy, vz, qw, qx, qy, qz, ax, ay, az, wx, wy, wz) = s
        tau = t_s - t0
        xmax = self._params.max_extrapolation_s
        if tau > xmax:
            tau = xmax
        elif tau < -xmax:
            tau = -xmax
        h = 0.5 * tau * tau
        qw, qx, qy, qz = qmul(qw, qx, qy, qz, *qexp(wx * tau, wy * tau, wz * tau))
        n = 1.0 / _sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * n, qx * n, qy * n, qz * n
        if qw < 0.0:  # the convention of companion.frames.matrix_to_quat
            qw, qx, qy, qz = -qw, -qx, -qy, -qz
        return VehicleState(
            t_s=t_s,
            p_enu_m=np.array(
                (px + vx * tau + ax * h, py + vy * tau + ay * h, pz + vz * tau + az * h)
            ),
            v_enu_m_s=np.array((vx + ax * tau, vy + ay * tau, vz + az * tau)),
            R_enu_flu=R_from_q(qw, qx, qy, qz),
            omega_flu_rad_s=np.array((wx, wy, wz)),
            a_enu_m_s2=np.array((ax, ay, az)),
            q_enu_flu=np.array((qw, qx, qy, qz)),
        )
