"""Disturbances (sim/disturbances.py) and their physical effect on the JSBSim model."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from companion.config import GRAVITY_M_S2, load_vehicle
from companion.section import Section
from companion.types import RotorCommand, VehicleState
from sim.disturbances import (
    DisturbanceConfig,
    Disturbances,
    GaussMarkov,
    Gust,
    MotorEfficiencyChange,
    PayloadChange,
    Push,
)
from sim.fdm import JsbsimModel
from sim.vehicle import TrueVehicle

pytestmark = pytest.mark.sim

DT = 0.0025


@pytest.fixture(scope="module")
def draggy() -> TrueVehicle:
    """The paper's vehicle, CG centred (open loop stays level), with drag so wind acts."""
    return TrueVehicle.paper(load_vehicle("quadro_xl")).with_changes(
        cg_offset_flu_m=np.zeros(3),
        rotor_drag_N_s_m=0.08,
        body_drag_N_s_m=np.array([0.1, 0.1, 0.2]),
    )


def w_hover(v: TrueVehicle) -> float:
    return math.sqrt(v.mass_kg * GRAVITY_M_S2 / (4 * v.nominal.c_T_N_s2))


def airborne() -> VehicleState:
    return VehicleState(0.0, np.array([0.0, 0.0, 5.0]), np.zeros(3), np.eye(3), np.zeros(3))


def hovering(v: TrueVehicle) -> JsbsimModel:
    m = JsbsimModel(v, airborne())
    m.reset(airborne(), np.full(4, w_hover(v)))
    return m


def fly(m: JsbsimModel, d: Disturbances, seconds: float, t0: float = 0.0) -> list[VehicleState]:
    cmd = RotorCommand(np.full(4, w_hover(m.vehicle)))
    out = []
    for k in range(round(seconds / DT)):
        d.update(t0 + k * DT, m)
        out.append(m.step(cmd, DT))
    return out


@pytest.mark.unit
def test_gauss_markov_statistics() -> None:
    """Stationary std sigma and autocorrelation exp(-lag / tau), independent of the step."""
    cfg = DisturbanceConfig(force_noise=GaussMarkov(np.array([0.5, 0.2, 0.1]), 0.5))

    class Sink:
        def __init__(self) -> None:
            self.f: list[np.ndarray] = []

        def set_wind_enu_m_s(self, w: np.ndarray) -> None:
            pass

        def set_external_force_enu_N(self, f: np.ndarray) -> None:
            self.f.append(f)

        def set_payload(self, mass_kg: float, position_flu_m: np.ndarray, *, slot: int = 0) -> None:
            pass

        def set_motor_efficiency(self, motor_number: int, efficiency: float) -> None:
            pass

    for dt in (0.02, 0.1):
        sink = Sink()
        d = Disturbances(cfg, seed=5)
        for k in range(round(2000.0 / dt)):
            d.update(k * dt, sink)
        f = np.array(sink.f)
        assert f.std(axis=0) == pytest.approx([0.5, 0.2, 0.1], rel=0.08)
        lag = round(0.5 / dt)
        rho = np.corrcoef(f[:-lag, 0], f[lag:, 0])[0, 1]
        assert rho == pytest.approx(math.exp(-1.0), abs=0.05)


def test_steady_wind_pushes_through_drag(draggy: TrueVehicle) -> None:
    wind = np.array([2.0, -1.0, 0.0])
    m = hovering(draggy)
    d = Disturbances(DisturbanceConfig(steady_wind_enu_m_s=wind), seed=0)
    s = fly(m, d, 0.05)[-1]
    # level, at rest: drag = D (wind - v), D_xy = body + 4 rotor drag
    D_xy = 0.1 + 4 * 0.08
    assert s.a_enu_m_s2[:2] == pytest.approx(D_xy * wind[:2] / draggy.mass_kg, rel=0.02)
    # with no drag the same wind does nothing
    still = hovering(draggy.with_changes(rotor_drag_N_s_m=0.0, body_drag_N_s_m=np.zeros(3)))
    s = fly(still, Disturbances(DisturbanceConfig(steady_wind_enu_m_s=wind)), 0.05)[-1]
    assert np.linalg.norm(s.a_enu_m_s2[:2]) < 1e-9


