"""The safety supervisor's checks, pure (no I/O, no clock: every time is an argument).

* :func:`attitude_disagreement` -- mocap attitude against PX4's, split into tilt (always
  meaningful: PX4 levels from gravity) and heading (meaningful while PX4's heading does not
  come from the mocap itself). :func:`prearm_failures` refuses to arm on a frame mix-up
  instead of the controller flipping the vehicle over: a body FLU/FRD mix-up shows as a tilt
  of 180 deg; a world ENU/NED mix-up of a level vehicle as a heading error of
  ``|90 deg - 2 yaw|`` (zero only at a heading of 45 deg, i.e. along the NE diagonal, where
  the height check catches it: NED flips the sign of the height); a y-up mix-up as a tilt
  equal to the heading (zero only at heading 0, where nothing static can tell: the in-flight
  checks, attitude divergence and repeated estimator resets, catch it once it moves).
* :class:`Fence` -- the local geofence box (world ENU). PX4's fence needs a global position,
  which mocap-only flight has not.
* :class:`FrozenMocapDetector` -- the same pose with new stamps while PX4's IMU says the
  vehicle moves (or it is airborne: a flying vehicle is never still to the last bit).
* :class:`OutputGuard` -- every setpoint leaving the service
  (:class:`companion.io.px4.Setpoint`): finite (else not sent and counted), rates clamped
  to ``max_body_rate_rad_s``, thrust to ``[thrust_min, thrust_max]`` in flight, motor
  outputs to [0, 1].
* :class:`SafetySupervisor` -- the in-flight rules with their persistence timers, turned
  into one :class:`Decision` per evaluation, whose :class:`SafetyAction` is ``suspend``
  (hold on the estimate), ``resume``, ``land`` (PX4 Land) or ``abort`` (PX4 Hold, then
  Land): every rule yields a candidate, the most severe wins (the enum's order).

Thresholds: :class:`companion.service.safety_settings.SafetySettings` (``[safety]``).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from companion import frames
from companion.config import GRAVITY_M_S2
from companion.frames import Quat, Vec3
from companion.io.px4 import Setpoint
from companion.service.lifecycle import CONTROLLING, State
from companion.service.overload import OverloadLevel
from companion.service.safety_settings import SafetySettings
from companion.types import ImuSample, MocapSample, VehicleState

# --- attitude agreement ------------------------------------------------------------------


def attitude_disagreement(q_a_enu_flu: Quat, q_b_enu_flu: Quat) -> tuple[float, float]:
    """(tilt error, heading error), rad, between two attitudes (world ENU / body FLU).

    Tilt error: angle between the two body z axes. Heading error: difference of the body x
    axes' headings, wrapped to [0, pi] (taken as pi when either body x axis is vertical).
    """
    # the body x and z axes (first and third columns of R) from each quaternion, on floats:
    # this runs at the supervisor's 50 Hz and for every pre-arm check
    xa, za = _x_and_z_axes(q_a_enu_flu)
    xb, zb = _x_and_z_axes(q_b_enu_flu)
    cz = za[0] * zb[0] + za[1] * zb[1] + za[2] * zb[2]
    tilt = math.acos(max(-1.0, min(1.0, cz)))
    if math.hypot(xa[0], xa[1]) < 1e-3 or math.hypot(xb[0], xb[1]) < 1e-3:
        return tilt, math.pi
    yaw = abs(frames.wrap_angle(math.atan2(xa[1], xa[0]) - math.atan2(xb[1], xb[0])))
    return tilt, yaw


def _x_and_z_axes(q: Quat) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The first and third columns of ``R(q)`` (:func:`companion.frames.quat_to_matrix`)."""
    w, x, y, z = (float(v) for v in q)
    n2 = w * w + x * x + y * y + z * z
    if not (math.isfinite(n2) and n2 > 1e-18):
        raise ValueError(f"quaternion {q!r} has no direction")
    k = 2.0 / n2
    return (
        (1.0 - k * (y * y + z * z), k * (x * y + w * z), k * (x * z - w * y)),
        (k * (x * z + w * y), k * (y * z - w * x), 1.0 - k * (x * x + y * y)),
    )


