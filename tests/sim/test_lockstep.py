"""Short flights of the real estimator, planner and controllers in the lockstep loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.config import GRAVITY_M_S2, load_gains
from sim.lockstep import ControllerStall, FlightSetup, fly
from sim.scenario import load_scenario

pytestmark = pytest.mark.sim


@pytest.mark.parametrize(
    ("controller", "path", "bound_cm"),
    [("paper", "rates", 2.0), ("paper", "actuators", 3.0), ("px4", "position", 6.0)],
)
def test_short_hover_has_bounded_error(controller: str, path: str, bound_cm: float) -> None:
    sc = load_scenario("hover").with_duration(10.0)
    tr = fly(sc, FlightSetup(controller, path))
    m = tr.metrics()
    assert m["rmse_cm"] < bound_cm, m
    # it flew from (0.5, 0.5, 1.3) to the reference, not stayed at the start
    assert np.linalg.norm(tr.p_enu_m[-1] - np.array([0.0, 0.0, 1.0])) < 0.05


def test_short_figure_eight_is_tracked_and_the_paper_controller_beats_lee() -> None:
    sc = load_scenario("eight-1.2").with_duration(12.0)
    paper = fly(sc, FlightSetup("paper", "rates")).metrics()
    lee = fly(sc, FlightSetup("geometric", "rates")).metrics()
    assert paper["rmse_cm"] < 6.0, paper
    assert paper["rmse_cm"] < lee["rmse_cm"], (paper, lee)


def test_heavier_vehicle_sags_without_the_observer_and_not_with_it() -> None:
    """The paper controller's observer removes the 1.588 vs 1.5 kg error and the weaker
    rotors; Lee sags."""
    sc = load_scenario("hover").with_duration(12.0)
    z_err = {}
    for controller in ("paper", "geometric"):
        tr = fly(sc, FlightSetup(controller, "rates"))
        late = tr.t_s > 8.0
        z_err[controller] = float(np.mean(tr.p_enu_m[late, 2] - tr.p_ref_enu_m[late, 2]))
    # steady sag of Lee's linear loop, kx from the gain file: its told-model thrust, times
    # the true rotors' and the battery's share k, carries the true mass when
    # k m_nom (g - kx e) = m g, i.e. e = g (1 - m / (k m_nom)) / kx
    kx_z = float(load_gains().geometric.kx[2])
    c = sc.conditions
    k = c.thrust_coefficient_scale * c.battery.thrust_scale(10.0)
    sag = GRAVITY_M_S2 * (1.0 - c.mass_kg / (k * 1.5)) / kx_z
    assert z_err["geometric"] == pytest.approx(sag, rel=0.35), (z_err, sag)
    assert abs(z_err["paper"]) < 0.2 * abs(sag), z_err


def test_same_seed_same_flight_and_a_new_seed_differs() -> None:
    sc = load_scenario("hover").with_duration(3.0)
    a = fly(sc, FlightSetup("paper", "rates"))
    b = fly(sc, FlightSetup("paper", "rates"))
    assert np.array_equal(a.p_enu_m, b.p_enu_m)
    other = dataclasses.replace(sc, conditions=dataclasses.replace(sc.conditions, seed=7))
    c = fly(other, FlightSetup("paper", "rates"))
    assert not np.array_equal(a.p_enu_m, c.p_enu_m)


def test_ideal_and_jsbsim_physics_fly_the_same_hover_closely() -> None:
    sc = load_scenario("hover").with_duration(8.0)
    j = fly(sc, FlightSetup("paper", "rates", physics="jsbsim"))
    i = fly(sc, FlightSetup("paper", "rates", physics="ideal"))
    assert np.max(np.linalg.norm(j.p_enu_m - i.p_enu_m, axis=1)) < 0.05


def test_a_whole_companion_stall_at_a_rate_setpoint_is_recovered() -> None:
    """Fault row 15's whole-process stall, in lockstep: for 0.35 s PX4 flies the last rate
    setpoint (0.3 rad/s of roll, what the hover's wobble can leave: the full stack's hover
    rates have a std of about 0.06 rad/s), so the vehicle resumes 6 deg tilted and drifting,
    with the stall's samples arriving at once. The attitude loop's gain (about kv + k_rot on
    the rates path) must leave room for PX4's loop at the authority a hover leaves it: with
    k_rot = 8 the same stall tilted the vehicle past 60 deg (the service's tilt abort),
    with k_rot = 4 it peaks at 13 deg and is back within 6 cm."""
    sc = load_scenario("hover").with_duration(9.0)
    stall = ControllerStall(6.0, 0.35, (0.3, 0.0, 0.0))
    tr = fly(sc, FlightSetup("paper", "rates"), stall=stall)
    after = tr.t_s >= stall.t_s
    tilt = tr.extra["tilt_deg"]
    resumed = int(np.searchsorted(tr.t_s, stall.t_s + stall.duration_s))
    assert tilt[resumed] > 4.0, tilt[resumed]  # the stall did tilt it
    assert tilt[after].max() < 20.0, tilt[after].max()
    err = np.linalg.norm(tr.p_enu_m - tr.p_ref_enu_m, axis=1)
    assert err[after].max() < 0.1, err[after].max()
    assert err[-1] < 0.01, err[-1]  # back on the reference 2.6 s later
