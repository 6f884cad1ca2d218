"""``sim.autopilot`` flown by the real MAVSDK-Python 4.x, as a companion computer flies PX4.

Each test starts its own :class:`sim.autopilot.Autopilot` (JSBSim model unless stated) on
its own UDP ports and always stops it. The controllers written here are deliberately
simple (P on position and attitude, from MAVSDK telemetry at PX4's stream rates): they
show the shim's inner loop and rules, not the project's controller.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import math
import os
import socket
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    Odometry,
    PositionBody,
    SpeedBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.mocap import AngularVelocityBody as MocapAngularVelocityBody
from mavsdk.asyncio.plugins.mocap import Quaternion as MocapQuaternion
from mavsdk.asyncio.plugins.offboard import (
    ActuatorControl,
    ActuatorControlGroup,
    Attitude,
    AttitudeRate,
    OffboardAsync,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink

from companion.config import GRAVITY_M_S2
from companion.frames import (
    R_enu_flu_from_R_ned_frd,
    R_ned_frd_from_R_enu_flu,
    enu_to_ned,
    euler_zyx_from_R,
    frd_to_flu,
    matrix_to_quat,
    ned_to_enu,
    quat_to_matrix,
    vee,
)
from sim.autopilot import Autopilot
from sim.autopilot.modes import FlightMode as ShimMode
from sim.autopilot.settings import AutopilotConfig
from sim.control import ControlClient, ControlServer, parts
from sim.harness import free_udp_port, wait_until_async

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

#: physics model of every test ("auto" = JSBSim); SIM_AUTOPILOT_TEST_MODEL=ideal flies the
#: ideal rigid body instead
MODEL = os.environ.get("SIM_AUTOPILOT_TEST_MODEL", "auto")


def figure(name: str, value: float, unit: str) -> None:
    """Print a measured figure (visible with ``pytest -s``; the issue note quotes them)."""
    print(f"FIGURE {name} = {value:.4g} {unit}")


# --- harness ---------------------------------------------------------------------------------


@dataclass
class Telemetry:
    """Latest telemetry, kept up to date by subscription tasks (NED / FRD, as MAVSDK gives)."""

    p_ned_m: np.ndarray | None = None
    v_ned_m_s: np.ndarray | None = None
    q_ned_frd: np.ndarray | None = None
    omega_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mode: FlightMode | None = None
    armed: bool | None = None
    landed: LandedState | None = None
    texts: list[str] = field(default_factory=list)
    attitude_count: int = 0
    connected: list[tuple[float, bool]] = field(default_factory=list)


@dataclass
class Rig:
    ap: Autopilot
    system: Any
    action: ActionAsync
    offboard: OffboardAsync
    telemetry: TelemetryAsync
    mocap: MocapAsync
    param: ParamAsync
    tel: Telemetry
    tasks: list[asyncio.Task[None]]

    def spawn(self, coro: Any) -> asyncio.Task[None]:
        task = asyncio.get_running_loop().create_task(coro)
        self.tasks.append(task)
        return task


async def _follow(gen: AsyncIterator[Any], fn: Callable[[Any], None]) -> None:
    async for item in gen:
        fn(item)


def _set_pos(tel: Telemetry, pv: Any) -> None:
    tel.p_ned_m = np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m])
    tel.v_ned_m_s = np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s])


def _set_att(tel: Telemetry, q: Any) -> None:
    tel.q_ned_frd = np.array([q.w, q.x, q.y, q.z])
    tel.attitude_count += 1


def _set_rate(tel: Telemetry, w: Any) -> None:
    tel.omega_frd_rad_s = np.array([w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s])


def asyncio_test(fn: Callable[[], Coroutine[Any, Any, None]]) -> Callable[[], None]:
    """Run an ``async def`` test in a fresh event loop (no pytest-asyncio here)."""

    @functools.wraps(fn)
    def wrapper() -> None:
        asyncio.run(fn())

    return wrapper


@contextlib.asynccontextmanager
async def rig(
    *, vision: bool = True, ev_required: bool = True, **config: Any
) -> AsyncIterator[Rig]:
    """An autopilot on fresh ports, MAVSDK connected to it as a companion computer,
    telemetry subscriptions, and (``vision``) a 50 Hz mocap feed of the true pose through
    MAVSDK's mocap plugin. Everything is torn down on exit, also on failure."""
    port = free_udp_port()
    cfg = AutopilotConfig(
        remote_port=port, local_port=0, ev_required=ev_required, model=MODEL, **config
    )
    ap = Autopilot(cfg)
    ap.start()
    mavsdk: Mavsdk | None = None
    plugins: list[Any] = []
    tasks: list[asyncio.Task[None]] = []
    try:
        mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await mavsdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the shim"
        plugins = [
            ActionAsync(system),
            OffboardAsync(system),
            TelemetryAsync(system),
            MocapAsync(system),
            ParamAsync(system),
        ]
        r = Rig(ap, system, *plugins, Telemetry(), tasks)
        t = r.telemetry
        r.spawn(_follow(t.subscribe_position_velocity_ned(), lambda pv: _set_pos(r.tel, pv)))
        r.spawn(_follow(t.subscribe_attitude_quaternion(), lambda q: _set_att(r.tel, q)))
        r.spawn(
            _follow(t.subscribe_attitude_angular_velocity_body(), lambda w: _set_rate(r.tel, w))
        )
        r.spawn(_follow(t.subscribe_flight_mode(), lambda m: setattr(r.tel, "mode", m)))
        r.spawn(_follow(t.subscribe_armed(), lambda a: setattr(r.tel, "armed", a)))
        r.spawn(_follow(t.subscribe_landed_state(), lambda s: setattr(r.tel, "landed", s)))
        r.spawn(_follow(t.subscribe_status_text(), lambda s: r.tel.texts.append(s.text)))
        r.spawn(
            _follow(
                system.is_connected_state(),
                lambda c: r.tel.connected.append((time.monotonic(), bool(c))),
            )
        )
        if vision:
            r.spawn(feed_vision(r))
        await wait_until_async(
            lambda: r.tel.p_ned_m is not None and r.tel.q_ned_frd is not None, 5.0
        )
        yield r
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(BaseException):
                await task
        for p in plugins:
            with contextlib.suppress(Exception):
                p.destroy()
        if mavsdk is not None:
            mavsdk.destroy()
        if ap.running:
            st = ap.status()
            figure("loop tick lateness p50", st.tick_lateness_p50_ms, "ms")
            figure("loop tick lateness p99", st.tick_lateness_p99_ms, "ms")
            figure("loop compute per tick p50", st.tick_cpu_p50_ms, "ms")
            figure("loop overruns per minute", st.overruns / max(st.time_boot_s, 1.0) * 60, "")
        ap.stop()
        assert ap.error is None, f"autopilot loop failed: {ap.error!r}"


