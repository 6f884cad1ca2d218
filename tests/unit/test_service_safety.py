"""Safety checks of the service (companion.service.safety): known answers and invariants."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion import frames
from companion.frames import MocapFrame, enu_flu_pose_to_mocap, mocap_pose_to_enu_flu
from companion.io.px4 import Setpoint, SetpointKind
from companion.service.config import load_service_config
from companion.service.lifecycle import State
from companion.service.safety import (
    Candidate,
    Fence,
    FrozenMocapDetector,
    OutputGuard,
    SafetyAction,
    SafetySupervisor,
    SupervisorInputs,
    attitude_disagreement,
    most_severe,
    prearm_failures,
)
from companion.types import ImuSample, MocapSample, VehicleState

pytestmark = pytest.mark.unit

CFG = load_service_config()
S = CFG.safety
FENCE = Fence(S.fence_min_enu_m, S.fence_max_enu_m)


def q_of(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return frames.matrix_to_quat(frames.R_from_euler_zyx(roll, pitch, yaw))


def state_at(p: tuple[float, float, float], q: np.ndarray | None = None) -> VehicleState:
    R = frames.quat_to_matrix(q if q is not None else q_of(0, 0, 0))
    return VehicleState(0.0, np.array(p, float), np.zeros(3), R, np.zeros(3))


# --- attitude agreement and frame mix-ups --------------------------------------------------------


def test_disagreement_is_zero_for_the_same_attitude_and_sign_free() -> None:
    q = q_of(0.2, -0.1, 2.0)
    tilt, yaw = attitude_disagreement(q, -q)
    assert tilt == pytest.approx(0.0, abs=1e-7) and yaw == pytest.approx(0.0, abs=1e-7)


def test_disagreement_known_answers() -> None:
    tilt, yaw = attitude_disagreement(q_of(0, 0, 0), q_of(0, 0, math.radians(30)))
    assert tilt == pytest.approx(0.0, abs=1e-9) and yaw == pytest.approx(math.radians(30))
    tilt, yaw = attitude_disagreement(q_of(0, 0, 0), q_of(math.radians(12), 0, 0))
    assert tilt == pytest.approx(math.radians(12)) and yaw == pytest.approx(0.0, abs=1e-9)


def _seen_as_enu(wrong: MocapFrame, p_true: np.ndarray, q_true: np.ndarray) -> MocapSample:
    """What the service decodes (frame "enu") when the mocap publishes in ``wrong``."""
    p_w, q_w = enu_flu_pose_to_mocap(wrong, p_true, q_true)
    p_seen, q_seen = mocap_pose_to_enu_flu(MocapFrame.ENU, p_w, q_w)
    return MocapSample(0.0, p_seen, q_seen)


def _prearm(mocap: MocapSample, q_px4: np.ndarray) -> list[str]:
    return prearm_failures(
        S,
        FENCE,
        mocap=mocap,
        mocap_age_s=0.01,
        mocap_frozen=False,
        estimator_problems=(),
        estimate=state_at((0.0, 0.0, 0.0)),
        px4_q_enu_flu=q_px4,
        px4_attitude_age_s=0.01,
        imu_age_s=0.01,
    )


@pytest.mark.parametrize("yaw_deg", [0.0, 20.0, 90.0, -120.0, 170.0])
def test_a_ned_mix_up_of_a_level_vehicle_shows_as_a_heading_error_of_90_minus_2_yaw(
    yaw_deg: float,
) -> None:
    q_true = q_of(0.0, 0.0, math.radians(yaw_deg))
    seen = _seen_as_enu(MocapFrame.NED, np.array([0.1, 0.2, 0.15]), q_true)
    tilt, yaw = attitude_disagreement(seen.q_enu_flu, q_true)
    assert tilt == pytest.approx(0.0, abs=1e-7)
    assert yaw == pytest.approx(abs(frames.wrap_angle(math.pi / 2 - 2 * math.radians(yaw_deg))))
    fails = " | ".join(_prearm(seen, q_true))
    assert "frame mix-up" in fails
    assert "mocap height -0.150 m" in fails  # and the height check sees the flipped sign


def test_a_ned_mix_up_at_heading_45_deg_is_caught_by_the_height_alone() -> None:
    q_true = q_of(0.0, 0.0, math.radians(45.0))
    seen = _seen_as_enu(MocapFrame.NED, np.array([0.0, 0.0, 0.15]), q_true)
    fails = _prearm(seen, q_true)
    assert len(fails) == 1 and "mocap height" in fails[0]


@pytest.mark.parametrize("yaw_deg", [15.0, 37.0, -90.0])
def test_a_yup_mix_up_tilts_by_the_heading(yaw_deg: float) -> None:
    q_true = q_of(0.0, 0.0, math.radians(yaw_deg))
    seen = _seen_as_enu(MocapFrame.YUP, np.array([0.0, 0.0, 0.15]), q_true)
    tilt, _ = attitude_disagreement(seen.q_enu_flu, q_true)
    assert tilt == pytest.approx(math.radians(abs(yaw_deg)), abs=1e-6)
    assert any("frame mix-up" in f for f in _prearm(seen, q_true))


def test_a_body_flu_frd_mix_up_is_upside_down() -> None:
    q_true = q_of(0.0, 0.0, 0.3)
    q_frd = frames.matrix_to_quat(frames.quat_to_matrix(q_true) @ frames.T_FRD_FLU)
    tilt, _ = attitude_disagreement(q_frd, q_true)
    assert tilt == pytest.approx(math.pi)
    assert any("frame mix-up" in f for f in _prearm(MocapSample(0.0, np.zeros(3), q_frd), q_true))


def test_prearm_passes_when_everything_agrees_and_lists_each_failure() -> None:
    q = q_of(0.01, 0.0, 1.0)
    good = dict(
        mocap=MocapSample(0.0, np.zeros(3), q),
        mocap_age_s=0.01,
        mocap_frozen=False,
        estimator_problems=(),
        estimate=state_at((0.0, 0.0, 0.1), q),
        px4_q_enu_flu=q,
        px4_attitude_age_s=0.02,
        imu_age_s=0.01,
    )
    assert prearm_failures(S, FENCE, **good) == []  # type: ignore[arg-type]
    bad = dict(
        good,
        mocap_age_s=1.0,
        imu_age_s=5.0,
        estimator_problems=("IMU 0.130 s old (limit 0.1 s)",),
        estimate=state_at((10.0, 0.0, 0.0), q),
    )
    fails = prearm_failures(S, FENCE, **bad)  # type: ignore[arg-type]
    text = " | ".join(fails)
    assert "mocap not fresh" in text and "IMU not flowing" in text
    assert "estimator not healthy (IMU 0.130 s old (limit 0.1 s))" in text
    assert "estimator not healthy" in text and "outside the fence" in text


# --- fence ---------------------------------------------------------------------------------------


def test_fence_contains_clamps_and_measures() -> None:
    f = Fence(np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0]))
    assert f.contains(np.array([0.5, -0.5, 1.0]))
    assert not f.contains(np.array([1.5, 0.0, 1.0]))
    assert f.contains(np.array([1.2, 0.0, 1.0]), margin_m=0.3)
    assert not f.contains(np.array([math.nan, 0.0, 1.0]))
    np.testing.assert_allclose(f.clamp(np.array([3.0, -4.0, 1.0])), [1.0, -1.0, 1.0])
    assert f.outside_by_m(np.array([4.0, 0.0, 6.0])) == pytest.approx(5.0)  # 3-4-5
    assert f.outside_by_m(np.array([0.0, 0.0, 1.0])) == 0.0


# --- frozen mocap --------------------------------------------------------------------------------


def _imu(t: float, moving: bool) -> ImuSample:
    return ImuSample(t, np.array([0.2, 0, 0]) if moving else np.zeros(3), np.array([0, 0, 9.80665]))


class _Feed:
    """Feeds a detector as the service's inputs do: each sample with the one before it."""

    def __init__(self) -> None:
        self.det = FrozenMocapDetector(S)
        self.prev: MocapSample | None = None

    def __call__(self, t: float, p: list[float], airborne: bool) -> bool:
        s = MocapSample(t, np.array(p), q_of(0, 0, 0))
        used = self.det.on_sample(s, self.prev, airborne=airborne)
        self.prev = s
        return used