# --- the fence ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Fence:
    """Axis-aligned box in world ENU (m)."""

    min_enu_m: Vec3
    max_enu_m: Vec3

    def contains(self, p_enu_m: Vec3, margin_m: float = 0.0) -> bool:
        p = np.asarray(p_enu_m, dtype=float)
        return bool(
            np.all(np.isfinite(p))
            and np.all(p >= self.min_enu_m - margin_m)
            and np.all(p <= self.max_enu_m + margin_m)
        )

    def clamp(self, p_enu_m: Vec3) -> Vec3:
        return np.asarray(np.clip(np.asarray(p_enu_m, dtype=float), self.min_enu_m, self.max_enu_m))

    def outside_by_m(self, p_enu_m: Vec3) -> float:
        """Distance (m) from the box, 0 inside."""
        s = 0.0
        for p, lo, hi in zip(
            np.asarray(p_enu_m, dtype=float).tolist(),
            self.min_enu_m.tolist(),
            self.max_enu_m.tolist(),
            strict=True,
        ):
            d = lo - p if p < lo else (p - hi if p > hi else 0.0)
            s += d * d
        return math.sqrt(s)

    def all_inside(self, positions_enu_m: np.ndarray) -> bool:
        p = np.asarray(positions_enu_m, dtype=float)
        return bool(
            np.all(np.isfinite(p)) and np.all(p >= self.min_enu_m) and np.all(p <= self.max_enu_m)
        )


# --- pre-arm ------------------------------------------------------------------------------


def prearm_failures(
    s: SafetySettings,
    fence: Fence,
    *,
    mocap: MocapSample | None,
    mocap_age_s: float,
    mocap_frozen: bool,
    estimator_problems: Sequence[str],
    estimate: VehicleState | None,
    px4_q_enu_flu: Quat | None,
    px4_attitude_age_s: float,
    imu_age_s: float,
) -> list[str]:
    """The service's own pre-arm checks; ``[]`` means it may arm.

    ``estimator_problems`` (:attr:`EstimatorHealth.problems`, empty when healthy) says why
    the estimator is not healthy, so the refusal names the input and its limit."""
    out: list[str] = []
    if mocap is None or mocap_age_s > s.mocap_stale_s:
        out.append(f"mocap not fresh (last accepted sample {mocap_age_s:.2f} s old)")
    if mocap_frozen:
        out.append("mocap frozen (identical poses while the IMU shows motion)")
    if px4_q_enu_flu is None or px4_attitude_age_s > s.px4_telemetry_timeout_s:
        out.append(f"PX4 attitude not flowing ({px4_attitude_age_s:.2f} s old)")
    if imu_age_s > s.px4_telemetry_timeout_s:
        out.append(f"PX4 IMU not flowing ({imu_age_s:.2f} s old)")
    if estimator_problems:
        out.append(f"estimator not healthy ({'; '.join(estimator_problems)})")
    if mocap is not None and px4_q_enu_flu is not None:
        tilt, yaw = attitude_disagreement(mocap.q_enu_flu, px4_q_enu_flu)
        if tilt > s.prearm_tilt_tolerance_rad or yaw > s.prearm_yaw_tolerance_rad:
            out.append(
                f"mocap attitude disagrees with PX4's: tilt {math.degrees(tilt):.1f} deg, "
                f"heading {math.degrees(yaw):.1f} deg (tolerances "
                f"{math.degrees(s.prearm_tilt_tolerance_rad):.0f} / "
                f"{math.degrees(s.prearm_yaw_tolerance_rad):.0f} deg): mocap frame mix-up "
                "(ENU/NED, FLU/FRD)?"
            )
    if estimate is not None and not fence.contains(estimate.p_enu_m):
        out.append(f"position {np.round(estimate.p_enu_m, 2).tolist()} outside the fence")
    lo, hi = s.prearm_height_range_m
    if mocap is not None and not lo <= float(mocap.p_enu_m[2]) <= hi:
        out.append(
            f"mocap height {float(mocap.p_enu_m[2]):.3f} m on the ground is outside "
            f"[{lo:g}, {hi:g}] m: mocap frame mix-up (ENU/NED, y-up) or origin not on the floor?"
        )
    return out