def test_turbulence_acts_at_hover_and_is_seeded(draggy: TrueVehicle) -> None:
    cfg = DisturbanceConfig(turbulence=GaussMarkov(np.array([0.5, 0.5, 0.2]), 1.0))
    runs = []
    for seed in (3, 3, 4):
        m = hovering(draggy)
        runs.append(np.array([s.p_enu_m for s in fly(m, Disturbances(cfg, seed=seed), 2.0)]))
    a, b, c = runs
    assert np.array_equal(a, b)  # same seed, same flight, bit for bit
    assert np.max(np.abs(a - c)) > 1e-3  # another seed, another flight
    assert np.max(np.linalg.norm(a[:, :2], axis=1)) > 5e-3  # the hovering vehicle is moved


def test_push_schedule_and_force_noise_are_applied(draggy: TrueVehicle) -> None:
    push = np.array([0.0, 0.8, 0.0])
    cfg = DisturbanceConfig(pushes=(Push(0.1, 0.2, push),))
    d = Disturbances(cfg)
    assert d.push_at(0.05) == pytest.approx(np.zeros(3))
    assert d.push_at(0.2) == pytest.approx(push)
    assert d.push_at(0.31) == pytest.approx(np.zeros(3))
    m = hovering(draggy.with_changes(rotor_drag_N_s_m=0.0, body_drag_N_s_m=np.zeros(3)))
    states = fly(m, d, 0.4)
    t = (np.arange(len(states)) + 1) * DT
    a_y = np.array([s.a_enu_m_s2[1] for s in states])
    assert a_y[(t > 0.12) & (t < 0.29)] == pytest.approx(push[1] / m.mass_kg, rel=1e-3)
    assert np.all(np.abs(a_y[t < 0.09]) < 1e-6) and np.all(np.abs(a_y[t > 0.32]) < 1e-6)
    # v gained = F / m * 0.2 s
    assert states[-1].v_enu_m_s[1] == pytest.approx(push[1] / m.mass_kg * 0.2, rel=0.02)


def test_gust_shape() -> None:
    g = Gust(1.0, 2.0, np.array([3.0, 0.0, -1.0]))
    d = Disturbances(DisturbanceConfig(steady_wind_enu_m_s=np.array([0.5, 0.0, 0.0]), gusts=(g,)))
    assert d.wind_at(0.9) == pytest.approx([0.5, 0.0, 0.0])
    assert d.wind_at(2.0) == pytest.approx([3.5, 0.0, -1.0])  # peak half way
    assert d.wind_at(1.5) == pytest.approx([0.5 + 1.5, 0.0, -0.5])
    assert d.wind_at(3.0) == pytest.approx([0.5, 0.0, 0.0])


def test_payload_change_adds_mass_and_moves_the_cg(draggy: TrueVehicle) -> None:
    extra, where = 0.25, np.array([0.10, 0.0, 0.0])  # forward of the centre
    cfg = DisturbanceConfig(payload_changes=(PayloadChange(0.1, extra, where),))
    m = hovering(draggy)
    states = fly(m, Disturbances(cfg), 0.3)
    assert m.mass_kg == pytest.approx(draggy.mass_kg + extra)
    assert m.cg_flu_m == pytest.approx(where * extra / m.mass_kg)
    after = states[round(0.12 / DT)]
    # the hover thrust now lacks the payload's weight ...
    assert after.a_enu_m_s2[2] == pytest.approx(-extra * GRAVITY_M_S2 / m.mass_kg, rel=0.02)
    # ... and the thrust centre is behind the new CG: nose down, +pitch about FLU y
    assert states[-1].omega_flu_rad_s[1] > 0.05
    assert abs(states[-1].omega_flu_rad_s[0]) < 1e-3


def test_motor_efficiency_loss_rolls_and_sinks(draggy: TrueVehicle) -> None:
    cfg = DisturbanceConfig(motor_changes=(MotorEfficiencyChange(0.0, 4, 0.6),))
    m = hovering(draggy)
    states = fly(m, Disturbances(cfg), 0.1)
    assert m.motor_efficiency == pytest.approx([1.0, 1.0, 1.0, 0.6])
    s = states[0]
    # motor 4 (left) weak: thrust short by 0.4 / 4 of the weight, roll to the left (-x)
    assert s.a_enu_m_s2[2] == pytest.approx(-0.1 * GRAVITY_M_S2, rel=1e-2)
    assert states[-1].omega_flu_rad_s[0] < -0.1
    # a weak counter-clockwise rotor also leaves a net clockwise-rotor reaction: +yaw
    assert states[-1].omega_flu_rad_s[2] > 0.0


