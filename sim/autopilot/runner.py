"""Real-time runner of the shim: :class:`Autopilot` owns the physics model, the UDP link,
the :class:`sim.autopilot.vehicle.PX4Vehicle` logic and the fault hooks.

Why a background *thread* (not an asyncio task): the autopilot must keep its 400 Hz
deadlines whatever the caller's event loop does (a test's MAVSDK coroutines, a blocked
loop in fault row 15), and MAVSDK-Python runs its own C++ threads anyway. The loop holds
the GIL only while it computes (about 0.3-0.6 ms per 2.5 ms period); it waits in
``select()`` on the socket until the next absolute deadline, so messages are handled as
they arrive, with no busy waiting and no drift (deadline ``k`` is ``t0 + k * period``).

Every public method is thread-safe: faults are set on a locked :class:`LinkFaults`,
everything else is posted to the loop and runs between two ticks.
"""

from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from companion.config import VehicleParams, load_vehicle
from companion.types import VehicleState
from sim.autopilot.faults import LinkFaults
from sim.autopilot.link import MavlinkLink
from sim.autopilot.modes import FlightMode
from sim.autopilot.settings import AutopilotConfig
from sim.autopilot.vehicle import AutopilotStatus, PX4Vehicle
from sim.autopilot.zenoh_bridge import PX4ZenohConfig, ZenohBridge
from sim.disturbances import Environment
from sim.physics import make_physics, physics_name
from sim.vehicle import PhysicsModel, TrueVehicle

T = TypeVar("T")

#: ticks later than this are not caught up: the schedule is re-anchored (counted). A real
#: PX4 and mocap system do not slow down when the companion's machine is busy; a starved
#: simulator that caught up lag of up to 0.2 s stamped IMU and mocap 0.1-0.2 s in the past
#: for seconds at a time, and the service rightly refused to take off (mocap "not fresh").
#: Past 50 ms the bench's time jumps ahead instead, and the service's freshness limits
#: (0.1 s) see a short gap, as they would see one from a real vehicle.
RESYNC_LATENESS_S = 0.05
#: the status snapshot (what ``status()`` returns) is taken every this many ticks (100 Hz at
#: 400 Hz physics: mode and arming changes show within 10 ms) ...
STATUS_EVERY_TICKS = 4
#: ... and its timing percentiles (over the last 4000 ticks) recomputed this rarely (they
#: cost 17 % of a core at 100 Hz, measured with py-spy)
STATS_EVERY_TICKS = 200


#: How the simulated PX4 talks to the companion (``python -m sim run --px4-link``).
PX4_LINKS = ("mavlink", "zenoh", "both")
#: What the MAVLink instance ignores with ``px4_link = "zenoh"``: the command paths that
#: go through PX4's Zenoh bridge (issue 24 item 3)
ZENOH_ONLY_MAVLINK = frozenset(
    {
        "SET_ATTITUDE_TARGET",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_ACTUATOR_CONTROL_TARGET",
        "VISION_POSITION_ESTIMATE",
        "ODOMETRY",
    }
)


def _check_zenoh_version(config: AutopilotConfig) -> None:
    if config.px4_version in ("1.13", "1.15"):
        raise ValueError(
            f"PX4's Zenoh bridge needs px4_version 1.18 (it is {config.px4_version}: "
            "src/modules/zenoh ships from v1.17)"
        )


def request_realtime(priority: int) -> str:
    """Put the calling thread (and the threads it starts later) on SCHED_FIFO ``priority``:
    the simulated autopilot stands for PX4's own processor, which the companion's load
    does not touch. ``0`` keeps normal scheduling. Without CAP_SYS_NICE the process keeps
    normal scheduling; the answer says which, for the log."""
    if priority <= 0:
        return "normal scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        return f"normal scheduling (SCHED_FIFO {priority} refused: {exc})"
    return f"SCHED_FIFO {priority}"