def test_frozen_is_detected_after_the_window_when_airborne() -> None:
    feed = _Feed()
    t = 0.0
    assert feed(t, [0.0, 0.0, 1.0], airborne=True)
    t_detect = None
    while t < 1.0:
        t += 1 / 120
        used = feed(t, [0.0, 0.0, 1.0], airborne=True)
        if not used and t_detect is None:
            t_detect = t
    assert (
        t_detect is not None and S.mocap_frozen_after_s <= t_detect <= S.mocap_frozen_after_s + 0.01
    )
    assert feed.det.frozen and feed.det.detections == 1
    # a new pose ends it
    assert feed(t + 0.01, [0.0, 0.001, 1.0], airborne=True)
    assert not feed.det.frozen


def test_identical_poses_of_a_vehicle_at_rest_are_not_frozen() -> None:
    feed = _Feed()
    for k in range(240):  # 2 s of noise-free mocap on the ground, IMU still
        t = k / 120
        feed.det.on_imu(_imu(t, moving=False))
        assert feed(t, [0.0, 0.0, 0.0], airborne=False)
    assert not feed.det.frozen
    # ... but if the IMU says the vehicle moves, they are
    for k in range(240, 300):
        t = k / 120
        feed.det.on_imu(_imu(t, moving=True))
        feed(t, [0.0, 0.0, 0.0], airborne=False)
    assert feed.det.frozen