async def feed_vision(r: Rig, rate_hz: float = 50.0) -> None:
    """The mocap bridge: the true pose (converted to NED) as VISION_POSITION_ESTIMATE."""
    period = 1.0 / rate_hz
    nxt = time.monotonic()
    nan_cov = Covariance([math.nan])
    while True:
        s = r.ap.true_state()
        p = enu_to_ned(s.p_enu_m)
        roll, pitch, yaw = euler_zyx_from_R(R_ned_frd_from_R_enu_flu(s.R_enu_flu))
        est = VisionPositionEstimate(
            int(time.monotonic() * 1e6),
            PositionBody(float(p[0]), float(p[1]), float(p[2])),
            AngleBody(roll, pitch, yaw),
            nan_cov,
            0,
        )
        await r.mocap.set_vision_position_estimate(est)
        nxt += period
        await asyncio.sleep(max(0.0, nxt - time.monotonic()))


async def feed_odometry(
    r: Rig,
    frame: Odometry.MavFrame = Odometry.MavFrame.LOCAL_FRD,
    estimator: Odometry.MavEstimatorType = Odometry.MavEstimatorType.VISION,
    rate_hz: float = 50.0,
) -> None:
    """The mocap bridge again, as ODOMETRY (MAVSDK ``set_odometry``)."""
    period = 1.0 / rate_hz
    nxt = time.monotonic()
    while True:
        s = r.ap.true_state()
        p = enu_to_ned(s.p_enu_m)
        q = matrix_to_quat(R_ned_frd_from_R_enu_flu(s.R_enu_flu))
        odom = Odometry(
            int(time.monotonic() * 1e6),
            frame,
            PositionBody(float(p[0]), float(p[1]), float(p[2])),
            MocapQuaternion(*(float(c) for c in q)),
            SpeedBody(math.nan, math.nan, math.nan),
            MocapAngularVelocityBody(math.nan, math.nan, math.nan),
            Covariance([math.nan]),
            Covariance([math.nan]),
            0,
            estimator,
            100,
        )
        await r.mocap.set_odometry(odom)
        nxt += period
        await asyncio.sleep(max(0.0, nxt - time.monotonic()))


# --- a simple rate-loop controller (P on position and attitude) ---------------------------------


def desired_R_ned_frd(f_ned: np.ndarray, yaw_ned_rad: float) -> np.ndarray:
    """Attitude whose thrust (along -z FRD) points along the specific force ``f_ned``."""
    b3 = -f_ned / float(np.linalg.norm(f_ned))
    c = np.array([math.cos(yaw_ned_rad), math.sin(yaw_ned_rad), 0.0])
    b2 = np.cross(b3, c)
    b2 /= float(np.linalg.norm(b2))
    b1 = np.cross(b2, b3)
    return np.column_stack([b1, b2, b3])


@dataclass
class RateLoop:
    """Position PD -> desired thrust direction -> attitude P -> body rates + thrust."""

    r: Rig
    p_ref_ned: np.ndarray
    yaw_ned_rad: float
    hover_thrust: float
    kp: float = 1.2  # 1/s^2
    kd: float = 1.8  # 1/s
    ki: float = 0.4  # 1/s^3 (z only: the shim's hover thrust is the told, not the true one)
    k_att: float = 4.0  # 1/s
    errors_m: list[float] = field(default_factory=list)
    tilts_deg: list[float] = field(default_factory=list)
    _int_z: float = 0.0

    def command(self, dt: float) -> AttitudeRate:
        tel = self.r.tel
        assert tel.p_ned_m is not None and tel.v_ned_m_s is not None and tel.q_ned_frd is not None
        e = self.p_ref_ned - tel.p_ned_m
        self._int_z = float(np.clip(self._int_z + e[2] * dt, -2.0, 2.0))
        a = self.kp * e - self.kd * tel.v_ned_m_s
        a[2] += self.ki * self._int_z
        a[:2] = np.clip(a[:2], -3.0, 3.0)
        f = a - np.array([0.0, 0.0, GRAVITY_M_S2])
        R = quat_to_matrix(tel.q_ned_frd)
        Rd = desired_R_ned_frd(f, self.yaw_ned_rad)
        e_R = 0.5 * vee(Rd.T @ R - R.T @ Rd)
        omega = -self.k_att * e_R
        thrust = float(np.clip(np.linalg.norm(f) / GRAVITY_M_S2 * self.hover_thrust, 0.05, 0.9))
        self.errors_m.append(float(np.linalg.norm(e)))
        self.tilts_deg.append(math.degrees(math.acos(min(1.0, float(R[2, 2])))))
        return AttitudeRate(*(math.degrees(float(w)) for w in omega), thrust)

    async def run(self, duration_s: float, rate_hz: float = 50.0) -> None:
        period = 1.0 / rate_hz
        nxt = time.monotonic()
        end = nxt + duration_s
        while time.monotonic() < end:
            await self.r.offboard.set_attitude_rate(self.command(period))
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))


def heading_ned(tel: Telemetry) -> float:
    assert tel.q_ned_frd is not None
    R = quat_to_matrix(tel.q_ned_frd)
    return math.atan2(float(R[1, 0]), float(R[0, 0]))