class Autopilot:
    """A PX4-like vehicle on UDP, flown in real time by a background thread.

    >>> ap = Autopilot(AutopilotConfig(remote_port=14600, local_port=0))  # doctest: +SKIP
    >>> with ap:  # start() ... stop()                                     # doctest: +SKIP
    ...     ap.status().armed
    """

    def __init__(
        self,
        config: AutopilotConfig | None = None,
        *,
        physics: PhysicsModel | None = None,
        true_vehicle: TrueVehicle | None = None,
        told: VehicleParams | None = None,
        inner_loop: tuple[Any, Any, Any] | None = None,
        environment: Environment | None = None,
        px4_zenoh: PX4ZenohConfig | None = None,
        px4_link: str = "",
    ) -> None:
        """``px4_zenoh``: run PX4's Zenoh bridge too (:mod:`sim.autopilot.zenoh_bridge`;
        ``px4_version = "1.18"`` only: the module is PX4 v1.17+), or later with
        :meth:`start_zenoh_bridge`. ``px4_link`` (:data:`PX4_LINKS`): ``mavlink`` (no
        bridge), ``both``, or ``zenoh``, where the MAVLink instance keeps its telemetry,
        parameters and commands but ignores offboard setpoints and vision (counted in
        ``ignored_messages``): a service that says it flies through Zenoh is seen to
        (a shim rule; a real PX4 would take both). Default: ``both`` with a bridge, else
        ``mavlink``."""
        self.config = config or AutopilotConfig()
        link = px4_link or ("both" if px4_zenoh is not None else "mavlink")
        if link not in PX4_LINKS:
            raise ValueError(f"px4_link {link!r} is not one of {PX4_LINKS}")
        self.px4_link = link
        if px4_zenoh is not None:
            _check_zenoh_version(self.config)
        self.px4_zenoh = px4_zenoh
        self._bridge: ZenohBridge | None = None
        self.told = told or load_vehicle(self.config.vehicle)
        self.true_vehicle = true_vehicle or TrueVehicle.paper(self.told)
        self._physics = physics
        self._inner_loop = inner_loop
        self._environment = environment
        self.faults = LinkFaults(self.config.seed)
        self._cmds: queue.SimpleQueue[tuple[Callable[[], Any], _Reply]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._link: MavlinkLink | None = None
        self._gcs_link: MavlinkLink | None = None
        self._vehicle: PX4Vehicle | None = None
        self._status: AutopilotStatus | None = None
        self._truth: VehicleState | None = None
        #: (true state after the last tick, the monotonic time that state belongs to)
        self._truth_stamped: tuple[VehicleState, float] | None = None
        self._timers: list[tuple[float, Callable[[], None]]] = []
        self.error: BaseException | None = None
        self.model_name = ""

    # --- lifecycle --------------------------------------------------------------------------

    def start(self, timeout_s: float = 10.0) -> Autopilot:
        """Create the physics model, open the socket, start the loop; returns when the first
        tick has run (raises if it could not start)."""
        if self._thread is not None:
            raise RuntimeError("autopilot already started")
        try:
            physics = self._physics or self._make_physics()
            self._physics = physics
            self._link = MavlinkLink(
                system_id=self.config.system_id,
                component_id=self.config.component_id,
                remote=(self.config.remote_host, self.config.remote_port),
                local=(self.config.local_host, self.config.local_port),
                faults=self.faults,
            )
            self._link.open()
            if self.config.gcs_remote_port > 0:  # PX4 SITL's instance 0 (Normal, 14550)
                self._gcs_link = MavlinkLink(
                    system_id=self.config.system_id,
                    component_id=self.config.component_id,
                    remote=(self.config.remote_host, self.config.gcs_remote_port),
                    local=(self.config.local_host, self.config.gcs_local_port),
                )
                self._gcs_link.open()
            self._vehicle = PX4Vehicle(
                self.config,
                physics,
                self.told,
                self._link,
                inner_loop=self._inner_loop,
                gcs_link=self._gcs_link,
                environment=self._environment,
            )
            if self.px4_zenoh is not None:
                self._bridge = ZenohBridge(self._vehicle, self.px4_zenoh, self.faults)
                self._bridge.register_params()  # before the loop: nothing else reads them
                self._bridge.start()
            self._truth = physics.state
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim.autopilot", daemon=True)
            self._thread.start()
            if not self._ready.wait(timeout_s) or self.error is not None:
                raise RuntimeError(f"autopilot loop did not start: {self.error!r}")
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop and close every socket (idempotent, safe after a failed start)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                print("sim.autopilot: loop thread did not stop in time", file=sys.stderr)
            self._thread = None
        for link in (self._link, self._gcs_link):
            if link is not None:
                link.close()
        self._link = self._gcs_link = None
        if self._bridge is not None:
            self._bridge.close()
            self._bridge = None
        self._ready.clear()

    def __enter__(self) -> Autopilot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def local_address(self) -> tuple[str, int]:
        if self._link is None:
            raise RuntimeError("autopilot not started")
        return self._link.local_address

    @property
    def zenoh_bridge(self) -> ZenohBridge | None:
        """PX4's Zenoh bridge, when it runs (``px4_zenoh``)."""
        return self._bridge

    def zenoh_counters(self) -> dict[str, Any]:
        """The Zenoh bridge's counters (empty without one)."""
        b = self._bridge
        if b is None:
            return {}
        return self.call(b.snapshot) if self.running else b.snapshot()

    @property
    def physics(self) -> PhysicsModel:
        if self._physics is None:
            raise RuntimeError("autopilot not started")
        return self._physics

    def _make_physics(self) -> PhysicsModel:
        cfg = self.config
        x, y, _ = cfg.initial_position_enu_m  # on the ground: the config's z is not used
        model = make_physics(
            cfg.model,
            self.true_vehicle,
            1.0 / cfg.physics_rate_hz,
            rest_at=(x, y, cfg.initial_yaw_enu_rad),
        )
        self.model_name = physics_name(model)
        return model

    # --- the loop -------------------------------------------------------------------------------

    def _run(self) -> None:
        assert self._vehicle is not None and self._link is not None
        v, link = self._vehicle, self._link
        period = 1.0 / self.config.physics_rate_hz
        lateness: deque[float] = deque(maxlen=4000)
        cpu: deque[float] = deque(maxlen=4000)
        overruns = 0
        resyncs = 0
        resync_lost_s = 0.0
        t0 = time.monotonic()
        t_start = t0
        phys0 = v.physics.state.t_s
        stats = _TickStats(0.0, 0.0, 0.0, 0.0)
        k = 0
        try:
            while not self._stop.is_set():
                deadline = t0 + k * period
                budget = self._wait_until(deadline)
                now = time.monotonic()
                late = now - deadline
                if late > RESYNC_LATENESS_S:
                    t0 = now - k * period
                    overruns += 1
                    resyncs += 1
                    resync_lost_s += late
                elif late > period:
                    overruns += 1
                lateness.append(late)
                c0 = time.perf_counter()
                self._run_commands(now)
                for msg in link.receive(budget):
                    self._handle(v, msg, now)
                bridge = self._bridge
                if bridge is not None:  # PX4's Zenoh bridge: the samples due by now
                    bridge.receive(now)
                gcs = self._gcs_link
                if gcs is not None:  # the ground station's instance, polled once a tick
                    for msg in gcs.receive(self.config.max_datagrams_per_tick):
                        self._handle(v, msg, now, from_gcs=True)
                # the tick reads the sensors at the physics time of this deadline (not
                # at the wake-up time, which is later by the lateness): HIGHRES_IMU and
                # the truth the mocap reads carry the time the physics state belongs to
                v.tick(deadline, period)
                if bridge is not None:
                    bridge.publish_due(deadline)
                link.flush()
                if gcs is not None:
                    gcs.flush()
                self._truth = v.physics.state
                self._truth_stamped = (self._truth, deadline + period)
                cpu.append(time.perf_counter() - c0)
                if k % STATS_EVERY_TICKS == 0:  # percentiles of 4000 ticks: not every tick
                    stats = _tick_stats(lateness, cpu)
                    v.cpu_load = stats.cpu_mean_s / period
                if k % STATUS_EVERY_TICKS == 0:
                    self._status = _snapshot(
                        v,
                        k,
                        overruns,
                        stats,
                        physics_time_s=self._truth.t_s - phys0,
                        loop_time_s=time.monotonic() - t_start,
                        resyncs=resyncs,
                        resync_lost_s=resync_lost_s,
                    )
                if k == 0:
                    self._ready.set()
                k += 1
        except BaseException as exc:  # surface loop errors to the caller
            self.error = exc
            traceback.print_exc(file=sys.stderr)
        finally:
            self._ready.set()
            self._fail_pending_commands()

    def _wait_until(self, deadline: float) -> int:
        """Sleep until ``deadline`` in select(), handling messages as they arrive; at most
        ``max_datagrams_per_tick`` datagrams per period (returns what is left of it)."""
        assert self._link is not None and self._vehicle is not None
        link, v = self._link, self._vehicle
        budget = self.config.max_datagrams_per_tick
        while not self._stop.is_set():
            now = time.monotonic()
            remaining = deadline - now
            if remaining <= 0.0:
                return max(0, budget)
            nxt = link.next_release_s()
            timeout = remaining if nxt is None else min(remaining, max(0.0, nxt - now))
            if budget > 0:
                readable = link.wait_readable(timeout)
            else:
                time.sleep(timeout)
                readable = False
            if readable or (nxt is not None and nxt <= time.monotonic()):
                before = link.counters.rx_datagrams
                msgs = link.receive(budget if budget > 0 else 0)
                budget -= link.counters.rx_datagrams - before
                now = time.monotonic()
                for msg in msgs:
                    self._handle(v, msg, now)
                link.flush()
        return max(0, budget)

    def _handle(self, v: PX4Vehicle, msg: Any, now: float, *, from_gcs: bool = False) -> None:
        """One MAVLink message to the vehicle, unless ``px4_link = "zenoh"`` reserves its
        kind for the Zenoh bridge (:data:`ZENOH_ONLY_MAVLINK`)."""
        if self.px4_link == "zenoh":
            t = msg.get_type()
            if t in ZENOH_ONLY_MAVLINK:
                v.ignored_messages[t] = v.ignored_messages.get(t, 0) + 1
                return
        v.handle(msg, now, from_gcs=from_gcs)

    def start_zenoh_bridge(self, px4_zenoh: PX4ZenohConfig) -> ZenohBridge:
        """Start PX4's Zenoh bridge on a running autopilot (``sim run`` shares the mocap
        publisher's session, which exists only after the autopilot started)."""
        _check_zenoh_version(self.config)
        if self._bridge is not None:
            raise RuntimeError("the Zenoh bridge runs already")
        bridge = ZenohBridge(self._v(), px4_zenoh, self.faults).start()
        self.px4_zenoh = px4_zenoh

        def attach() -> None:
            bridge.register_params()  # the loop thread owns the parameters
            self._bridge = bridge

        try:
            self.call(attach)
        except BaseException:
            bridge.close()
            raise
        return bridge

    def _run_commands(self, now: float) -> None:
        due = [t for t in self._timers if t[0] <= now]
        if due:
            self._timers = [t for t in self._timers if t[0] > now]
            for _, fn in due:
                fn()
        while True:
            try:
                fn, reply = self._cmds.get_nowait()
            except queue.Empty:
                return
            try:
                reply.set(fn())
            except Exception as exc:
                reply.fail(exc)

    def _fail_pending_commands(self) -> None:
        while True:
            try:
                _, reply = self._cmds.get_nowait()
            except queue.Empty:
                return
            reply.fail(RuntimeError("autopilot stopped"))

    def call(self, fn: Callable[[], T], timeout_s: float = 5.0) -> T:
        """Run ``fn`` in the loop thread between two ticks and return its result."""
        if not self.running:
            raise RuntimeError("autopilot not running")
        reply = _Reply()
        self._cmds.put((fn, reply))
        result: T = reply.wait(timeout_s)  # the value fn returned, in the loop thread
        return result

    def _later(self, delay_s: float, fn: Callable[[], None]) -> None:
        """(loop thread) run ``fn`` after ``delay_s``."""
        self._timers.append((time.monotonic() + delay_s, fn))

    # --- observation ------------------------------------------------------------------------------

    def status(self) -> AutopilotStatus:
        if self._status is None:
            raise RuntimeError("autopilot not started")
        return self._status

    def true_state(self) -> VehicleState:
        """The physics model's true state (world ENU / body FLU) after the last tick."""
        if self._truth is None:
            raise RuntimeError("autopilot not started")
        return self._truth

    def stamped_true_state(self) -> tuple[VehicleState, float]:
        """The true state after the last tick and the monotonic time it belongs to (the
        tick's deadline plus one period): a mocap model samples it at that time rather than
        at its own wake-up, so the stamps stay right when either thread runs late."""
        stamped = self._truth_stamped
        if stamped is None:
            t = self.true_state()
            return t, time.monotonic()
        return stamped

    def setpoint_log(self, since_s: float = 0.0, until_s: float = math.inf) -> list[list[Any]]:
        """Offboard setpoints received in monotonic [``since_s``, ``until_s``): ``[t_s,
        type, values]`` (``values``: the fields PX4 uses, e.g. body rates and thrust)."""

        def read() -> list[list[Any]]:
            log = self._v().setpoint_log
            return [[t, k, list(v)] for t, k, v in log if since_s <= t < until_s]

        return self.call(read)

    def mode_log(self, since_s: float = 0.0) -> list[list[Any]]:
        """``[monotonic s, mode, armed]`` at every change of mode or arming since ``since_s``."""
        return self.call(lambda: [list(e) for e in self._v().mode_log if e[0] >= since_s])

    def nonfinite_rx(self) -> dict[str, int]:
        """Messages received with a non-finite value in a field PX4 uses, by type."""
        return self.call(lambda: dict(self._v().nonfinite_rx))

    # --- parameters -------------------------------------------------------------------------------

    def set_param(self, name: str, value: float) -> None:
        self.call(lambda: self._v().params.set(name, float(value)))

    def get_param(self, name: str) -> float:
        return self.call(lambda: self._v().params.get(name))

    def _v(self) -> PX4Vehicle:
        assert self._vehicle is not None
        return self._vehicle

    # --- fault hooks (all off by default) -----------------------------------------------------

    def drop_link(self, duration_s: float, direction: str = "both") -> None:
        """Drop all MAVLink traffic (``rx`` to the vehicle, ``tx`` from it) for a window."""
        self.faults.drop(time.monotonic(), duration_s, direction)

    def delay_link(self, duration_s: float, delay_s: float, direction: str = "both") -> None:
        """Delay all traffic sent during the window by ``delay_s`` (order kept)."""
        self.faults.delay(time.monotonic(), duration_s, delay_s, direction)

    def set_packet_loss(self, probability: float, direction: str = "both") -> None:
        """Lose each datagram with ``probability`` (seeded by ``config.seed``)."""
        self.faults.set_loss(probability, direction)

    def set_jitter(self, max_s: float, direction: str = "both") -> None:
        """Delay each datagram by uniform 0..``max_s`` (seeded, FIFO)."""
        self.faults.set_jitter(max_s, direction)

    def stop_heartbeats(self, duration_s: float | None = None) -> None:
        """Stop HEARTBEAT (other messages keep flowing); MAVSDK reports a disconnect 3 s on."""
        self.faults.stop_heartbeats(time.monotonic(), duration_s)

    def resume_heartbeats(self) -> None:
        self.faults.resume_heartbeats()

    def refuse_mode(self, mode: str, count: int = 1) -> None:
        """Refuse the next ``count`` requests for ``mode`` (a MAVSDK flight-mode name such
        as ``"Offboard"``) with TEMPORARILY_REJECTED and a STATUSTEXT, as PX4 refuses a mode
        whose conditions it finds unmet at that moment."""
        fm = {m.label: m for m in FlightMode}.get(mode)
        if fm is None:
            raise ValueError(f"unknown mode {mode!r}: one of {[m.label for m in FlightMode]}")
        if not 0 <= count <= 1000:
            raise ValueError(f"count {count} not in 0..1000")
        self.call(lambda: self._v().refuse_next_requests(fm, int(count)))

    def corrupt_telemetry(
        self, stream: str, kind: str, duration_s: float, offset_s: float | None = None
    ) -> None:
        """Bad data from the autopilot for ``duration_s`` (fault row 26): ``stream`` one of
        :data:`sim.autopilot.faults.DATA_STREAMS` (imu, attitude, local_position), ``kind``
        one of :data:`~sim.autopilot.faults.DATA_FAULT_KINDS` (non_finite, implausible,
        frozen, time_jump, time_back; ``offset_s`` the stamps' shift for the time kinds).
        The messages keep flowing at their rates on the companion's link."""
        now = time.monotonic()
        self.call(
            lambda: self._v().telemetry.data_faults.set(now, stream, kind, duration_s, offset_s)
        )

    def telemetry_corrupted(self) -> dict[str, int]:
        """Messages sent with injected bad data, by message name (e.g. HIGHRES_IMU)."""
        return self.call(lambda: self._v().telemetry.data_faults.counters())

    def clear_faults(self) -> None:
        """End every link fault; also restores motors, wind, external force and the
        telemetry's content."""
        self.faults.clear()
        if self.running:
            self.call(self._clear_physical_faults)

    def restart(self, downtime_s: float = 1.0) -> None:
        """Autopilot reboot: silent with motors off for ``downtime_s``, then a fresh boot
        (new boot time, disarmed; the vehicle falls if it was flying)."""
        if not (math.isfinite(downtime_s) and 0.0 <= downtime_s <= 60.0):
            raise ValueError(f"downtime_s = {downtime_s!r} must be in 0..60 s")
        self.call(lambda: self._v().reboot(time.monotonic(), downtime_s))

    def fail_motor(self, motor_number: int, efficiency: float = 0.0) -> None:
        """Motor ``motor_number`` (1-based, config numbering) delivers ``efficiency`` of its
        thrust from now on (0: failed)."""
        if not 1 <= motor_number <= 4:
            raise ValueError(f"motor_number {motor_number} not in 1..4")
        if not (math.isfinite(efficiency) and 0.0 <= efficiency <= 1.0):
            raise ValueError(f"efficiency {efficiency!r} must be in 0..1")
        self.call(lambda: self._v().physics.set_motor_efficiency(motor_number, efficiency))

    def restore_motors(self) -> None:
        def restore() -> None:
            for i in range(1, 5):
                self._v().physics.set_motor_efficiency(i, 1.0)

        self.call(restore)

    def set_payload(
        self, mass_kg: float, position_flu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> float:
        """Attach a point mass (kg, body FLU position) to the physics model (mass, CG and
        inertia change at once; 0 removes it); returns the new total mass (kg)."""
        p = _finite3(position_flu_m, "position_flu_m")

        def attach() -> float:
            phys = self._v().physics
            phys.set_payload(float(mass_kg), p)
            return float(phys.mass_kg)

        return self.call(attach)

    def set_wind(self, wind_enu_m_s: tuple[float, float, float]) -> None:
        """Steady wind (world ENU, m/s) through the physics model's drag, on top of the
        conditions' turbulence (:class:`sim.disturbances.Environment`)."""
        w = _finite3(wind_enu_m_s, "wind_enu_m_s")

        def apply() -> None:
            self._v().environment.fault_wind_enu_m_s = np.asarray(w, dtype=float)

        self.call(apply)

    def gust(self, wind_enu_m_s: tuple[float, float, float], duration_s: float) -> None:
        """A wind gust: ``wind_enu_m_s`` on top of the current wind for ``duration_s``."""
        w = _finite3(wind_enu_m_s, "wind_enu_m_s")
        if not (math.isfinite(duration_s) and 0.0 < duration_s <= 600.0):
            raise ValueError(f"duration_s = {duration_s!r} must be in (0, 600] s")

        def start() -> None:
            env = self._v().environment
            base = env.fault_wind_enu_m_s.copy()
            env.fault_wind_enu_m_s = base + np.asarray(w, dtype=float)

            def end() -> None:
                env.fault_wind_enu_m_s = base

            self._later(duration_s, end)

        self.call(start)

    def push(self, force_enu_N: tuple[float, float, float], duration_s: float) -> None:
        """An external force (world ENU, N) at the centre of gravity for ``duration_s``."""
        f = _finite3(force_enu_N, "force_enu_N")
        if not (math.isfinite(duration_s) and 0.0 < duration_s <= 600.0):
            raise ValueError(f"duration_s = {duration_s!r} must be in (0, 600] s")

        def start() -> None:
            env = self._v().environment
            env.fault_force_enu_N = np.asarray(f, dtype=float)

            def end() -> None:
                env.fault_force_enu_N = np.zeros(3)

            self._later(duration_s, end)

        self.call(start)

    def _clear_physical_faults(self) -> None:
        v = self._v()
        v.refuse_mode_requests.clear()
        phys = v.physics
        for i in range(1, 5):
            phys.set_motor_efficiency(i, 1.0)
        v.environment.fault_wind_enu_m_s = np.zeros(3)
        v.environment.fault_force_enu_N = np.zeros(3)
        phys.set_payload(0.0, np.zeros(3))
        v.telemetry.data_faults.clear()


# --- checks ----------------------------------------------------------------------------------


def _finite3(v: tuple[float, float, float], name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {v!r} must be three finite numbers")
    return a


# --- status snapshot ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _TickStats:
    lateness_p50_s: float
    lateness_p99_s: float
    cpu_p50_s: float
    cpu_mean_s: float


def _tick_stats(lateness: deque[float], cpu: deque[float]) -> _TickStats:
    lat = np.asarray(lateness) if lateness else np.zeros(1)
    c = np.asarray(cpu) if cpu else np.zeros(1)
    p50, p99 = np.percentile(lat, (50, 99))
    return _TickStats(float(p50), float(p99), float(np.percentile(c, 50)), float(np.mean(c)))


def _snapshot(
    v: PX4Vehicle,
    ticks: int,
    overruns: int,
    stats: _TickStats,
    *,
    physics_time_s: float,
    loop_time_s: float,
    resyncs: int,
    resync_lost_s: float,
) -> AutopilotStatus:
    now = time.monotonic()
    est = v.estimate
    return AutopilotStatus(
        time_boot_s=now - v.boot_s,
        armed=v.armed,
        mode=v.mode,
        landed=v.land_detector.landed,
        landed_state=v.landed_state(),
        failsafe=v.failsafe_cause,
        position_valid=est.valid,
        fusing_vision=est.fusing_vision,
        estimate_source=est.source,
        offboard_setpoint="" if v.sp is None else v.sp.kind,
        offboard_available=v.offboard.available(now),
        booting=v.booting,
        boot_count=v.boot_count,
        ticks=ticks,
        overruns=overruns,
        tick_lateness_p50_ms=stats.lateness_p50_s * 1e3,
        tick_lateness_p99_ms=stats.lateness_p99_s * 1e3,
        tick_cpu_p50_ms=stats.cpu_p50_s * 1e3,
        rx_messages=v.link.counters.rx_messages,
        tx_messages=v.link.counters.tx_messages,
        vision_accepted=v.estimator.accepted,
        vision_rejected=v.estimator.rejected,
        rejected_setpoints=v.rejected_setpoints,
        max_touchdown_speed_m_s=v.max_touchdown_speed_m_s,
        statustexts=tuple(v.statustexts),
        physics_time_s=physics_time_s,
        loop_time_s=loop_time_s,
        resyncs=resyncs,
        resync_lost_s=resync_lost_s,
    )


class _Reply:
    def __init__(self) -> None:
        self._event = threading.Event()
        self._value: Any = None
        self._error: BaseException | None = None

    def set(self, value: Any) -> None:
        self._value = value
        self._event.set()

    def fail(self, error: BaseException) -> None:
        self._error = error
        self._event.set()

    def wait(self, timeout_s: float) -> Any:
        if not self._event.wait(timeout_s):
            raise TimeoutError("autopilot loop did not answer")
        if self._error is not None:
            raise self._error
        return self._value


# --- status as JSON ------------------------------------------------------------------------


def status_dict(s: AutopilotStatus) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in s.__dataclass_fields__:
        value = getattr(s, name)
        if hasattr(value, "label"):
            value = value.label
        elif hasattr(value, "name") and not isinstance(value, str):
            value = value.name
        elif isinstance(value, tuple):
            value = list(value)
        out[name] = value
    return out