# --- frozen mocap ---------------------------------------------------------------------------


class FrozenMocapDetector:
    """Identical consecutive poses for ``frozen_after_s`` while the vehicle moves.

    "Moves": PX4's IMU saw ``|gyro| > frozen_gyro_rad_s`` or ``||f| - g| > frozen_accel``
    within the window, or the vehicle is airborne. Real mocap has noise, so bit-identical
    poses mean a stuck tracker; a simulated noise-free mocap of a vehicle resting on the
    ground is identical too, which is why the motion condition is needed.
    """

    def __init__(self, s: SafetySettings) -> None:
        self.s = s
        self._identical_since: float | None = None
        self._last_motion_t = -math.inf
        self.frozen = False
        self.detections = 0
        self.frozen_since_s: float | None = None

    def on_imu(self, imu: ImuSample) -> None:
        # on floats: this runs for every IMU sample (np.linalg.norm costs 3 us a call)
        g = math.hypot(*imu.f_flu_m_s2.tolist())
        if (
            math.hypot(*imu.omega_flu_rad_s.tolist()) > self.s.frozen_gyro_rad_s
            or abs(g - GRAVITY_M_S2) > self.s.frozen_accel_m_s2
        ):
            self._last_motion_t = imu.t_s

    def on_sample(self, sample: MocapSample, previous: MocapSample | None, airborne: bool) -> bool:
        """Update with a new sample (``previous``: the sample received before it, used or
        not); returns False when the sample is a frozen repeat (do not feed it to the
        estimator)."""
        t = sample.t_s
        if not _same_pose(sample, previous):
            self._identical_since = t
            self.frozen = False
            self.frozen_since_s = None
            return True
        since = self._identical_since if self._identical_since is not None else t
        moving = airborne or (t - self._last_motion_t) <= self.s.mocap_frozen_after_s
        if t - since >= self.s.mocap_frozen_after_s and moving:
            if not self.frozen:
                self.frozen = True
                self.detections += 1
                self.frozen_since_s = t
            return False
        return not self.frozen


def _same_pose(a: MocapSample, b: MocapSample | None) -> bool:
    """Bit-identical position and attitude (a stuck tracker repeats its last pose exactly)."""
    return (
        b is not None
        and a.p_enu_m.tobytes() == b.p_enu_m.tobytes()
        and a.q_enu_flu.tobytes() == b.q_enu_flu.tobytes()
    )


# --- outputs ---------------------------------------------------------------------------------


class OutputGuard:
    """Checks and clamps every setpoint before it is sent (see the module docstring)."""

    def __init__(self, s: SafetySettings) -> None:
        self.s = s
        self.nonfinite_streak = 0
        self.nonfinite_total = 0
        self.clamped_total = 0
        #: the last in-flight demand reached the thrust limit or put a motor at full output
        self.saturated = False

    def guard(self, sp: Setpoint, *, in_flight: bool) -> Setpoint | None:
        """The clamped setpoint, or ``None`` (not to be sent) when anything is non-finite."""
        if not sp.is_finite():
            self.nonfinite_streak += 1
            self.nonfinite_total += 1
            return None
        self.nonfinite_streak = 0
        w, thrust, tq = sp.omega_frd_rad_s, sp.thrust_norm, sp.torque_norm_frd
        s = self.s
        # the checks on Python floats (numpy's clip and compare cost ~10 us each on three
        # values, 120 times a second); arrays only when something is clamped
        wl, tl = w.tolist(), tq.tolist()
        t_abs = max(abs(x) for x in tl)
        self.saturated = in_flight and (thrust >= s.thrust_max or t_abs >= 1.0)
        lim = s.max_body_rate_rad_s
        lo = s.thrust_min if in_flight else 0.0
        t_c = min(s.thrust_max, max(lo, float(thrust)))
        w_inside = max(wl) <= lim and min(wl) >= -lim
        motors = sp.motors_norm
        m_inside = True
        if motors.size:  # per-motor outputs (the motors path): each 0..1
            ml = motors.tolist()
            m_inside = min(ml) >= 0.0 and max(ml) <= 1.0
            self.saturated = self.saturated or (in_flight and max(ml) >= 1.0)
        if t_c == thrust and w_inside and t_abs <= 1.0 and m_inside:
            return sp
        self.clamped_total += 1
        return sp.replace_values(
            np.clip(w, -lim, lim),
            t_c,
            np.clip(tq, -1.0, 1.0),
            motors if m_inside else np.clip(motors, 0.0, 1.0),
        )