def test_config_from_toml() -> None:
    text = """
    [disturbances]
    steady_wind_enu_m_s = [0.5, 0.0, 0.0]
    [disturbances.turbulence]
    sigma_m_s = [0.3, 0.3, 0.1]
    correlation_time_s = 1.0
    [[disturbances.pushes]]
    start_s = 5.0
    duration_s = 3.0
    force_enu_N = [1.0, 0.0, 0.0]
    [[disturbances.payloads]]
    t_s = 12.0
    mass_kg = 0.2
    position_flu_m = [0.05, 0.0, -0.05]
    [[disturbances.motor_efficiency]]
    t_s = 15.0
    motor = 2
    efficiency = 0.8
    """
    s = Section(tomllib.loads(text), "scenario.toml").table("disturbances")
    cfg = DisturbanceConfig.from_section(s)
    assert cfg.steady_wind_enu_m_s == pytest.approx([0.5, 0.0, 0.0])
    assert cfg.turbulence is not None and cfg.turbulence.correlation_time_s == 1.0
    assert cfg.pushes[0].force_enu_N == pytest.approx([1.0, 0.0, 0.0])
    assert cfg.payload_changes[0].slot == 0 and cfg.motor_changes[0].motor_number == 2
    bad = Section(tomllib.loads("[d]\nsteady_wind_m_s = [1, 0, 0]\n"), "x.toml").table("d")
    with pytest.raises(ValueError, match="unknown key"):
        DisturbanceConfig.from_section(bad)


def test_time_must_not_go_back(draggy: TrueVehicle) -> None:
    m = hovering(draggy)
    d = Disturbances()
    d.update(1.0, m)
    with pytest.raises(ValueError, match="backwards"):
        d.update(0.5, m)
    d.reset()
    d.update(0.5, m)  # after a reset the schedule starts again


@pytest.mark.unit
def test_environment_adds_the_fault_hooks_wind_to_the_conditions_and_sags_the_battery() -> None:
    """``python -m sim run``'s environment: the conditions' turbulence with a fault hook's
    wind on top, written only when it changes, and the battery's supply scale."""
    from sim.disturbances import Environment
    from sim.scenario import BatteryConditions

    class Sink:
        def __init__(self) -> None:
            self.wind: list[np.ndarray] = []
            self.supply: list[float] = []

        def set_wind_enu_m_s(self, w: np.ndarray) -> None:
            self.wind.append(np.asarray(w, dtype=float).copy())

        def set_external_force_enu_N(self, f: np.ndarray) -> None:
            pass

        def set_payload(self, mass_kg: float, position_flu_m: np.ndarray, *, slot: int = 0) -> None:
            pass

        def set_motor_efficiency(self, motor_number: int, efficiency: float) -> None:
            pass

        def set_supply_scale(self, scale: float) -> None:
            self.supply.append(scale)

    # no conditions: nothing written after the first tick until a hook sets a wind
    quiet, sink = Environment(), Sink()
    for k in range(10):
        quiet.apply(k * 0.0025, sink)
    assert len(sink.wind) == 1 and not sink.supply
    quiet.fault_wind_enu_m_s = np.array([3.0, 0.0, 0.0])
    quiet.apply(0.03, sink)
    assert np.allclose(sink.wind[-1], [3.0, 0.0, 0.0])
    # turbulence and the hook's wind add up; the battery sags
    turb = DisturbanceConfig(turbulence=GaussMarkov(np.array([0.2, 0.2, 0.1]), 1.0))
    env = Environment(
        Disturbances(turb, seed=1), BatteryConditions(sag_fraction=0.1, flight_time_s=100.0)
    )
    env.fault_wind_enu_m_s = np.array([3.0, 0.0, 0.0])
    sink = Sink()
    for k in range(4001):
        env.apply(k * 0.0025, sink)
    w = np.array(sink.wind)
    assert w[:, 0].mean() == pytest.approx(3.0, abs=0.2) and w[:, 0].std() > 0.02
    assert sink.supply[0] == 1.0 and sink.supply[-1] == pytest.approx(0.99, abs=1e-3)