# --- outputs -------------------------------------------------------------------------------------


def _sp(omega_frd: list[float], thrust: float, torque: list[float]) -> Setpoint:
    return Setpoint(
        SetpointKind.RATES, thrust, np.array(omega_frd), np.array([1.0, 0, 0, 0]), np.array(torque)
    )


def test_output_guard_clamps_and_blocks_non_finite() -> None:
    g = OutputGuard(S)
    sp = g.guard(_sp([20.0, -20.0, 0.5], 1.5, [0.2, 1.3, -1.1]), in_flight=True)
    assert sp is not None and sp.kind is SetpointKind.RATES
    np.testing.assert_allclose(
        sp.omega_frd_rad_s, [S.max_body_rate_rad_s, -S.max_body_rate_rad_s, 0.5]
    )
    assert sp.thrust_norm == S.thrust_max
    np.testing.assert_allclose(sp.torque_norm_frd, [0.2, 1.0, -1.0])
    assert g.clamped_total == 1 and g.saturated
    zero = [0.0, 0.0, 0.0]
    low = g.guard(_sp([0, 0, 0], 0.0, zero), in_flight=True)
    assert low is not None and low.thrust_norm == S.thrust_min
    idle = g.guard(_sp([0, 0, 0], 0.0, zero), in_flight=False)
    assert idle is not None and idle.thrust_norm == 0.0
    inside = _sp([0.1, 0, 0], 0.5, zero)
    assert g.guard(inside, in_flight=True) is inside  # nothing to clamp: the same setpoint
    for _ in range(3):
        assert g.guard(_sp([math.nan, 0, 0], 0.5, zero), in_flight=True) is None
    assert g.guard(_sp([0, 0, 0], math.inf, zero), in_flight=True) is None
    assert g.nonfinite_streak == 4 and g.nonfinite_total == 4
    assert g.guard(_sp([0, 0, 0], 0.5, zero), in_flight=True) is not None
    assert g.nonfinite_streak == 0


# --- the in-flight supervisor --------------------------------------------------------------------


def _inputs(t: float, **kw: object) -> SupervisorInputs:
    q = q_of(0, 0, 0)
    base = SupervisorInputs(
        now_s=t,
        state=State.FLYING,
        mocap_age_s=0.01,
        mocap_frozen=False,
        estimate=state_at((0.0, 0.0, 1.0), q),
        mocap_q_enu_flu=q,
        px4_q_enu_flu=q,
        px4_attitude_age_s=0.01,
        imu_age_s=0.005,
        nonfinite_streak=0,
    )
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]


def test_mocap_loss_timeline_flag_then_suspend_then_land() -> None:
    sup = SafetySupervisor(S, FENCE)
    assert sup.evaluate(_inputs(0.0)).level == "ok"
    d = sup.evaluate(_inputs(0.2, mocap_age_s=0.2))
    assert d.action == "" and "mocap_stale" in d.flags  # a 0.3 s gap is flown through
    d = sup.evaluate(_inputs(0.3, mocap_age_s=0.3))
    assert d.action == ""
    d = sup.evaluate(_inputs(0.6, mocap_age_s=S.mocap_hold_after_s + 0.01))
    assert d.action == "suspend"
    d = sup.evaluate(_inputs(1.0, state=State.SUSPENDED, mocap_age_s=1.0))
    assert d.action == "" and d.level == "holding"
    d = sup.evaluate(_inputs(2.5, state=State.SUSPENDED, mocap_age_s=S.mocap_land_after_s + 0.01))
    assert d.action == "land" and d.level == "failsafe"