# --- the in-flight supervisor ----------------------------------------------------------------


class Persist:
    """How long a condition has been true (s), reset when it is false."""

    def __init__(self) -> None:
        self.since: float | None = None

    def update(self, cond: bool, now_s: float) -> float:
        if not cond:
            self.since = None
            return 0.0
        if self.since is None:
            self.since = now_s
        return now_s - self.since


class _Duty:
    """How long a condition has held *mostly* (s): the time since it became true, kept
    while it holds at least ``duty`` of the last ``window_s`` (a saturated controller dips
    below its limit now and then); 0 once it falls below."""

    def __init__(self, duty: float = 0.8) -> None:
        self.duty = duty
        self.since: float | None = None
        self._hist: deque[tuple[float, bool]] = deque()
        self._n_true = 0  # of the entries in _hist (kept as they come and go)

    def update(self, cond: bool, now_s: float, window_s: float) -> float:
        hist = self._hist
        hist.append((now_s, cond))
        self._n_true += cond
        oldest = now_s - max(window_s, 1e-3)
        while hist and hist[0][0] < oldest:
            self._n_true -= hist.popleft()[1]
        frac = self._n_true / len(hist)
        if self.since is None:
            if not cond:
                return 0.0
            self.since = now_s
        elif frac < self.duty:
            self.since = None
            hist.clear()
            self._n_true = 0
            return 0.0
        return now_s - self.since


@dataclass(frozen=True, slots=True)
class SupervisorInputs:
    now_s: float
    state: State
    mocap_age_s: float  # age of the newest accepted sample (estimator)
    mocap_frozen: bool
    estimate: VehicleState | None
    mocap_q_enu_flu: Quat | None  # newest mocap attitude
    px4_q_enu_flu: Quat | None
    px4_attitude_age_s: float
    imu_age_s: float
    nonfinite_streak: int
    thrust_saturated: bool = False  # the last demand saturated (OutputGuard.saturated)
    #: how long PX4's IMU or attitude has delivered only samples rejected at the ingest
    #: (companion.io.px4link.protocol.Px4State.px4_data_bad), and what
    px4_data_bad_s: float = 0.0
    px4_data_bad_why: str = ""
    #: the control loop's overload level (companion.service.overload) and why it was declared
    overload: OverloadLevel = OverloadLevel.NORMAL
    overload_why: str = ""


class SafetyAction(enum.StrEnum):
    """What the supervisor asks of the flight, **declared least severe first**: when several
    rules fire in one evaluation the most severe action wins (:func:`most_severe`), as in
    PX4's failsafe framework, whose ``FailsafeBase::Action`` enum (None, Warn, fallbacks,
    Hold, RTL, Land, Descend, Disarm, Terminate) is ordered the same way ("actions further
    down take precedence", ``src/modules/commander/failsafe/framework.h``).

    ``ABORT`` (PX4 Hold at once, then Land) outranks ``LAND``: its rules say the service's
    own outputs or its frame cannot be trusted (non-finite commands, attitude divergence,
    tilt, body rate, fence, a control loop that cannot keep its deadlines), so PX4 must
    stop flying them now; ``LAND`` rules say the
    vehicle can no longer be kept where it is (mocap lost, thrust saturated, PX4's data
    bad). ``SUSPEND`` (hold on the estimate) outranks ``RESUME``; the rules never propose
    both at once (resuming needs fresh mocap and PX4 data good for a while, holding needs
    the opposite)."""

    NONE = ""
    RESUME = "resume"
    SUSPEND = "suspend"
    LAND = "land"
    ABORT = "abort"

    @property
    def severity(self) -> int:
        """The rank in the declaration order (``NONE`` = 0)."""
        return _SEVERITY[self]