async def arm_and_start_rate_offboard(r: Rig, loop: RateLoop) -> None:
    await r.action.arm()
    await wait_until_async(lambda: r.tel.armed is True, 2.0, "armed telemetry")
    # proof of life: PX4 needs > 2 Hz of setpoints for about 1 s before offboard
    await loop.run(1.2)
    await r.offboard.start()
    await wait_until_async(lambda: r.tel.mode == FlightMode.OFFBOARD, 2.0, "offboard mode")


# --- the tests ---------------------------------------------------------------------------------


@asyncio_test
async def test_mavsdk_sees_a_px4_quadrotor_and_reads_its_telemetry() -> None:
    from mavsdk.autopilot import Autopilot as MavAutopilot
    from mavsdk.vehicle import Vehicle as MavVehicle

    async with rig() as r:
        assert await r.system.autopilot_type() == MavAutopilot.PX4
        assert await r.system.vehicle_type() == MavVehicle.MULTICOPTER
        await wait_until_async(lambda: r.tel.landed is not None and r.tel.mode is not None, 3.0)
        assert r.tel.armed is False
        assert r.tel.mode == FlightMode.HOLD
        assert r.tel.landed == LandedState.ON_GROUND
        health = await r.telemetry.health()
        await wait_until_async(lambda: r.ap.status().fusing_vision, 3.0, "vision fused")
        # telemetry is the vision-fused estimate (NED) and the true attitude
        s = r.ap.true_state()
        assert r.tel.p_ned_m is not None and r.tel.q_ned_frd is not None
        np.testing.assert_allclose(r.tel.p_ned_m, enu_to_ned(s.p_enu_m), atol=0.02)
        R_true = R_ned_frd_from_R_enu_flu(s.R_enu_flu)
        assert np.allclose(quat_to_matrix(r.tel.q_ned_frd), R_true, atol=1e-3)
        health = await r.telemetry.health()
        assert health.is_local_position_ok and health.is_armable and health.is_home_position_ok
        # PX4's onboard link rate for ATTITUDE_QUATERNION is 50 Hz
        n0, t0 = r.tel.attitude_count, time.monotonic()
        await asyncio.sleep(1.0)
        rate = (r.tel.attitude_count - n0) / (time.monotonic() - t0)
        figure("ATTITUDE_QUATERNION rate at MAVSDK", rate, "Hz")
        assert 40.0 <= rate <= 60.0, rate
        # SET_MESSAGE_INTERVAL (MAVSDK set_rate_*) is honoured
        await r.telemetry.set_rate_attitude_quaternion(10.0)
        await asyncio.sleep(0.3)
        n0, t0 = r.tel.attitude_count, time.monotonic()
        await asyncio.sleep(1.0)
        rate = (r.tel.attitude_count - n0) / (time.monotonic() - t0)
        assert 7.0 <= rate <= 13.0, rate
        # PARAM protocol: PX4 names, types and defaults
        assert await r.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
        assert await r.param.get_param_int("COM_OBL_RC_ACT") == 0
        assert await r.param.get_param_int("EKF2_EV_CTRL") == 15
        await r.param.set_param_float("COM_OF_LOSS_T", 0.5)
        assert r.ap.get_param("COM_OF_LOSS_T") == pytest.approx(0.5)
        # inner-loop gains carry PX4's names and the values of config/sim/rate_control.toml
        from sim.autopilot.rate_control import load_rate_control_params

        gains = load_rate_control_params(r.ap.config.rate_control)
        roll_p = await r.param.get_param_float("MC_ROLLRATE_P")
        assert roll_p == pytest.approx(gains.rate.roll.p, rel=1e-6)


@asyncio_test
async def test_arming_is_refused_until_vision_arrives() -> None:
    async with rig(vision=False, params={"COM_DISARM_PRFLT": -1.0}) as r:
        with pytest.raises(ActionError):
            await r.action.arm()
        await wait_until_async(lambda: any("no vision fused" in t for t in r.tel.texts), 2.0)
        assert r.ap.status().armed is False
        # ODOMETRY in MAVSDK's MOCAP_NED frame is what EKF2 does not fuse (PX4 >= 1.14)
        mocap = r.spawn(feed_odometry(r, Odometry.MavFrame.MOCAP_NED))
        await wait_until_async(lambda: r.ap.status().vision_rejected > 10, 2.0, "odometry refused")
        assert not r.ap.status().position_valid
        assert any("ODOMETRY frame 14 not supported" in t for t in r.tel.texts)
        mocap.cancel()
        # ODOMETRY in LOCAL_FRD from a vision estimator is fused
        r.spawn(feed_odometry(r))
        await wait_until_async(lambda: r.ap.status().position_valid, 2.0, "odometry fused")
        await r.action.arm()
        await wait_until_async(lambda: r.tel.armed is True, 2.0)
        await r.action.disarm()
        await wait_until_async(lambda: r.tel.armed is False, 2.0)


@asyncio_test
async def test_offboard_is_refused_without_a_prior_setpoint_stream() -> None:
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        # MAVSDK itself refuses without any setpoint
        with pytest.raises(OffboardError) as err:
            await r.offboard.start()
        assert "NO_SETPOINT_SET" in str(err.value)
        # a stream of less than a second: the vehicle refuses (PX4: TEMPORARILY_REJECTED)
        await r.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(0.3)
        with pytest.raises(OffboardError):
            await r.offboard.start()
        assert r.ap.status().mode is ShimMode.HOLD
        await wait_until_async(lambda: any("no setpoint stream" in t for t in r.tel.texts), 2.0)
        # after more than a second of stream it is accepted
        await asyncio.sleep(1.0)
        await r.offboard.start()
        await wait_until_async(lambda: r.tel.mode == FlightMode.OFFBOARD, 2.0)


