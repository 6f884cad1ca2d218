"""``sim.autopilot`` flown by the real MAVSDK-Python 4.x, as a companion computer flies PX4:
offboard control by setpoint kind (rates, attitude, position, velocity, actuators) under
PX4's offboard rules and failsafes, arming and kill, and the auto modes (takeoff, hold)
against pushes, gusts and a failed motor.

Harness: :mod:`tests.integration.autopilot_rig`.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
from mavsdk.asyncio.plugins.action import ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync, MavlinkMessage
from mavsdk.asyncio.plugins.offboard import (
    ActuatorControl,
    ActuatorControlGroup,
    Attitude,
    AttitudeRate,
    OffboardError,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState

from companion.config import GRAVITY_M_S2
from companion.frames import (
    R_enu_flu_from_R_ned_frd,
    R_ned_frd_from_R_enu_flu,
    enu_to_ned,
    euler_zyx_from_R,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    quat_to_matrix,
    vee,
)
from companion.io.px4 import px4_allocation
from sim.autopilot.modes import FlightMode as ShimMode
from sim.harness import wait_until_async
from tests.integration.autopilot_rig import Rig, Telemetry, asyncio_test, figure, rig

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]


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


def _yaw_vec(tel: Telemetry) -> tuple[float, float]:
    assert tel.q_ned_frd is not None
    R = R_enu_flu_from_R_ned_frd(quat_to_matrix(tel.q_ned_frd))
    return float(R[1, 0]), float(R[0, 0])


async def arm_and_start_rate_offboard(r: Rig, loop: RateLoop) -> None:
    await r.action.arm()
    await wait_until_async(lambda: r.tel.armed is True, 2.0, "armed telemetry")
    # proof of life: PX4 needs > 2 Hz of setpoints for about 1 s before offboard
    await loop.run(1.2)
    await r.offboard.start()
    await wait_until_async(lambda: r.tel.mode == FlightMode.OFFBOARD, 2.0, "offboard mode")


# --- the tests ---------------------------------------------------------------------------------


@asyncio_test
async def test_offboard_starts_on_one_setpoint_as_px4_does() -> None:
    """PX4's offboardCheck.cpp needs one setpoint newer than COM_OF_LOSS_T, not a stream:
    MAVSDK's own examples set one setpoint and call offboard.start() at once, which PX4
    accepts (a stale setpoint is refused: tests/unit/test_px4_commander.py)."""
    async with rig() as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        # MAVSDK itself refuses without any setpoint
        with pytest.raises(OffboardError) as err:
            await r.offboard.start()
        assert "NO_SETPOINT_SET" in str(err.value)
        await r.action.arm()
        await r.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.0))
        await r.offboard.start()
        await wait_until_async(lambda: r.tel.mode == FlightMode.OFFBOARD, 2.0)
        # the status is a snapshot of a recent tick (100 Hz), the heartbeat went out at once
        await wait_until_async(lambda: r.ap.status().mode is ShimMode.OFFBOARD, 0.5)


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
        # MC_ROLL_P 2.1 (the airframe's autotuned value, vehicle file [px4]): a 0.48 s
        # time constant, so 2 s to settle within a degree
        await asyncio.sleep(2.0)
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
    """PX4 v1.15: offboard loss is a mode fallback (user takeover Always), so COM_FAIL_ACT_T
    does not delay it: COM_OBL_RC_ACT = 4 (as `companion px4 apply` sets) lands
    COM_OF_LOSS_T after the last setpoint, with no Hold first."""
    async with rig(params={"COM_FAIL_ACT_T": 1.0}) as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        p0 = r.tel.p_ned_m.copy()
        sp = PositionNedYaw(float(p0[0]), float(p0[1]), float(p0[2]) - 1.0, 90.0)
        await r.action.arm()
        await r.offboard.set_position_ned(sp)
        await r.offboard.start()
        await wait_until_async(lambda: r.tel.mode == FlightMode.OFFBOARD, 2.0)
        await asyncio.sleep(5.0)
        assert r.ap.true_state().p_enu_m[2] > 0.8
        # the companion dies: MAVSDK's offboard plugin stops re-sending setpoints
        r.offboard.destroy()
        t_stop = time.monotonic()
        await wait_until_async(lambda: r.ap.status().mode is ShimMode.LAND, 3.0, "failsafe land")
        t_land = time.monotonic() - t_stop
        # COM_OF_LOSS_T = 1.0 s (the last setpoint left up to 50 ms before t_stop)
        figure("offboard loss -> Land", t_land, "s")
        assert 0.9 <= t_land <= 1.25, t_land
        assert "Hold" not in [m for _, m, _ in r.ap.mode_log(t_stop)]
        assert r.ap.status().failsafe == "no offboard signal"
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
    """Torque and thrust into PX4 1.13's mixer (SET_ACTUATOR_CONTROL_TARGET group 0:
    normalised roll, pitch, yaw torque and thrust; PX4 <= 1.13 only) at 50 Hz, on the
    shim's non-PX4 test mode (``nonpx4_actuator_offboard``): a real 1.13 publishes no
    offboard_control_mode flag for the message and never engages Offboard on it
    (``tests/unit/test_px4_shim_fidelity.py``).

    Sent through MAVSDK's MavlinkDirect plugin: MAVSDK 4.1's ``offboard.set_actuator_control``
    does not send at once, only on its 20 Hz re-send timer, which every call restarts (see
    the next test), so it cannot carry a 50 Hz actuator loop."""
    async with rig(px4_version="1.13", nonpx4_actuator_offboard=True) as r:
        await wait_until_async(lambda: r.ap.status().position_valid, 3.0)
        md = MavlinkDirectAsync(r.system)
        told = r.ap.told
        per_unit_frd = px4_allocation(told).torque_per_unit_frd_N_m
        J = np.asarray(told.inertia_kg_m2)
        m = told.mass_kg
        assert r.tel.p_ned_m is not None
        target = ned_to_enu(r.tel.p_ned_m) + np.array([0.0, 0.0, 1.0])
        yaw_ref = math.atan2(*_yaw_vec(r.tel))
        int_z = 0.0
        int_R = np.zeros(3)
        errors: list[float] = []

        def controls(dt: float) -> list[float]:
            """Position PD -> thrust vector -> attitude PID -> normalised torque, thrust."""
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
            torque = np.clip(flu_to_frd(tau) / per_unit_frd, -1.0, 1.0)
            thrust = told.thrust_curve.normalised_from_newtons(max(T, 0.0))
            errors.append(float(np.linalg.norm(e)))
            return [float(x) for x in torque] + [float(min(thrust, 1.0))] + [0.0] * 4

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
    async with rig(vision=False, ev_required=False, px4_version="1.13") as r:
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


@asyncio_test
async def test_px4_1_15_ignores_actuator_control_and_reports_its_version() -> None:
    """PX4 1.14 removed SET_ACTUATOR_CONTROL_TARGET: a 1.15 autopilot drops it (no setpoint,
    no offboard signal) and says 1.15.0 in AUTOPILOT_VERSION, which the service reads."""
    await _ignores_actuator_control_and_reports(version="1.15", want=(1, 15, 0))


@asyncio_test
async def test_px4_1_18_ignores_actuator_control_and_reports_its_version() -> None:
    """The default PX4, v1.18: no SET_ACTUATOR_CONTROL_TARGET either, 1.18.0 reported."""
    await _ignores_actuator_control_and_reports(version="1.18", want=(1, 18, 0))


async def _ignores_actuator_control_and_reports(version: str, want: tuple[int, int, int]) -> None:
    from mavsdk.asyncio.plugins.info import InfoAsync

    async with rig(px4_version=version) as r:
        info = InfoAsync(r.system)
        try:
            v = await info.get_version()
            assert (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch) == want
        finally:
            info._plugin.destroy()
        await r.offboard.set_actuator_control(
            ActuatorControl([ActuatorControlGroup([0.0, 0.0, 0.0, 0.5] + [math.nan] * 4)])
        )
        await asyncio.sleep(0.5)  # MAVSDK's 20 Hz re-sends
        ignored = r.ap.call(lambda: dict(r.ap._v().ignored_messages))
        assert ignored.get("SET_ACTUATOR_CONTROL_TARGET", 0) >= 5, ignored
        assert r.ap.status().offboard_setpoint == ""
        assert not r.ap.status().offboard_available