_SEVERITY = {a: i for i, a in enumerate(SafetyAction)}


@dataclass(frozen=True, slots=True)
class Candidate:
    """One rule's verdict: the action it asks for and why."""

    action: SafetyAction
    reason: str


def most_severe(candidates: Iterable[Candidate]) -> Candidate:
    """The most severe candidate; among equally severe ones the first (the rules' order,
    :data:`SafetySupervisor.RULES`, decides which reason is given)."""
    return max(candidates, key=lambda c: c.action.severity, default=_NOTHING)


_NOTHING = Candidate(SafetyAction.NONE, "")


@dataclass(frozen=True, slots=True)
class Decision:
    """``level``: ok | degraded | holding | failsafe; ``action``: what to do
    (:class:`SafetyAction`, ``NONE`` is falsy); ``flags``: the active conditions."""

    level: str
    action: SafetyAction = SafetyAction.NONE
    reason: str = ""
    flags: tuple[str, ...] = field(default_factory=tuple)


@dataclass(frozen=True, slots=True)
class _Measures:
    """One evaluation's persistence times (s) and the active flags, read by the rules."""

    flags: tuple[str, ...]
    fresh_for_s: float  # mocap fresh and not frozen this long
    tilt_s: float
    rate_s: float
    fence_s: float
    divergence_s: float
    saturated_s: float
    px4_good_for_s: float  # PX4's data not rejected this long


_Rule = Callable[["SafetySupervisor", SupervisorInputs, _Measures], Candidate | None]