@asyncio_test
async def test_rate_offboard_hover_then_land_and_disarm() -> None:
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        hover = await r.param.get_param_float("MPC_THR_HOVER")
        p0 = r.tel.p_ned_m.copy()
        target = p0 + np.array([0.0, 0.0, -1.5])
        loop = RateLoop(r, target, heading_ned(r.tel), hover)
        await arm_and_start_rate_offboard(r, loop)
        await loop.run(6.0)  # climb and settle
        assert r.tel.landed == LandedState.IN_AIR
        loop.errors_m.clear()
        loop.tilts_deg.clear()
        t_start = time.monotonic()
        await loop.run(10.0)
        assert time.monotonic() - t_start >= 10.0
        # stable hover for 10 s: bounded error against the target, small tilt
        truth = ned_to_enu(target) - r.ap.true_state().p_enu_m
        figure("rate-loop hover max error (telemetry)", max(loop.errors_m) * 100, "cm")
        figure("rate-loop hover max tilt", max(loop.tilts_deg), "deg")
        assert max(loop.errors_m) < 0.25, max(loop.errors_m)
        assert float(np.linalg.norm(truth)) < 0.25
        assert max(loop.tilts_deg) < 8.0, max(loop.tilts_deg)
        assert r.ap.status().failsafe == ""
        # stop offboard (MAVSDK switches to Hold), land, auto-disarm on the ground
        await r.offboard.stop()
        await wait_until_async(lambda: r.tel.mode == FlightMode.HOLD, 2.0, "hold")
        await asyncio.sleep(1.0)
        held = r.ap.true_state().p_enu_m
        assert float(np.linalg.norm(held - ned_to_enu(target))) < 0.3
        await r.action.land()
        await wait_until_async(lambda: r.tel.mode == FlightMode.LAND, 2.0, "land mode")
        await wait_until_async(lambda: r.tel.landed == LandedState.ON_GROUND, 15.0, "touchdown")
        await wait_until_async(lambda: r.tel.armed is False, 5.0, "auto disarm")
        assert r.ap.true_state().p_enu_m[2] < 0.3
        assert r.ap.status().max_touchdown_speed_m_s < 1.0
        assert any("Disarmed by auto disarm on land" in t for t in r.tel.texts)


@asyncio_test
async def test_attitude_setpoints_go_through_the_attitude_controller() -> None:
    """SET_ATTITUDE_TARGET with a quaternion and thrust (MAVSDK ``set_attitude``)."""
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        yaw = math.degrees(heading_ned(r.tel))
        hover = await r.param.get_param_float("MPC_THR_HOVER")
        await r.action.arm()
        await r.offboard.set_attitude(Attitude(0.0, 0.0, yaw, hover + 0.08))
        await asyncio.sleep(1.2)
        await r.offboard.start()
        await asyncio.sleep(1.5)  # climbing, level
        assert r.ap.status().offboard_setpoint == "attitude"
        await r.offboard.set_attitude(Attitude(10.0, -5.0, yaw, hover + 0.02))
        await asyncio.sleep(1.0)
        roll, pitch, _ = euler_zyx_from_R(R_ned_frd_from_R_enu_flu(r.ap.true_state().R_enu_flu))
        figure("attitude setpoint roll 10 deg, flown", math.degrees(roll), "deg")
        assert math.degrees(roll) == pytest.approx(10.0, abs=1.0)
        assert math.degrees(pitch) == pytest.approx(-5.0, abs=1.0)
        await r.offboard.set_attitude(Attitude(0.0, 0.0, yaw, hover))
        await asyncio.sleep(0.8)
        assert r.tel.landed == LandedState.IN_AIR
        await r.action.kill()


@asyncio_test
async def test_disarm_is_refused_in_the_air_but_kill_stops_the_motors() -> None:
    async with rig(params={"COM_FAIL_ACT_T": 0.0}) as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        hover = await r.param.get_param_float("MPC_THR_HOVER")
        target = r.tel.p_ned_m + np.array([0.0, 0.0, -1.0])
        loop = RateLoop(r, target, heading_ned(r.tel), hover)
        await arm_and_start_rate_offboard(r, loop)
        await loop.run(3.0)
        with pytest.raises(ActionError) as err:
            await r.action.disarm()
        assert r.tel.armed is True, err.value
        await r.action.kill()
        await wait_until_async(lambda: r.ap.status().armed is False, 1.0, "kill")
        await asyncio.sleep(0.3)
        assert float(np.max(r.ap.physics.rotor_speeds_rad_s)) < 200.0  # spinning down


@asyncio_test
async def test_stopping_the_stream_lands_after_com_of_loss_t() -> None:
    async with rig(params={"COM_FAIL_ACT_T": 1.0}) as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        p0 = r.tel.p_ned_m.copy()
        sp = PositionNedYaw(float(p0[0]), float(p0[1]), float(p0[2]) - 1.0, 90.0)
        await r.action.arm()
        await r.offboard.set_position_ned(sp)
        await asyncio.sleep(1.2)
        await r.offboard.start()
        await wait_until_async(lambda: r.tel.mode == FlightMode.OFFBOARD, 2.0)
        await asyncio.sleep(5.0)
        assert r.ap.true_state().p_enu_m[2] > 0.8
        # the companion dies: MAVSDK's offboard plugin stops re-sending setpoints
        r.offboard.destroy()
        t_stop = time.monotonic()
        await wait_until_async(lambda: r.ap.status().mode is ShimMode.HOLD, 3.0, "failsafe hold")
        t_hold = time.monotonic() - t_stop
        await wait_until_async(lambda: r.ap.status().mode is ShimMode.LAND, 3.0, "failsafe land")
        t_land = time.monotonic() - t_stop
        # COM_OF_LOSS_T = 1.0 s (the last setpoint left up to 50 ms before t_stop), then
        # COM_FAIL_ACT_T = 1.0 s of Hold before the Land action
        figure("offboard loss -> Hold", t_hold, "s")
        figure("offboard loss -> Land", t_land, "s")
        assert 0.9 <= t_hold <= 1.25, t_hold
        assert 1.9 <= t_land - 0.0 <= 2.3, t_land
        assert r.ap.status().failsafe == "offboard control lost"
        await wait_until_async(lambda: r.tel.mode == FlightMode.LAND, 1.0)
        await wait_until_async(lambda: r.ap.status().armed is False, 12.0, "landed and disarmed")
        assert r.ap.true_state().p_enu_m[2] < 0.3


