"""MPC planner (docs/paper.md eqs. (37)-(39), docs/paper.md §5): bounds, tracking, fallbacks."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import PlannerParams, load_planner
from companion.planning.mpc import MpcPlanner
from companion.planning.plan import (
    Plan,
    discrete_model,
    recovery_stays_inside,
    recovery_trajectory,
    stop_plan,
)
from companion.planning.references import FigureEight, SampledPath
from companion.section import ConfigError

pytestmark = pytest.mark.unit

DT = 0.02
TOL = 1e-6  # PIQP solves to 1e-9 on the scaled problem; knots are re-propagated exactly


@pytest.fixture(scope="module")
def shipped() -> PlannerParams:
    return load_planner()


@pytest.fixture(scope="module")
def loose(shipped: PlannerParams) -> PlannerParams:
    return dataclasses.replace(
        shipped,
        v_max_m_s=np.full(3, 20.0),
        a_max_m_s2=np.full(3, 50.0),
        j_max_m_s3=np.full(3, 500.0),
    )


@pytest.fixture(scope="module")
def tight(shipped: PlannerParams) -> PlannerParams:
    """Bounds the 1.5 m/s figure-eight (peaks 6.8 m/s^2, 30 m/s^3) cannot respect."""
    return dataclasses.replace(
        shipped,
        v_max_m_s=np.array([1.2, 1.2, 0.5]),
        a_max_m_s2=np.array([4.0, 4.0, 2.0]),
        j_max_m_s3=np.array([15.0, 15.0, 8.0]),
    )


def _assert_plan_within_bounds(plan: Plan, params: PlannerParams) -> None:
    """Every knot, and the plan between knots (exactly), respects every bound."""
    assert np.all(np.abs(plan.j_enu_m_s3) <= params.j_max_m_s3 * (1 + TOL))
    assert np.all(np.abs(plan.a_enu_m_s2[1:]) <= params.a_max_m_s2 + TOL)
    assert np.all(np.abs(plan.v_enu_m_s[1:]) <= params.v_max_m_s + TOL)
    # Between knots acceleration is linear (so bounded by the knots) and velocity is
    # v + a tau + j tau^2 / 2, extreme at tau* = -a / j: it may bulge by j_max dt^2 / 8.
    v, a, j = plan.v_enu_m_s[1:-1], plan.a_enu_m_s2[1:-1], plan.j_enu_m_s3[1:]
    h = np.diff(plan.t_knots_s)[1:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.clip(np.where(j != 0.0, -a / j, 0.0), 0.0, h)
    v_mid = v + a * tau + 0.5 * j * tau**2
    bulge = params.j_max_m_s3 * DT**2 / 8.0
    assert np.all(np.abs(v_mid) <= params.v_max_m_s + bulge + TOL)
    for t in (plan.t_knots_s[1] + 0.37 * DT, 0.5 * (plan.t_start_s + plan.t_end_s)):
        s = plan.sample(float(t))  # and Plan.sample agrees with the bounds
        assert np.all(np.abs(s.v_enu_m_s) <= params.v_max_m_s + bulge + TOL)
        assert np.all(np.abs(s.a_enu_m_s2) <= params.a_max_m_s2 + TOL)


def _fly(
    planner: MpcPlanner, t0: float, seconds: float, dt: float = DT
) -> list[tuple[float, Plan]]:
    out = []
    for i in range(round(seconds / dt)):
        t = t0 + i * dt
        out.append((t, planner.step(t)))
    return out


def test_plan_is_the_exact_piecewise_cubic_of_eq_37(shipped: PlannerParams) -> None:
    planner = MpcPlanner(shipped)
    planner.reset(0.0, [0.0, 0.0, 1.0], [0.3, -0.2, 0.1], [1.0, 0.5, -0.5])
    planner.set_waypoint([1.0, 1.0, 1.5])
    plan = planner.step(0.0)
    A, B = discrete_model(DT)
    # knots follow z[k+1] = A z[k] + B u[k] (docs/paper.md eq. (37)), z[1] = A z0 + B u0 included
    for k in range(shipped.horizon_steps):
        for axis in range(3):
            z = np.array([plan.p_enu_m[k, axis], plan.v_enu_m_s[k, axis], plan.a_enu_m_s2[k, axis]])
            z1 = A @ z + B * plan.j_enu_m_s3[k, axis]
            got = [
                plan.p_enu_m[k + 1, axis],
                plan.v_enu_m_s[k + 1, axis],
                plan.a_enu_m_s2[k + 1, axis],
            ]
            np.testing.assert_allclose(got, z1, atol=1e-12)
    # sampling at a knot returns the knot; mid-segment it is the cubic
    s1 = plan.sample(DT)
    np.testing.assert_allclose(s1.p_enu_m, plan.p_enu_m[1], atol=1e-14)
    tau = 0.3 * DT
    s = plan.sample(tau)
    p0, v0, a0, j0 = plan.p_enu_m[0], plan.v_enu_m_s[0], plan.a_enu_m_s2[0], plan.j_enu_m_s3[0]
    np.testing.assert_allclose(
        s.p_enu_m, p0 + v0 * tau + a0 * tau**2 / 2 + j0 * tau**3 / 6, atol=1e-14
    )
    np.testing.assert_allclose(s.j_enu_m_s3, j0)
    # the plan starts at the reset state
    np.testing.assert_allclose(plan.sample(0.0).v_enu_m_s, [0.3, -0.2, 0.1])


def test_unconstrained_check_gives_the_piqp_optimum(loose: PlannerParams) -> None:
    # With no bound active the unconstrained optimum is the QP's: both paths must agree.
    ref = FigureEight(1.2)
    plans = []
    for check in (True, False):
        planner = MpcPlanner(dataclasses.replace(loose, unconstrained_check=check))
        planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
        planner.set_path(ref)
        plans.append(_fly(planner, 0.0, 0.6))
        assert (planner.qp_solve_count == 0) == check
    for (_, a), (_, b) in zip(plans[0], plans[1], strict=True):
        np.testing.assert_allclose(a.p_enu_m, b.p_enu_m, atol=1e-6)
        np.testing.assert_allclose(a.j_enu_m_s3, b.j_enu_m_s3, atol=1e-2)


def test_path_mode_tracks_the_figure_eight_within_millimetres(loose: PlannerParams) -> None:
    ref = FigureEight(1.2)
    planner = MpcPlanner(loose)
    planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))  # hovering at the start
    planner.set_path(ref)
    errors: list[np.ndarray] = []
    transient: list[np.ndarray] = []
    for t, plan in _fly(planner, 0.0, 12.0):
        for tt in (t, t + DT / 2):  # the 100 Hz controller's samples
            e = plan.sample(tt).p_enu_m - ref.position(tt)
            (errors if t >= 2.0 else transient).append(e)  # after the start transient
    err = np.linalg.norm(np.asarray(errors), axis=1)
    assert np.sqrt(np.mean(err**2)) < 1e-3
    assert np.max(err) < 2e-3
    assert planner.fallback_count == 0
    # the start (from hover, the path at 1.2 m/s) is a real transient the planner closes
    assert np.max(np.linalg.norm(np.asarray(transient), axis=1)) > 0.02


def test_every_bound_holds_on_aggressive_references(tight: PlannerParams) -> None:
    planner = MpcPlanner(tight)
    ref = FigureEight(1.5)
    planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
    planner.set_path(ref)
    flown = _fly(planner, 0.0, 6.0)
    # a far waypoint (velocity bound), then a zig-zag sampled path (acceleration/jerk)
    planner.set_waypoint([10.0, -8.0, 4.0], 0.5)
    flown += _fly(planner, 6.0, 3.0)
    t_zz = 9.0 + np.arange(0.0, 3.0, 0.25)
    zigzag = np.stack([np.sin(7 * t_zz), (-1.0) ** np.arange(t_zz.size), 1 + 0.5 * t_zz % 1], 1)
    planner.set_path(SampledPath(t_zz, zigzag))
    flown += _fly(planner, 9.0, 3.0)
    for _, plan in flown:
        _assert_plan_within_bounds(plan, tight)
    assert planner.fallback_count == 0
    assert planner.qp_solve_count > 500  # the bounds were active: PIQP did the work
    # bounds active for real: the plan reaches them
    v_peak = max(np.max(np.abs(p.v_enu_m_s) / tight.v_max_m_s) for _, p in flown)
    j_peak = max(np.max(np.abs(p.j_enu_m_s3) / tight.j_max_m_s3) for _, p in flown)
    assert v_peak > 0.999 and j_peak > 0.999


def test_waypoint_is_reached_and_held(shipped: PlannerParams) -> None:
    # The paper's hover task: from (0.5, 0.5, 1.3) to (0, 0, 1).
    planner = MpcPlanner(shipped)
    planner.reset(0.0, [0.5, 0.5, 1.3], np.zeros(3), np.zeros(3))
    planner.set_waypoint([0.0, 0.0, 1.0], yaw_enu_rad=0.2)
    for t, plan in _fly(planner, 0.0, 10.0):
        _assert_plan_within_bounds(plan, shipped)
        if t >= 4.0:
            s = plan.sample(t + 0.01)
            assert np.linalg.norm(s.p_enu_m - [0.0, 0.0, 1.0]) < 1e-4
            assert np.linalg.norm(s.v_enu_m_s) < 1e-3
            assert s.yaw_enu_rad == 0.2
    assert planner.mode == "waypoint"


def test_injected_failure_flies_the_shifted_previous_plan(shipped: PlannerParams) -> None:
    ref = FigureEight(1.2)
    planner = MpcPlanner(shipped)
    planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
    planner.set_path(ref)
    flown = _fly(planner, 0.0, 3.0)
    before = flown[-1][1]
    planner.fail_next_solves(3)
    t_fail = [3.0 + k * DT for k in range(3)]
    fallbacks = [planner.step(t) for t in t_fail]
    assert planner.fallback_count == 3
    assert planner.consecutive_fallbacks == 3
    assert planner.last_status.startswith("fallback")
    for t, plan in zip(t_fail, fallbacks, strict=True):
        assert plan.source == "shifted"
        assert plan.t_start_s == pytest.approx(t)
        assert plan.t_end_s >= t + shipped.horizon_steps * DT - 1e-9
        # the very same trajectory as the last feasible plan, wherever that one is defined
        for tt in np.linspace(t, before.t_end_s, 37):
            a, b = plan.sample(float(tt)), before.sample(float(tt))
            np.testing.assert_allclose(a.p_enu_m, b.p_enu_m, atol=1e-12)
            np.testing.assert_allclose(a.v_enu_m_s, b.v_enu_m_s, atol=1e-12)
            np.testing.assert_allclose(a.a_enu_m_s2, b.a_enu_m_s2, atol=1e-12)
    # recovery: the next solve starts where the fallback plan is, with no jump
    t_next = 3.0 + 3 * DT
    after = planner.step(t_next)
    assert after.source in ("qp", "unconstrained")
    assert planner.consecutive_fallbacks == 0 and planner.fallback_count == 3
    a, b = after.sample(t_next), fallbacks[-1].sample(t_next)
    np.testing.assert_allclose(a.p_enu_m, b.p_enu_m, atol=1e-12)
    np.testing.assert_allclose(a.v_enu_m_s, b.v_enu_m_s, atol=1e-12)
    np.testing.assert_allclose(a.a_enu_m_s2, b.a_enu_m_s2, atol=1e-12)


@pytest.mark.parametrize(
    ("kind", "status"),
    [("nan", "non-finite plan"), ("infeasible", "INFEASIBLE"), ("fail", "injected failure")],
)
def test_each_failure_kind_goes_through_its_real_path_to_the_fallback(
    shipped: PlannerParams, kind: str, status: str
) -> None:
    ref = FigureEight(1.2)
    planner = MpcPlanner(shipped)
    planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
    planner.set_path(ref)
    before = _fly(planner, 0.0, 1.0)[-1][1]
    planner.fail_next_solves(2, kind)
    for k in range(2):
        t = 1.0 + k * DT
        plan = planner.step(t)
        assert status in planner.last_status, planner.last_status
        assert plan.source == "shifted"
        np.testing.assert_allclose(plan.sample(t).p_enu_m, before.sample(t).p_enu_m, atol=1e-12)
    assert planner.fallback_count == 2
    planner.step(1.0 + 2 * DT)
    assert planner.consecutive_fallbacks == 0
    with pytest.raises(ValueError, match="planner fault"):
        planner.fail_next_solves(1, "explode")


def test_failures_longer_than_the_horizon_end_in_a_stop(shipped: PlannerParams) -> None:
    ref = FigureEight(1.2)
    planner = MpcPlanner(shipped)
    planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
    planner.set_path(ref)
    last_good = _fly(planner, 0.0, 3.0)[-1][1]
    planner.fail_next_solves(100)  # 2 s of failures, twice the horizon
    flown = _fly(planner, 3.0, 2.0)
    assert planner.fallback_count == 100
    previous = last_good
    for t, plan in flown:
        _assert_plan_within_bounds(plan, shipped)
        np.testing.assert_allclose(
            plan.sample(t).p_enu_m, previous.sample(t).p_enu_m, atol=1e-12
        )  # continuous
        previous = plan
    end = flown[-1][1].sample(5.0)
    assert np.linalg.norm(end.v_enu_m_s) < 1e-9 and np.linalg.norm(end.a_enu_m_s2) < 1e-9


def test_a_real_piqp_failure_falls_back(shipped: PlannerParams) -> None:
    # max_iter = 1: every PIQP solve ends with PIQP_MAX_ITER_REACHED (not an injection).
    params = dataclasses.replace(shipped, solver_max_iter=1, unconstrained_check=False)
    planner = MpcPlanner(params)
    planner.reset(0.0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], np.zeros(3))  # moving, no plan yet
    planner.set_waypoint([2.0, 0.0, 1.0])
    plan = planner.step(0.0)
    assert planner.fallback_count == 1
    assert "PIQP" in planner.last_status
    # no previous plan: a jerk-limited stop from the current state
    assert plan.source == "stop"
    np.testing.assert_allclose(plan.sample(0.0).v_enu_m_s, [1.0, 0.0, 0.0])
    _assert_plan_within_bounds(plan, params)
    assert np.linalg.norm(plan.sample(plan.t_end_s).v_enu_m_s) < 1e-9
    plan2 = planner.step(DT)
    assert plan2.source == "shifted" and planner.fallback_count == 2


def test_injected_failure_without_a_plan_hovers_at_rest(shipped: PlannerParams) -> None:
    planner = MpcPlanner(shipped)
    planner.reset(5.0, [1.0, 2.0, 1.5], np.zeros(3), np.zeros(3))
    planner.fail_next_solves(1)
    plan = planner.step(5.0)
    assert plan.source == "stop"
    for t in (5.0, 5.5, 6.0, 9.0):
        s = plan.sample(t)
        np.testing.assert_array_equal(s.p_enu_m, [1.0, 2.0, 1.5])
        np.testing.assert_array_equal(s.v_enu_m_s, 0.0)


def test_start_outside_the_bounds_still_plans_and_returns_inside(shipped: PlannerParams) -> None:
    # docs/facts.md: the hard-constrained QP is infeasible from here.
    v0 = np.array([4.0, -3.6, 2.6])  # bounds 3, 3, 2
    a0 = np.array([10.0, -9.0, -7.0])  # bounds 8, 8, 5
    planner = MpcPlanner(shipped)
    planner.reset(0.0, [0.0, 0.0, 1.0], v0, a0)
    planner.set_waypoint([3.0, -3.0, 2.0])
    flown = _fly(planner, 0.0, 4.0)
    first = flown[0][1]
    assert first.source == "qp"  # a real plan, not a fallback
    assert planner.fallback_count == 0
    inside_since = None
    for t, plan in flown:
        assert np.all(np.abs(plan.j_enu_m_s3) <= shipped.j_max_m_s3 * (1 + TOL))  # always hard
        s = plan.sample(t)
        inside = bool(
            np.all(np.abs(s.v_enu_m_s) <= shipped.v_max_m_s + TOL)
            and np.all(np.abs(s.a_enu_m_s2) <= shipped.a_max_m_s2 + TOL)
        )
        if inside and inside_since is None:
            inside_since = t
        if inside_since is not None:
            assert inside, f"left the bounds again at t = {t}"
            _assert_plan_within_bounds(plan, shipped)
    assert inside_since is not None and inside_since < 1.5
    # the first plan already returns inside within its horizon, and by the fastest route
    # the jerk bound allows for the acceleration (widened bounds shrink at j_max)
    end = first.sample(first.t_end_s)
    assert np.all(np.abs(end.v_enu_m_s) <= shipped.v_max_m_s + TOL)
    assert np.all(np.abs(end.a_enu_m_s2) <= shipped.a_max_m_s2 + TOL)
    assert abs(first.a_enu_m_s2[1, 0]) <= abs(a0[0]) - shipped.j_max_m_s3[0] * DT + TOL


def test_sampled_reference_is_continuous_across_steps(tight: PlannerParams) -> None:
    # Irregular step times, mode switches and active bounds: the new plan always starts on
    # the old one, and a 100 Hz sampling of the plans has no jump beyond what j_max allows.
    rng = np.random.default_rng(3)
    planner = MpcPlanner(tight)
    ref = FigureEight(1.5)
    planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
    planner.set_path(ref)
    t, plan, samples = 0.0, planner.step(0.0), []
    for i in range(300):
        if i == 120:
            planner.set_waypoint([0.0, 0.0, 1.0])
        if i == 200:
            planner.set_path(ref)
        t_next = t + DT + rng.uniform(-0.004, 0.004)
        for tt in np.arange(t, t_next, 0.01):
            samples.append((tt, plan.sample(float(tt))))
        new = planner.step(t_next)
        a, b = new.sample(t_next), plan.sample(t_next)
        np.testing.assert_allclose(a.p_enu_m, b.p_enu_m, atol=1e-12)
        np.testing.assert_allclose(a.v_enu_m_s, b.v_enu_m_s, atol=1e-12)
        np.testing.assert_allclose(a.a_enu_m_s2, b.a_enu_m_s2, atol=1e-12)
        t, plan = t_next, new
    for (t0, s0), (t1, s1) in itertools.pairwise(samples):
        h = t1 - t0
        assert np.all(np.abs(s1.a_enu_m_s2 - s0.a_enu_m_s2) <= tight.j_max_m_s3 * h * (1 + TOL))
        assert np.all(np.abs(s1.v_enu_m_s - s0.v_enu_m_s) <= (tight.a_max_m_s2 + TOL) * h + 1e-9)


def test_recovery_respects_jerk_and_returns_into_the_box() -> None:
    rng = np.random.default_rng(0)
    for _ in range(600):
        v_max, a_max, j_max = rng.uniform(0.3, 4.0), rng.uniform(3.0, 10.0), rng.uniform(10, 50)
        v0, a0 = rng.uniform(-1.5, 1.5) * v_max, rng.uniform(-1.5, 1.5) * a_max
        v, a, u = recovery_trajectory((0.0, v0, a0), DT, 400, v_max, a_max, j_max)
        assert np.all(np.abs(u) <= j_max)
        assert abs(v[-1]) <= v_max + 1e-9 and abs(a[-1]) <= a_max + 1e-9
        # |a| decreases at full jerk while above a_max (the fastest possible)
        if abs(a0) > a_max + j_max * DT:
            assert abs(a[0]) == pytest.approx(abs(a0) - j_max * DT)
        inside = bool(np.all(np.abs(v) <= v_max) and np.all(np.abs(a) <= a_max))
        # the cheap test used to skip the simulation is sufficient
        if recovery_stays_inside(v0, a0, v_max, a_max, j_max, DT):
            assert inside
        # from a continuous-time viable start no knot crosses a bound
        if abs(a0) <= a_max and abs(v0) <= v_max and abs(v0 + a0 * abs(a0) / (2 * j_max)) <= v_max:
            assert inside


def test_stop_plan_comes_to_rest_within_bounds(shipped: PlannerParams) -> None:
    plan = stop_plan(1.0, [0.0, 0.0, 1.0], [2.5, -1.0, 0.5], [3.0, 0.0, -2.0], shipped, 0.1)
    _assert_plan_within_bounds(plan, shipped)
    end = plan.sample(plan.t_end_s)
    np.testing.assert_allclose(end.v_enu_m_s, 0.0, atol=1e-9)
    np.testing.assert_allclose(end.a_enu_m_s2, 0.0, atol=1e-9)
    assert plan.yaw_enu_rad == 0.1


def test_non_finite_and_bad_inputs_are_rejected(shipped: PlannerParams) -> None:
    planner = MpcPlanner(shipped)
    with pytest.raises(RuntimeError):
        planner.step(0.0)  # no reset yet
    with pytest.raises(ValueError):
        planner.reset(0.0, [0.0, math.nan, 1.0], np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        planner.reset(math.inf, np.zeros(3), np.zeros(3), np.zeros(3))
    planner.reset(1.0, [0.0, 0.0, 1.0], np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        planner.set_waypoint([0.0, 0.0, math.inf])
    with pytest.raises(ValueError):
        planner.set_waypoint([0.0, 0.0, 1.0], yaw_enu_rad=math.nan)
    with pytest.raises(ValueError):
        planner.step(math.nan)
    with pytest.raises(ValueError):
        planner.step(0.5)  # before the reset time

    class BadPath:
        def position(self, t_s: float) -> np.ndarray:
            return np.array([0.0, math.nan, 1.0])

    planner.set_path(BadPath())
    with pytest.raises(ValueError):
        planner.step(1.0)
    with pytest.raises(TypeError):
        planner.set_path(object())  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        MpcPlanner(dataclasses.replace(shipped, j_max_m_s3=np.array([40.0, 0.0, 25.0])))
    plan = stop_plan(0.0, np.zeros(3), np.zeros(3), np.zeros(3), shipped)
    with pytest.raises(ValueError):
        plan.sample(math.nan)
    with pytest.raises(ValueError):
        plan.p_enu_m[0, 0] = 1.0  # plans are read-only


def test_path_objects_with_only_position_work(shipped: PlannerParams) -> None:
    ref = FigureEight(1.2)

    class OnlyPosition:
        def position(self, t_s: float) -> np.ndarray:
            return ref.position(t_s)

    plans = []
    for path in (ref, OnlyPosition()):
        planner = MpcPlanner(shipped)
        planner.reset(0.0, ref.position(0.0), np.zeros(3), np.zeros(3))
        planner.set_path(path)
        plans.append(_fly(planner, 0.0, 0.2)[-1][1])
    np.testing.assert_allclose(plans[0].p_enu_m, plans[1].p_enu_m, atol=1e-12)


def test_planner_config_loads_and_rejects_a_zero_position_weight(tmp_path: Path) -> None:
    p = load_planner()
    assert p.solver_eps_abs > 0 and p.solver_max_iter >= 5 and p.unconstrained_check
    text = (Path(__file__).resolve().parents[2] / "config" / "planner.toml").read_text()
    bad = tmp_path / "planner.toml"
    bad.write_text(text.replace("path_stage_weights = [1.0e4,", "path_stage_weights = [0.0,"))
    with pytest.raises(ConfigError, match=r"planner\.path_stage_weights\[0\] = 0\.0"):
        load_planner(bad)
    bad.write_text(text.replace("solver_max_iter = 100", "solver_max_iter = 2"))
    with pytest.raises(ConfigError, match=r"solver_max_iter = 2 is out of range"):
        load_planner(bad)