class SafetySupervisor:
    """The in-flight rules (evaluated by the service at the supervisor rate).

    * mocap age > ``mocap_stale_s``: flag ``mocap_stale`` (task goes on, on the estimate);
      > ``mocap_hold_after_s``: ``suspend``; > ``mocap_land_after_s``: ``land``;
      in SUSPENDED, fresh (< stale) for ``mocap_resume_after_s``: ``resume``;
    * frozen mocap: as stale (its samples are not fed to the estimator, so its age grows)
      plus flag ``mocap_frozen``;
    * tilt > ``max_tilt``, measured body rate > ``abort_body_rate``, estimate outside the
      fence by more than ``fence_margin_m``, each for ``limit_persist_s``: ``abort``;
    * mocap vs PX4 attitude beyond ``divergence_tilt/yaw`` for ``divergence_s``: ``abort``;
    * ``max_nonfinite_outputs`` non-finite commands in a row: ``abort``;
    * the thrust demand saturated (at ``thrust_max`` or a motor at full output) for
      ``saturation_land_after_s``: ``land`` (the vehicle cannot carry itself; attitude keeps
      priority in the mixer, so it descends level);
    * PX4 telemetry older than ``px4_telemetry_timeout_s``: flag only (a short link loss is
      flown through; PX4's own offboard-loss failsafe covers a long one);
    * bad data from PX4 (fault row 26: its IMU or attitude keeps arriving but every sample
      is rejected at the ingest, e.g. a frozen IMU): flag ``px4_data_rejected``; for
      ``px4_data_hold_after_s``: ``suspend`` (hold on the estimate, which runs on mocap
      alone without the IMU), or ``land`` at once when mocap is stale too (nothing left to
      hold on); still bad after ``px4_data_land_after_s``: ``land`` (the autopilot is
      suspect); in SUSPENDED, ``resume`` needs PX4's data good for
      ``px4_data_resume_after_s`` as well as fresh mocap;
    * the control loop overloaded (:mod:`companion.service.overload`): flag ``overloaded``
      while it sheds load; at ``HANDOVER`` (still late after shedding): ``abort``, PX4 Hold
      then Land. PX4 would land by itself once the setpoints stopped for COM_OF_LOSS_T
      (COM_OBL_RC_ACT = 4 as ``companion px4 apply`` sets it, its offboard-loss failsafe in
      ``src/modules/commander/failsafe/failsafe.cpp``); the service hands over before its
      setpoints degrade that far. A ``suspend`` would keep the starved service flying on
      an estimate older every tick: ``abort`` outranks the ``suspend`` / ``land`` of the
      mocap rules, whose samples the starved loop no longer reads in time.

    Each rule (:data:`RULES`) yields a candidate action; the most severe wins
    (:class:`SafetyAction` gives the order), the first listed among equals. In SUSPENDED a
    ``suspend`` is already in effect: the decision is to stay held (no action).
    """

    def __init__(self, s: SafetySettings, fence: Fence) -> None:
        self.s = s
        self.fence = fence
        self._fresh = Persist()
        self._tilt = Persist()
        self._rate = Persist()
        self._fence = Persist()
        self._diverge = Persist()
        self._saturated = _Duty()
        self._px4_bad_seen_s = -math.inf  # the last evaluation with PX4 data bad

    def evaluate(self, x: SupervisorInputs) -> Decision:
        m = self._measure(x)
        fl = m.flags
        if x.state not in CONTROLLING:
            return Decision("degraded" if fl else "ok", flags=fl)
        win = most_severe(c for rule in self.RULES if (c := rule(self, x, m)) is not None)
        action, suspended = win.action, x.state is State.SUSPENDED
        if action is SafetyAction.SUSPEND and suspended:
            action = SafetyAction.NONE  # held already: stay so
        if action in (SafetyAction.LAND, SafetyAction.ABORT):
            return Decision("failsafe", action, win.reason, fl)
        if action is SafetyAction.SUSPEND:
            return Decision("holding", action, win.reason, fl)
        if action is SafetyAction.RESUME:
            return Decision("degraded", action, win.reason, fl)
        if suspended:
            return Decision("holding", flags=fl)
        return Decision("degraded" if fl else "ok", flags=fl)

    def _measure(self, x: SupervisorInputs) -> _Measures:
        """Update the persistence timers and collect the flags (in every state)."""
        s = self.s
        flags: list[str] = []
        now = x.now_s
        controlling = x.state in CONTROLLING
        if x.mocap_age_s > s.mocap_stale_s:
            flags.append("mocap_stale")
        if x.mocap_frozen:
            flags.append("mocap_frozen")
        if (
            x.px4_attitude_age_s > s.px4_telemetry_timeout_s
            or x.imu_age_s > s.px4_telemetry_timeout_s
        ):
            flags.append("px4_telemetry_stale")
        fresh_for = self._fresh.update(x.mocap_age_s <= s.mocap_stale_s and not x.mocap_frozen, now)

        est = x.estimate
        tilt_t = rate_t = fence_t = 0.0
        if est is not None and est.is_finite():
            tilt_t = self._tilt.update(frames.tilt_angle(est.R_enu_flu) > s.max_tilt_rad, now)
            rate_t = self._rate.update(
                max(map(abs, est.omega_flu_rad_s.tolist())) > s.abort_body_rate_rad_s, now
            )
            fence_t = self._fence.update(
                self.fence.outside_by_m(est.p_enu_m) > s.fence_margin_m, now
            )
        div_t = 0.0
        if (
            x.mocap_q_enu_flu is not None
            and x.px4_q_enu_flu is not None
            and x.px4_attitude_age_s <= s.px4_telemetry_timeout_s
            and x.mocap_age_s <= s.mocap_stale_s
            # a frozen tracker's attitude says nothing about its frame: the frozen rule
            # (hold, then land) handles it. Else a goto frozen mid-acceleration, whose
            # frozen poses the estimator was reset to, is aborted as a frame error
            and not x.mocap_frozen
        ):
            tilt_e, yaw_e = attitude_disagreement(x.mocap_q_enu_flu, x.px4_q_enu_flu)
            div_t = self._diverge.update(
                tilt_e > s.divergence_tilt_rad or yaw_e > s.divergence_yaw_rad, now
            )
            if div_t > 0.0:
                flags.append("attitude_divergence")
        else:
            self._diverge.update(False, now)
        if tilt_t > 0.0:
            flags.append("tilt_limit")
        if rate_t > 0.0:
            flags.append("body_rate_limit")
        if fence_t > 0.0:
            flags.append("outside_fence")
        if x.nonfinite_streak > 0:
            flags.append("nonfinite_output")
        sat_t = self._saturated.update(
            x.thrust_saturated and controlling, now, s.saturation_land_after_s
        )
        if x.thrust_saturated and controlling:
            flags.append("thrust_saturated")
        if x.px4_data_bad_s > 0.0:
            self._px4_bad_seen_s = now
            flags.append("px4_data_rejected")
        if x.overload is not OverloadLevel.NORMAL:
            flags.append("overloaded")
        return _Measures(
            tuple(flags),
            fresh_for,
            tilt_t,
            rate_t,
            fence_t,
            div_t,
            sat_t,
            now - self._px4_bad_seen_s,
        )

    # --- the rules (each a candidate action, or None) ------------------------------------

    def _nonfinite(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        if x.nonfinite_streak >= self.s.max_nonfinite_outputs:
            return Candidate(SafetyAction.ABORT, f"{x.nonfinite_streak} non-finite commands")
        return None

    def _divergence(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        if m.divergence_s >= self.s.divergence_s and "attitude_divergence" in m.flags:
            return Candidate(SafetyAction.ABORT, "mocap attitude diverges from PX4's")
        return None

    def _limits(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        """Tilt, body rate and the fence, each beyond its limit for ``limit_persist_s``."""
        for held_s, why in (
            (m.tilt_s, "tilt limit exceeded"),
            (m.rate_s, "body rate limit exceeded"),
            (m.fence_s, "outside the fence"),
        ):
            if held_s > self.s.limit_persist_s:
                return Candidate(SafetyAction.ABORT, why)
        return None

    def _overload(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        if x.overload is OverloadLevel.HANDOVER:
            why = f": {x.overload_why}" if x.overload_why else ""
            return Candidate(SafetyAction.ABORT, f"control loop overloaded{why}")
        return None

    def _mocap_lost(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        if x.mocap_age_s > self.s.mocap_land_after_s:
            return Candidate(SafetyAction.LAND, f"mocap lost for {x.mocap_age_s:.2f} s")
        return None

    def _thrust_saturated(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        after = self.s.saturation_land_after_s
        if after > 0.0 and m.saturated_s >= after:
            return Candidate(SafetyAction.LAND, f"thrust saturated for {m.saturated_s:.1f} s")
        return None

    def _px4_data_bad(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        s, bad = self.s, x.px4_data_bad_s
        if bad < s.px4_data_hold_after_s:
            return None
        why = x.px4_data_bad_why or f"PX4 data rejected for {bad:.2f} s"
        if bad >= s.px4_data_land_after_s:
            return Candidate(SafetyAction.LAND, why)
        if x.mocap_age_s > s.mocap_stale_s:
            return Candidate(SafetyAction.LAND, f"{why}, and mocap stale")
        return Candidate(SafetyAction.SUSPEND, why)

    def _inputs_good_again(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        s = self.s
        if (
            x.state is State.SUSPENDED
            and m.fresh_for_s >= s.mocap_resume_after_s
            and m.px4_good_for_s >= s.px4_data_resume_after_s
        ):
            return Candidate(SafetyAction.RESUME, "mocap and PX4 data good again")
        return None

    def _mocap_stale(self, x: SupervisorInputs, m: _Measures) -> Candidate | None:
        if x.mocap_age_s > self.s.mocap_hold_after_s:
            why = "mocap frozen" if x.mocap_frozen else f"mocap stale for {x.mocap_age_s:.2f} s"
            return Candidate(SafetyAction.SUSPEND, why)
        return None

    #: every in-flight rule; the order names the reason among equally severe candidates
    RULES: tuple[_Rule, ...] = (
        _nonfinite,
        _divergence,
        _limits,
        _overload,
        _mocap_lost,
        _thrust_saturated,
        _px4_data_bad,
        _inputs_good_again,
        _mocap_stale,
    )