@asyncio_test
async def test_position_setpoints_hold_a_hover_within_10_cm() -> None:
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        p0 = r.tel.p_ned_m.copy()
        target = p0 + np.array([0.3, -0.2, -1.2])
        await r.action.arm()
        await r.offboard.set_position_ned(
            PositionNedYaw(float(target[0]), float(target[1]), float(target[2]), 45.0)
        )
        await asyncio.sleep(1.2)
        await r.offboard.start()
        await asyncio.sleep(7.0)  # climb and settle (PX4 gains: about 4 s)
        errs = []
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            errs.append(float(np.linalg.norm(ned_to_enu(target) - r.ap.true_state().p_enu_m)))
            await asyncio.sleep(0.02)
        figure("position-setpoint hover max error (truth)", max(errs) * 100, "cm")
        assert max(errs) < 0.10, max(errs)
        assert math.degrees(heading_ned(r.tel)) == pytest.approx(45.0, abs=3.0)
        # velocity setpoints (position ignored): PX4's velocity PID tracks 0.5 m/s north
        await r.offboard.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 45.0))
        await asyncio.sleep(3.5)
        samples = []
        for _ in range(50):
            samples.append(float(enu_to_ned(r.ap.true_state().v_enu_m_s)[0]))
            await asyncio.sleep(0.02)
        v_north = float(np.mean(samples))
        figure("velocity setpoint 0.5 m/s north, flown", v_north, "m/s")
        # the integrator winds up while accelerating and decays slowly (I = 0.4 1/s^2; PX4
        # puts no trajectory smoothing in front of offboard setpoints): about 10 % over
        assert v_north == pytest.approx(0.5, abs=0.07)


@asyncio_test
async def test_actuator_setpoints_fly_a_hover() -> None:
    """Direct motor commands (SET_ACTUATOR_CONTROL_TARGET, PX4 <= 1.13 only) at 50 Hz.

    Sent through MAVSDK's MavlinkDirect plugin: MAVSDK 4.1's ``offboard.set_actuator_control``
    does not send at once, only on its 20 Hz re-send timer, which every call restarts (see
    the next test), so it cannot carry a 50 Hz actuator loop."""
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        md = MavlinkDirectAsync(r.system)
        told = r.ap.told
        f_max = told.c_T_N_s2 * told.rotor_speed_max_rad_s**2
        d = told.arm_length_m
        kappa = told.c_Q_N_m_s2 / told.c_T_N_s2
        J = np.asarray(told.inertia_kg_m2)
        m = told.mass_kg
        assert r.tel.p_ned_m is not None
        target = ned_to_enu(r.tel.p_ned_m) + np.array([0.0, 0.0, 1.0])
        yaw_ref = math.atan2(*_yaw_vec(r.tel))
        int_z = 0.0
        int_R = np.zeros(3)
        errors: list[float] = []

        def controls(dt: float) -> list[float]:
            """Position PD -> thrust vector -> attitude PID -> torques -> "+" mixing."""
            nonlocal int_z, int_R
            tel = r.tel
            assert tel.p_ned_m is not None and tel.v_ned_m_s is not None
            assert tel.q_ned_frd is not None
            p, v = ned_to_enu(tel.p_ned_m), ned_to_enu(tel.v_ned_m_s)
            R = R_enu_flu_from_R_ned_frd(quat_to_matrix(tel.q_ned_frd))
            w = frd_to_flu(tel.omega_frd_rad_s)
            e = target - p
            airborne = p[2] > target[2] - 0.8  # integrate only once off the ground
            if airborne:
                int_z = float(np.clip(int_z + e[2] * dt, -2.0, 2.0))
            a = 2.0 * e - 2.5 * v + np.array([0.0, 0.0, 0.8 * int_z])
            f = m * (a + np.array([0.0, 0.0, GRAVITY_M_S2]))
            b3 = f / np.linalg.norm(f)
            c = np.array([math.cos(yaw_ref), math.sin(yaw_ref), 0.0])
            b2 = np.cross(b3, c) / np.linalg.norm(np.cross(b3, c))
            Rd = np.column_stack([np.cross(b2, b3), b2, b3])
            e_R = 0.5 * vee(Rd.T @ R - R.T @ Rd)
            if airborne:
                int_R = np.clip(int_R + e_R * dt, -0.1, 0.1)
            tau = J * (-30.0 * e_R - 40.0 * int_R - 8.0 * w)  # PID on attitude per inertia
            T = float(f @ R[:, 2])
            # "+" layout (config/vehicles/quadro_xl.toml): 1 front, 2 back, 3 right, 4 left
            fr = np.array(
                [
                    T / 4 - tau[1] / (2 * d) + tau[2] / (4 * kappa),
                    T / 4 + tau[1] / (2 * d) + tau[2] / (4 * kappa),
                    T / 4 - tau[0] / (2 * d) - tau[2] / (4 * kappa),
                    T / 4 + tau[0] / (2 * d) - tau[2] / (4 * kappa),
                ]
            )
            errors.append(float(np.linalg.norm(e)))
            return [float(x) for x in np.clip(fr / f_max, 0.0, 1.0)] + [0.0] * 4

        async def send(u: list[float]) -> None:
            fields = {"time_usec": 0, "group_mlx": 0, "target_system": 1,
                      "target_component": 1, "controls": u}  # fmt: skip
            await md.send_message(
                MavlinkMessage("SET_ACTUATOR_CONTROL_TARGET", 0, 0, 1, 1, json.dumps(fields))
            )

        await r.action.arm()
        period = 0.02
        nxt = time.monotonic()
        t_start = nxt
        started = False
        while time.monotonic() - t_start < 12.0:
            await send(controls(period))
            if not started and time.monotonic() - t_start > 1.2:
                cmd = {"target_system": 1, "target_component": 1, "command": 176,
                       "confirmation": 0, "param1": 1, "param2": 6, "param3": 0,
                       "param4": 0, "param5": 0, "param6": 0, "param7": 0}  # fmt: skip
                ack = await md.send_command(
                    MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(cmd))
                )
                assert json.loads(ack.fields_json)["result"] == 0  # MAV_RESULT_ACCEPTED
                started = True
            if time.monotonic() - t_start < 7.0:
                errors.clear()  # climb and settle
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
        assert r.ap.status().offboard_setpoint == "actuators"
        assert r.tel.mode == FlightMode.OFFBOARD and r.tel.landed == LandedState.IN_AIR
        figure("actuator hover max error (telemetry)", max(errors) * 100, "cm")
        assert max(errors) < 0.3, max(errors)
        await r.offboard.stop()  # Hold (MAVSDK sends the mode command)
        await wait_until_async(lambda: r.tel.mode == FlightMode.HOLD, 2.0)