def test_mocap_back_resumes_only_after_it_stayed_fresh() -> None:
    sup = SafetySupervisor(S, FENCE)
    assert sup.evaluate(_inputs(1.0, state=State.SUSPENDED, mocap_age_s=0.01)).action == ""
    d = sup.evaluate(_inputs(1.01 + S.mocap_resume_after_s, state=State.SUSPENDED))
    assert d.action == "resume"


def test_limits_abort_only_when_they_persist() -> None:
    sup = SafetySupervisor(S, FENCE)
    tilted = state_at((0.0, 0.0, 1.0), q_of(math.radians(70), 0, 0))
    assert sup.evaluate(_inputs(0.0, estimate=tilted)).action == ""
    assert "tilt_limit" in sup.evaluate(_inputs(0.1, estimate=tilted)).flags
    d = sup.evaluate(_inputs(S.limit_persist_s + 0.05, estimate=tilted))
    assert d.action == "abort" and "tilt" in d.reason
    sup = SafetySupervisor(S, FENCE)
    far = state_at((S.fence_max_enu_m[0] + S.fence_margin_m + 0.1, 0.0, 1.0))
    sup.evaluate(_inputs(0.0, estimate=far))
    assert sup.evaluate(_inputs(S.limit_persist_s + 0.05, estimate=far)).action == "abort"


def test_attitude_divergence_in_flight_aborts() -> None:
    sup = SafetySupervisor(S, FENCE)
    wrong = q_of(0, 0, math.radians(90))
    assert sup.evaluate(_inputs(0.0, mocap_q_enu_flu=wrong)).action == ""
    d = sup.evaluate(_inputs(S.divergence_s + 0.01, mocap_q_enu_flu=wrong))
    assert d.action == "abort" and "diverges" in d.reason


def test_a_frozen_trackers_attitude_is_not_a_frame_error() -> None:
    # frozen while accelerating: the stuck pose is tilted against PX4's, and still fresh
    # for the estimator (it was reset to it): the frozen rule holds, nothing aborts
    sup = SafetySupervisor(S, FENCE)
    stuck = q_of(0.0, math.radians(40.0), 0.0)
    t = 0.0
    while t < S.divergence_s + 0.3:
        d = sup.evaluate(_inputs(t, mocap_q_enu_flu=stuck, mocap_frozen=True))
        assert d.action != "abort" and "attitude_divergence" not in d.flags, d
        t += 0.02
    sup.evaluate(_inputs(t, mocap_q_enu_flu=stuck))
    d = sup.evaluate(_inputs(t + 0.02, mocap_q_enu_flu=stuck))
    assert "attitude_divergence" in d.flags  # the same pose, live: divergence again


def test_non_finite_outputs_abort_and_nothing_acts_on_the_ground() -> None:
    sup = SafetySupervisor(S, FENCE)
    d = sup.evaluate(_inputs(0.0, nonfinite_streak=S.max_nonfinite_outputs))
    assert d.action == "abort"
    ground = SafetySupervisor(S, FENCE)
    d = ground.evaluate(_inputs(0.0, state=State.READY, mocap_age_s=10.0))
    assert d.action == "" and "mocap_stale" in d.flags


def test_sustained_thrust_saturation_lands_and_a_short_one_is_flown_through() -> None:
    sup = SafetySupervisor(S, FENCE)
    hold = S.saturation_land_after_s
    d = sup.evaluate(_inputs(0.0, thrust_saturated=True))
    assert d.action == "" and "thrust_saturated" in d.flags
    d = sup.evaluate(_inputs(hold * 0.9, thrust_saturated=True))
    assert d.action == ""
    assert sup.evaluate(_inputs(hold * 0.95)).flags == ()  # the burst ended: timer resets
    sup.evaluate(_inputs(1.0, thrust_saturated=True))
    d = sup.evaluate(_inputs(1.0 + hold, thrust_saturated=True))
    assert d.action == "land" and "saturated" in d.reason
    # on the ground (not controlling) saturation is only a flag
    idle = SafetySupervisor(S, FENCE)
    idle.evaluate(_inputs(0.0, state=State.READY, thrust_saturated=True))
    d = idle.evaluate(_inputs(10.0, state=State.READY, thrust_saturated=True))
    assert d.action == ""


