"""The conditions files: one world for both simulators (issue "Honest numbers" item 1)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.config import load_vehicle
from companion.service.config import load_service_config
from sim.scenario import EFFECTS, BatteryConditions, load_conditions

pytestmark = pytest.mark.unit


def test_the_lockstep_imu_rates_are_what_the_service_requests() -> None:
    cond = load_conditions("paper")
    mav = load_service_config().mavlink
    assert cond.imu.rate_for("rates") == mav.imu_rate_for("rates") == 100.0
    assert cond.imu.rate_for("actuators") == mav.imu_rate_for("actuators") == 200.0


def test_every_effect_switches_off_by_name_and_only_itself() -> None:
    told = load_vehicle("quadro_xl")
    cond = load_conditions("paper")
    every = cond.without(EFFECTS, told)
    # nothing left but the told vehicle and perfect sensors
    assert every.mass_kg == told.mass_kg and every.inertia_scale == 1.0
    assert every.cg_offset_flu_m == (0.0, 0.0, 0.0)
    assert every.motor_time_constant_s == told.motor_time_constant_s
    assert every.thrust_coefficient_scale == 1.0
    assert every.rotor_drag_N_s_m == 0.0 and every.body_drag_N_s_m == (0.0, 0.0, 0.0)
    assert every.disturbances.turbulence is None and every.disturbances.force_noise is None
    assert every.mocap.position_noise_m == 0.0 and every.mocap.latency_s == 0.0
    e = every.imu_errors
    assert e.gyro_noise_rad_s == e.accel_noise_m_s2 == e.gyro_bias_rad_s == 0.0
    assert every.link.setpoint_delay_s == every.link.telemetry_delay_s == 0.0
    assert every.battery.thrust_scale(600.0) == 1.0
    # each one alone changes what it names and nothing else
    for name in EFFECTS:
        one = cond.without([name], told)
        changed = {
            f.name
            for f in dataclasses.fields(cond)
            if not _equal(getattr(one, f.name), getattr(cond, f.name))
        }
        assert len(changed) == (2 if name == "drag" else 1), (name, changed)  # 2: rotor, body
    with pytest.raises(ValueError, match="unknown effect"):
        cond.without(["wind"], told)


def _equal(a: object, b: object) -> bool:
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        return all(_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    return a == b


def test_the_paper_world_is_off_the_told_vehicle_in_every_stated_way() -> None:
    told = load_vehicle("quadro_xl")
    cond = load_conditions("paper")
    assert cond.mass_kg > told.mass_kg
    assert cond.motor_time_constant_s == pytest.approx(1.1 * told.motor_time_constant_s)
    assert cond.thrust_coefficient_scale == pytest.approx(0.95)
    assert cond.link.setpoint_delay_s > 0.0 and cond.link.telemetry_delay_s > 0.0
    assert cond.battery.sag_fraction == pytest.approx(0.10)
    true = cond.true_vehicle(told)
    assert true.thrust_scale == pytest.approx(0.95)


def test_battery_sag_is_linear_in_the_charge_used_and_stops_at_empty() -> None:
    b = BatteryConditions(sag_fraction=0.1, flight_time_s=600.0, start_used_fraction=0.25)
    assert b.thrust_scale(0.0) == pytest.approx(0.975)
    assert b.thrust_scale(300.0) == pytest.approx(0.925)
    assert b.thrust_scale(1e5) == pytest.approx(0.9)
    assert BatteryConditions().thrust_scale(1e5) == 1.0
