"""The setpoint watchdog (a thread, not a task) and the systemd notifier.

Why a thread: MAVSDK re-sends the last setpoint every 50 ms until replaced (docs/facts.md), so
a control loop that hangs -- blocked event loop, endless computation, deadlock -- leaves
PX4 flying the last command forever; PX4's offboard-loss failsafe never fires. Anything
running *on* the event loop hangs with it, so the watchdog is a plain thread: the control
loop calls :meth:`SetpointWatchdog.kick` every tick; when the kicks stop for longer than
``bound_s`` while armed, the thread

1. closes the send gate (:meth:`SetpointWatchdog.send`), so no late setpoint restarts
   MAVSDK's re-sending, and
2. calls ``on_trip()`` -- the service passes
   :meth:`companion.io.px4link.protocol.Px4Link.hold_blocking`: MAVSDK's *sync* (blocking)
   ``offboard.stop()`` (stops the re-sending and commands PX4 Hold), falling back to
   ``action.hold()`` and ``action.land()``. Blocking calls are fine here: this is neither
   the loop nor a MAVSDK callback.

If Hold cannot be commanded at all, the gate stays closed and PX4's own offboard-loss
failsafe (``COM_OF_LOSS_T``) takes over, since nothing is re-sent any more.

A stall of the whole process is not the loop's fault: when the host deschedules the
machine (hypervisor steal, an SMI, a thermal stop) every thread stops, MAVSDK's re-sending
too, so PX4 sees the silence itself. When such a stall ends, the watchdog thread and the
loop become runnable together; if the thread ran first it would trip on a loop that was
never given the CPU. So when the thread itself wakes more than ``STALL_LATENESS_S`` after
it asked to, by ``late``, it gives the loop ``stall_grace_s + late`` more (once per silence)
and trips only if no kick comes in that time. The ``late`` part is for the backlog: the
loop first handles everything that queued up during the stall (mocap, MAVSDK telemetry),
which takes about the stall times its CPU share (0.3 at the default rates). A loop that
is really stuck is held at most ``stall_grace_s + 2 late`` later than ``bound_s``;
``host_stalls`` counts the graces given.

The systemd watchdog is the outer layer (``Type=notify``, ``WatchdogSec=``): the control
loop itself sends ``WATCHDOG=1`` (:meth:`SystemdNotifier.watchdog`), so a stalled loop
stops the pings and systemd kills and restarts the service. A datagram to
``$NOTIFY_SOCKET`` is the whole protocol (sd_notify(3)); no dependency.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

#: the watchdog thread woke this much later than it asked: the process itself was stalled
#: (a wake-up on the real-time class is late by well under 1 ms; the GIL hands over in 5 ms)
STALL_LATENESS_S = 0.01


class SetpointWatchdog:
    """Trips when :meth:`kick` is not called for ``bound_s`` while :meth:`arm`-ed."""

    def __init__(
        self,
        bound_s: float,
        on_trip: Callable[[], Any],
        *,
        clock: Callable[[], float] = time.monotonic,
        check_period_s: float | None = None,
        stall_grace_s: float = 0.1,
    ) -> None:
        if not bound_s > 0.0:
            raise ValueError(f"bound_s = {bound_s} must be > 0")
        if not stall_grace_s >= 0.0:
            raise ValueError(f"stall_grace_s = {stall_grace_s} must be >= 0")
        self.bound_s = bound_s
        self.stall_grace_s = stall_grace_s
        self._on_trip = on_trip
        self._clock = clock
        self._period = check_period_s if check_period_s is not None else min(0.02, bound_s / 4)
        self._gate = threading.Lock()
        self._armed = False
        self._tripped = False
        self._last_kick = clock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.trips = 0
        self.last_trip_s: float | None = None  # clock time the trip was detected
        self.last_trip_silence_s = 0.0  # how long the loop had been silent then
        self.last_trip_result = ""
        self.last_trip_done_s: float | None = None  # when on_trip() returned
        self._grace_kick: float | None = None  # the kick whose silence got a grace
        self._grace_until = 0.0
        self.host_stalls = 0  # graces given: the thread itself woke late past the bound
        self.last_host_stall_s = 0.0  # how late the thread woke then

    # -- lifecycle --

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("watchdog already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="setpoint-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        th, self._thread = self._thread, None
        if th is not None:
            th.join(2.0)

    # -- the control loop's side --

    def kick(self) -> None:
        """Called by the control loop every tick (also while not armed)."""
        self._last_kick = self._clock()

    def arm(self) -> None:
        """Setpoints are being streamed: watch (and re-open the gate)."""
        with self._gate:
            self._last_kick = self._clock()
            self._armed = True
            self._tripped = False

    def disarm(self) -> None:
        """Streaming ended normally: stop watching; the gate stays as it is."""
        with self._gate:
            self._armed = False

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def tripped(self) -> bool:
        return self._tripped

    def send(self, fn: Callable[[], Any]) -> bool:
        """Run ``fn`` (a setpoint send) unless the watchdog has tripped; True if it ran."""
        with self._gate:
            if self._tripped:
                return False
            fn()
            return True

    # -- the thread --

    def check(self, wake_late_s: float = 0.0) -> bool:
        """One check; True when it tripped. The thread calls it when the bound would be
        reached, with ``wake_late_s`` = how much later than that it woke (see the module
        docstring: a late wake-up gives the loop ``stall_grace_s + wake_late_s`` before the
        trip)."""
        with self._gate:
            if not self._armed or self._tripped:
                return False
            now = self._clock()
            silence = now - self._last_kick
            if silence <= self.bound_s:
                return False
            in_grace = self._grace_kick == self._last_kick
            if in_grace and now < self._grace_until:
                return False
            grace = not in_grace and self.stall_grace_s > 0.0 and wake_late_s > STALL_LATENESS_S
            if grace:
                self._grace_kick = self._last_kick
                self._grace_until = now + self.stall_grace_s + wake_late_s
                self.host_stalls += 1
                self.last_host_stall_s = wake_late_s
            else:
                self._tripped = True
                self._armed = False
                self.trips += 1
                self.last_trip_s = now
                self.last_trip_silence_s = silence
        if grace:
            log.warning(
                "setpoint watchdog woke %.0f ms late (the whole process was stalled) with the "
                "loop silent for %.3f s: giving it %.0f ms to catch up",
                wake_late_s * 1e3,
                silence,
                (self.stall_grace_s + wake_late_s) * 1e3,
            )
            return False
        log.critical("setpoint watchdog: control loop silent for %.3f s: commanding Hold", silence)
        try:
            self.last_trip_result = str(self._on_trip())
        except Exception as exc:
            self.last_trip_result = f"failed: {exc}"
            log.critical("setpoint watchdog could not command Hold: %s", exc)
        self.last_trip_done_s = self._clock()
        return True

    def _next_wake_s(self) -> float:
        """When to check next (clock time): when the bound would be reached if no kick came
        (at least one check period ahead): with the loop kicking every 10 ms the thread
        wakes ~5 times a second instead of 50, and still trips within a check period of the
        bound. In a grace: when it ends. Computed from one clock reading, the one the
        lateness is measured against: a stall anywhere after it counts as lateness (the
        thread measured itself on time, and tripped, when a stall fell between two
        readings, e.g. while it waited for the GIL)."""
        with self._gate:
            now = self._clock()
            if not self._armed or self._tripped:
                return now + self._period
            if self._grace_kick == self._last_kick:
                return max(now, self._grace_until)
            due = self._last_kick + self.bound_s - now
        return now + (max(self._period, due + 1e-3) if due > 0.0 else 0.0)

    def _run(self) -> None:
        while True:
            wake_at = self._next_wake_s()
            if self._stop.wait(max(0.0, wake_at - self._clock())):
                return
            try:
                self.check(wake_late_s=self._clock() - wake_at)
            except Exception:
                log.exception("setpoint watchdog check failed")


class SystemdNotifier:
    """sd_notify(3) over ``$NOTIFY_SOCKET`` (no-op when it is unset or disabled)."""

    def __init__(self, enabled: bool = True, env: dict[str, str] | None = None) -> None:
        env = dict(os.environ) if env is None else env
        addr = env.get("NOTIFY_SOCKET", "") if enabled else ""
        self._sock: socket.socket | None = None
        self._addr: str | bytes = ""
        if addr:
            self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        ok_pid = not pid or pid == str(os.getpid())
        #: ping period: half of systemd's WatchdogSec (sd_watchdog_enabled(3) suggests <= 1/2)
        self.watchdog_period_s = (int(usec) * 1e-6 / 2.0) if usec.isdigit() and ok_pid else 0.5
        self._last_ping = -1e9
        self.sent = 0
        self.errors = 0

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, state: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(state.encode(), self._addr)
            self.sent += 1
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self, status: str = "") -> None:
        self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, status: str) -> None:
        self.notify(f"STATUS={status}")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def watchdog(self, now_s: float) -> None:
        """Called by the control loop each tick; pings at most every ``watchdog_period_s``."""
        if self._sock is not None and now_s - self._last_ping >= self.watchdog_period_s:
            self._last_ping = now_s
            self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