def test_output_guard_reports_saturation_only_in_flight() -> None:
    g = OutputGuard(S)
    g.guard(_sp([0, 0, 0], S.thrust_max + 0.01, [0.6] * 4), in_flight=True)
    assert g.saturated
    g.guard(_sp([0, 0, 0], 0.5, [0.5, 0.5, 1.0, 0.4]), in_flight=True)
    assert g.saturated  # one motor at full output
    g.guard(_sp([0, 0, 0], 0.5, [0.5] * 4), in_flight=True)
    assert not g.saturated
    g.guard(_sp([0, 0, 0], 1.0, [1.0] * 4), in_flight=False)
    assert not g.saturated


def test_saturation_with_brief_dips_still_counts_as_sustained() -> None:
    sup = SafetySupervisor(S, FENCE)
    hold = S.saturation_land_after_s
    d = None
    for k in range(int(hold * 50) + 2):  # 50 Hz, every tenth demand just below the limit
        d = sup.evaluate(_inputs(k / 50, thrust_saturated=k % 10 != 5))
    assert d is not None and d.action == "land", d


# --- precedence of the supervisor's actions ------------------------------------------------------


def test_actions_are_declared_least_severe_first() -> None:
    """As PX4's failsafe framework's Action enum: the later member takes precedence."""
    A = SafetyAction
    assert list(A) == [A.NONE, A.RESUME, A.SUSPEND, A.LAND, A.ABORT]
    assert not A.NONE and A.NONE == ""  # "no action" is falsy, as the director reads it


def test_the_most_severe_candidate_wins_and_the_first_among_equals() -> None:
    A = SafetyAction
    land, abort = Candidate(A.LAND, "mocap lost"), Candidate(A.ABORT, "tilt")
    assert most_severe([land, abort]) is abort
    assert most_severe([abort, land]) is abort  # not the order of the rules
    first, second = Candidate(A.LAND, "first"), Candidate(A.LAND, "second")
    assert most_severe([Candidate(A.SUSPEND, "x"), first, second]) is first
    assert most_severe([]).action is A.NONE


def test_an_abort_outranks_a_land_that_fires_with_it() -> None:
    sup = SafetySupervisor(S, FENCE)
    d = sup.evaluate(_inputs(0.0, mocap_age_s=S.mocap_land_after_s + 0.1, nonfinite_streak=99))
    assert d.action is SafetyAction.ABORT and d.level == "failsafe"
    assert "non-finite" in d.reason and "mocap_stale" in d.flags


def test_a_land_outranks_a_suspend_that_fires_with_it() -> None:
    """PX4's data bad long enough to hold (suspend) while mocap is lost (land): land, and
    the reason is the first land rule's (mocap lost)."""
    sup = SafetySupervisor(S, FENCE)
    bad = S.px4_data_hold_after_s + 0.01
    d = sup.evaluate(_inputs(0.0, mocap_age_s=S.mocap_land_after_s + 0.1, px4_data_bad_s=bad))
    assert d.action is SafetyAction.LAND and d.reason.startswith("mocap lost")


def test_suspended_stays_held_while_px4_data_is_bad_then_resumes() -> None:
    """Suspended on bad PX4 data with mocap fresh: while PX4's data stays bad there is no
    resume, and the suspend in effect is not asked again (no action, level holding)."""
    sup = SafetySupervisor(S, FENCE)
    bad = S.px4_data_hold_after_s + 0.01
    t = 0.0
    while t < S.mocap_resume_after_s + S.px4_data_resume_after_s + 0.5:
        d = sup.evaluate(_inputs(t, state=State.SUSPENDED, px4_data_bad_s=bad))
        assert d.action is SafetyAction.NONE and d.level == "holding", (t, d)
        t += 0.02
    t0 = t  # PX4's data good again: resume once it stayed so
    while t < t0 + S.px4_data_resume_after_s + 0.05:
        d = sup.evaluate(_inputs(t, state=State.SUSPENDED))
        t += 0.02
    assert d.action is SafetyAction.RESUME and d.level == "degraded"


def test_every_rule_is_listed_once() -> None:
    """A rule method left out of RULES would never be evaluated."""
    rules = SafetySupervisor.RULES
    assert len(set(rules)) == len(rules)
    methods = {
        f
        for f in vars(SafetySupervisor).values()
        if callable(f) and f.__annotations__.get("return") == "Candidate | None"
    }
    assert methods == set(rules)