@asyncio_test
async def test_mavsdk_actuator_api_sends_only_on_its_20hz_timer() -> None:
    """A measured MAVSDK 4.1 fact the service must know (see the previous test)."""
    async with rig(vision=False, ev_required=False) as r:
        counts = r.ap.call(lambda: r.ap._v().rx_counts)
        group = ActuatorControlGroup([0.1, 0.1, 0.1, 0.1] + [math.nan] * 4)
        for period, lo, hi in ((0.1, 15, 25), (0.02, 0, 10)):
            n0 = counts.get("SET_ACTUATOR_CONTROL_TARGET", 0)
            for _ in range(int(1.0 / period)):
                await r.offboard.set_actuator_control(ActuatorControl([group]))
                await asyncio.sleep(period)
            n = counts.get("SET_ACTUATOR_CONTROL_TARGET", 0) - n0
            # every call restarts the 50 ms timer and nothing is sent at once: at 10 Hz
            # about two messages per call arrive, at 50 Hz (almost) none of the 50 (a few
            # when the event loop is late by more than 30 ms)
            assert lo <= n <= hi, (period, n)


def _yaw_vec(tel: Telemetry) -> tuple[float, float]:
    assert tel.q_ned_frd is not None
    R = R_enu_flu_from_R_ned_frd(quat_to_matrix(tel.q_ned_frd))
    return float(R[1, 0]), float(R[0, 0])


# --- fault hooks ----------------------------------------------------------------------------------


class RawPeer:
    """A pymavlink endpoint on the shim's remote port: counts what arrives, sends commands."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
        self.rx = mavlink.MAVLink(None)
        self.addr: tuple[str, int] | None = None

    def close(self) -> None:
        self.sock.close()

    def collect(self, duration_s: float) -> list[tuple[float, Any]]:
        out: list[tuple[float, Any]] = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            try:
                data, self.addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            now = time.monotonic()
            for m in self.rx.parse_buffer(data) or []:
                out.append((now, m))
        return out

    def send(self, msg: Any) -> None:
        assert self.addr is not None
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def command(self, cmd: int, *p: float) -> None:
        ps = list(p) + [0.0] * (7 - len(p))
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *ps))


def _of(msgs: list[tuple[float, Any]], mtype: str) -> list[tuple[float, Any]]:
    return [(t, m) for t, m in msgs if m.get_type() == mtype]


def test_link_fault_hooks_have_their_effect() -> None:
    port = free_udp_port()
    peer = RawPeer(port)
    ap = Autopilot(
        AutopilotConfig(remote_port=port, local_port=0, ev_required=False, seed=3, model=MODEL)
    )
    server = None
    try:
        ap.start()
        # the simulator's control channel (sim.control), served for this autopilot
        server = ControlServer(parts(ap, None, dict), 0).start()
        base = peer.collect(1.0)
        n_att = len(_of(base, "ATTITUDE_QUATERNION"))
        assert 40 <= n_att <= 60  # 50 Hz
        # drop tx for 0.5 s (asked through the control channel): nothing arrives
        with ControlClient(server.port) as ctl:
            reply = ctl.request({"op": "drop_link", "duration_s": 0.5, "direction": "tx"})
            assert reply == {"ok": True, "result": None}
            bad = ctl.request({"op": "mocap_gap", "duration_s": 1.0})
            assert not bad["ok"] and "runs no mocap" in bad["error"]
        peer.collect(0.03)  # what was already on its way
        assert peer.collect(0.4) == []
        assert len(_of(peer.collect(0.5), "ATTITUDE_QUATERNION")) >= 18
        # packet loss 50 % (seeded): about half of the messages arrive
        ap.set_packet_loss(0.5, "tx")
        n = len(_of(peer.collect(2.0), "ATTITUDE_QUATERNION"))
        assert 0.3 * 100 <= n <= 0.7 * 100, n
        ap.set_packet_loss(0.0)
        # delay the replies by 0.3 s: a COMMAND_ACK takes that long
        ap.delay_link(2.0, 0.3, "tx")
        t_send = time.monotonic()
        peer.command(
            mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        )
        acks = _of(peer.collect(0.6), "COMMAND_ACK")
        assert acks and acks[0][0] - t_send >= 0.29
        ap.clear_faults()
        # jitter 50 ms: arrival spacing of 50 Hz messages spreads, order is kept
        peer.collect(0.3)
        ap.set_jitter(0.05, "tx")
        att = _of(peer.collect(2.0), "ATTITUDE_QUATERNION")
        ap.set_jitter(0.0)
        gaps = np.diff([t for t, _ in att])
        stamps = [m.time_boot_ms for _, m in att]
        assert stamps == sorted(stamps)
        assert float(np.std(gaps)) > 0.008  # vs < 2 ms without jitter
        # drop rx: a command in the window is never answered
        ap.drop_link(0.5, "rx")
        peer.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0)
        assert not _of(peer.collect(0.4), "COMMAND_ACK")
        # stop heartbeats for 1.5 s: no HEARTBEAT, everything else flows
        peer.collect(0.6)
        ap.stop_heartbeats(1.5)
        msgs = peer.collect(1.3)
        assert not _of(msgs, "HEARTBEAT") and len(_of(msgs, "ATTITUDE_QUATERNION")) > 40
        assert _of(peer.collect(1.2), "HEARTBEAT")
        # unknown commands are answered UNSUPPORTED; other components' commands not at all
        peer.command(mavlink.MAV_CMD_DO_SET_SERVO, 1.0, 1500.0)
        peer.send(peer.mav.command_long_encode(1, 100, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        acks = [m for _, m in _of(peer.collect(0.3), "COMMAND_ACK")]
        assert [(a.command, a.result) for a in acks] == [(183, mavlink.MAV_RESULT_UNSUPPORTED)]
        assert acks[0].target_system == 1 and acks[0].target_component == 195
        # arming: ACCEPTED, and a HEARTBEAT with the armed flag follows at once
        t_arm = time.monotonic()
        peer.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        msgs = peer.collect(0.2)
        ack = _of(msgs, "COMMAND_ACK")[0][1]
        assert ack.command == 400 and ack.result == mavlink.MAV_RESULT_ACCEPTED
        hb_t, hb = _of(msgs, "HEARTBEAT")[0]
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb_t - t_arm < 0.05
        assert hb.custom_mode == (4 << 16) | (3 << 24) and hb.autopilot == 12 and hb.type == 2
        assert ap.status().armed
        # the schedule does not drift: physics time tracks wall time
        st = ap.status()
        drift = st.loop_time_s - st.physics_time_s - st.resync_lost_s
        figure("physics vs wall clock drift", drift * 1e3, "ms")
        assert abs(drift) < 0.05, (drift, st.resyncs)
        # restart: armed vehicle goes silent, comes back disarmed with a new boot time.
        # Judged by the messages' own boot clock, not by arrival (the test may lag).
        t_before = _of(peer.collect(0.2), "ATTITUDE_QUATERNION")[-1][1].time_boot_ms
        ap.restart(downtime_s=0.5)
        t_restart = time.monotonic()
        msgs = peer.collect(1.2)
        att = _of(msgs, "ATTITUDE_QUATERNION")
        old = [m.time_boot_ms for _, m in att if m.time_boot_ms >= t_before]
        new = [(t, m.time_boot_ms) for t, m in att if m.time_boot_ms < t_before]
        assert not old or max(old) - t_before < 300  # the old boot stopped at the restart
        assert new and new[0][0] - t_restart >= 0.45  # silent while rebooting
        assert new[0][1] < 100  # the new boot's clock starts at zero
        hb = _of(msgs, "HEARTBEAT")[-1][1]
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert ap.status().boot_count == 2
        assert ap.error is None
    finally:
        if server is not None:
            server.stop()
        ap.stop()
        peer.close()


def test_setpoint_flood_does_not_starve_heartbeats() -> None:
    """Another process floods the vehicle with setpoints as fast as it can: the bounded
    receive loop keeps the heartbeat and the telemetry going and the ticks on time."""
    import subprocess
    import sys

    port = free_udp_port()
    peer = RawPeer(port)
    ap = Autopilot(AutopilotConfig(remote_port=port, local_port=0, ev_required=False, model=MODEL))
    flooder: subprocess.Popen[bytes] | None = None
    try:
        ap.start()
        host, vport = ap.local_address
        sp = peer.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.0)
        code = (
            "import socket, sys, time\n"
            "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
            f"d = bytes.fromhex('{sp.pack(peer.mav).hex()}')\n"
            "end = time.monotonic() + 3.0\n"
            "n = 0\n"
            "while time.monotonic() < end:\n"
            f"    s.sendto(d, ('{host}', {vport}))\n"
            "    n += 1\n"
            "print(n)\n"
        )
        rx0, t_rx0 = ap.status().rx_messages, time.monotonic()
        flooder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
        time.sleep(0.3)
        msgs = peer.collect(2.2)
        sent = int(flooder.communicate(timeout=10)[0])
        st = ap.status()
        figure("flood datagrams per second", sent / 3.0, "1/s")
        figure("flood: tick lateness p99", st.tick_lateness_p99_ms, "ms")
        assert sent > 20000  # a real flood (> 6600/s, twice what one tick budget allows)
        assert len(_of(msgs, "HEARTBEAT")) >= 2
        assert len(_of(msgs, "ATTITUDE_QUATERNION")) >= 0.7 * 50 * 2.2
        handled = st.rx_messages - rx0
        budget = 16 * 400 * (time.monotonic() - t_rx0 + 0.05)
        figure("flood: messages handled / budget", handled / budget, "")
        assert handled <= budget  # never more than the per-tick budget was read
        assert ap._link is not None and ap._link.counters.rx_deferred > 0
        assert ap.error is None
    finally:
        if flooder is not None and flooder.poll() is None:
            flooder.kill()
            flooder.wait()
        ap.stop()
        peer.close()


@asyncio_test
async def test_heartbeat_stop_makes_mavsdk_report_a_disconnect() -> None:
    async with rig(vision=False, ev_required=False) as r:

        async def connected() -> bool:
            return bool(await r.system.is_connected())

        assert await connected()
        t0 = time.monotonic()
        r.ap.stop_heartbeats(4.0)
        while await connected():
            assert time.monotonic() - t0 < 5.0, "MAVSDK did not notice the missing heartbeats"
            await asyncio.sleep(0.02)
        t_lost = time.monotonic() - t0
        figure("MAVSDK disconnect after heartbeats stop", t_lost, "s")
        assert 2.0 <= t_lost <= 4.0, t_lost  # MAVSDK: 3 s after the last heartbeat
        while not await connected():
            assert time.monotonic() - t0 < 8.0, "MAVSDK did not reconnect"
            await asyncio.sleep(0.02)
        assert time.monotonic() - t0 >= 3.9  # back with the first heartbeat after 4 s


@asyncio_test
async def test_vision_loss_follows_ekf2_timing_then_lands() -> None:
    """Mocap stops in Hold: fusion stops after 0.4 s, the position is invalid after 5 s
    (EKF2_NOAID_TOUT) and the vehicle lands (PX4: position loss -> Land / descend)."""
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        await r.action.arm()
        await r.action.takeoff()
        await wait_until_async(lambda: r.tel.mode == FlightMode.HOLD, 8.0, "hold after takeoff")
        feeder = r.tasks[-1]  # feed_vision is the last task the rig spawned
        feeder.cancel()
        t_stop = time.monotonic()
        t_fuse = await wait_until_async(lambda: not r.ap.status().fusing_vision, 2.0, "fusion stop")
        health = await r.telemetry.health()
        assert health.is_local_position_ok  # dead reckoning: still valid
        await wait_until_async(lambda: not r.ap.status().position_valid, 7.0, "position invalid")
        t_invalid = time.monotonic() - t_stop
        figure("vision loss -> fusion stops", t_fuse, "s")
        figure("vision loss -> local position invalid", t_invalid, "s")
        assert 0.35 <= t_fuse <= 0.6, t_fuse
        assert 4.9 <= t_invalid <= 5.5, t_invalid
        # MAVSDK sees it in SYS_STATUS (5 Hz): health.is_local_position_ok drops
        t0 = time.monotonic()
        while (await r.telemetry.health()).is_local_position_ok:
            assert time.monotonic() - t0 < 2.0, "MAVSDK health still says position ok"
            await asyncio.sleep(0.05)
        await wait_until_async(lambda: r.tel.mode == FlightMode.LAND, 1.0, "failsafe land")
        assert r.ap.status().failsafe == "position loss"
        await wait_until_async(lambda: r.ap.status().armed is False, 15.0, "landed and disarmed")


@asyncio_test
async def test_physical_faults_gust_and_motor_failure() -> None:
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        # AUTO.TAKEOFF to MIS_TAKEOFF_ALT (2.5 m), then PX4 switches to Hold
        z0 = r.ap.true_state().p_enu_m[2]
        await r.action.arm()
        await r.action.takeoff()
        await wait_until_async(lambda: r.tel.mode == FlightMode.TAKEOFF, 2.0, "takeoff mode")
        await wait_until_async(lambda: r.tel.mode == FlightMode.HOLD, 8.0, "hold after takeoff")
        await asyncio.sleep(2.0)
        climb = r.ap.true_state().p_enu_m[2] - z0
        figure("takeoff climb (MIS_TAKEOFF_ALT 2.5 m)", climb, "m")
        assert climb == pytest.approx(2.5, abs=0.1)
        before = r.ap.true_state().p_enu_m.copy()
        # a push of 5 N east for 1 s: the hover is displaced east, then recovers
        r.ap.push((5.0, 0.0, 0.0), 1.0)
        peak = 0.0
        t_end = time.monotonic() + 1.2
        while time.monotonic() < t_end:
            peak = max(peak, r.ap.true_state().p_enu_m[0] - before[0])
            await asyncio.sleep(0.02)
        assert peak > 0.05, peak
        # a wind gust of 8 m/s from the west for 1 s: drag pushes it east as well
        await asyncio.sleep(3.0)
        before = r.ap.true_state().p_enu_m.copy()
        r.ap.gust((8.0, 0.0, 0.0), 1.0)
        peak = 0.0
        t_end = time.monotonic() + 1.2
        while time.monotonic() < t_end:
            peak = max(peak, r.ap.true_state().p_enu_m[0] - before[0])
            await asyncio.sleep(0.02)
        assert peak > 0.02, peak
        # motor 1 fails: the vehicle cannot hold attitude and altitude
        await asyncio.sleep(2.0)
        z0 = r.ap.true_state().p_enu_m[2]
        r.ap.fail_motor(1, 0.0)
        worst_tilt = 0.0
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            s = r.ap.true_state()
            worst_tilt = max(worst_tilt, math.degrees(math.acos(min(1.0, s.R_enu_flu[2, 2]))))
            await asyncio.sleep(0.01)
        z1 = r.ap.true_state().p_enu_m[2]
        assert worst_tilt > 30.0 or z0 - z1 > 0.5, (worst_tilt, z0 - z1)
        await r.action.kill()


def test_command_line_runs_the_autopilot_alone_and_takes_faults() -> None:
    """``python -m sim run --no-mocap`` in its own process: the autopilot alone, a fault
    over the control channel from ``python -m sim fault``, clean stop on SIGTERM."""
    import signal
    import subprocess
    import sys

    from companion.io.zenoh_session import free_tcp_port

    port, ctl = free_udp_port(), free_tcp_port()
    peer = RawPeer(port)
    args = ["--mav-port", str(port), "--mav-local-port", "0", "--control-port", str(ctl)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim", "run", "--no-mocap", "--no-ev-required", "--model",
         MODEL, "--fifo-priority", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )  # fmt: skip
    try:
        assert _of(peer.collect(5.0), "HEARTBEAT"), "no heartbeat from the simulator process"
        fault = subprocess.run(
            [sys.executable, "-m", "sim", "fault", "--port", str(ctl),
             "drop_link", "duration_s=3.0", "direction=tx"],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        assert fault.returncode == 0, fault.stdout + fault.stderr
        peer.collect(0.05)
        assert peer.collect(1.0) == []  # the drop is in effect (the fault process's
        # start-up and exit take part of the 3 s window)
        assert _of(peer.collect(2.5), "ATTITUDE_QUATERNION")
        status = subprocess.run(
            [sys.executable, "-m", "sim", "fault", "--port", str(ctl), "status"],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        reply = json.loads(status.stdout)
        assert reply["ok"] and reply["result"]["mode"] == "Hold"
        assert reply["result"]["armed"] is False and reply["result"]["mocap"] is None
        refused = subprocess.run(
            [sys.executable, "-m", "sim", "fault", "--port", str(ctl), "mocap_gap",
             "duration_s=1"],
            capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        assert refused.returncode == 1 and "runs no mocap" in refused.stdout
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out
        assert f"sending MAVLink to 127.0.0.1:{port}" in out and "no mocap" in out
        assert "sim: stopped" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        peer.close()
