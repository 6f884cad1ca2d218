"""PX4's mode and arming commands through its Zenoh bridge: ``/fmu/in/vehicle_command``
out, ``/fmu/out/vehicle_command_ack`` back (the commands: :mod:`.zenoh_map`).

Each command is published and re-published every :data:`RESEND_S` until PX4 acknowledges
it (MAVSDK retries a COMMAND_LONG the same way, docs/facts.md) or the command timeout
(``[mavlink] command_timeout_s``) passes; an ack of ``IN_PROGRESS`` keeps waiting, any
other result than ``ACCEPTED`` fails the command (:class:`CommandFailed`, naming the
result). Acks are matched to the oldest waiter for the same command id. On the loop nothing
blocks (an asyncio future resolved from Zenoh's thread); :meth:`ZenohCommands.hold_blocking`
waits on a :class:`threading.Event` for the setpoint watchdog's own thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

from companion.io.px4link import zenoh_map as zm
from companion.io.px4link.protocol import CommandFailed

#: re-publish an unanswered command this often (s)
RESEND_S = 0.5


class _Waiter:
    """One command waiting for its ack: an asyncio future or a threading event."""

    def __init__(self, loop: asyncio.AbstractEventLoop | None) -> None:
        self.loop = loop
        self.future: asyncio.Future[int] | None = None if loop is None else loop.create_future()
        self.event = threading.Event()
        self.result: int | None = None

    def resolve(self, result: int) -> None:  # Zenoh's thread
        self.result = result
        self.event.set()
        fut, loop = self.future, self.loop
        if fut is not None and loop is not None:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(_set_if_pending, fut, result)


def _set_if_pending(fut: asyncio.Future[int], value: int) -> None:
    if not fut.done():
        fut.set_result(value)


class ZenohCommands:
    """The commands to one PX4 through its Zenoh bridge.

    ``publish(fields)`` sends one ``vehicle_command``; ``target()`` is PX4's (system,
    component) from its ``vehicle_status``; ``now_us()`` PX4's boot time for the stamp (PX4
    overwrites it on arrival); ``alive()``: the link is open."""

    def __init__(
        self,
        publish: Callable[[Mapping[str, object]], None],
        timeout_s: float,
        target: Callable[[], tuple[int, int]],
        now_us: Callable[[], int],
        alive: Callable[[], bool],
    ) -> None:
        self.publish = publish
        self.timeout_s = timeout_s
        self.target = target
        self.now_us = now_us
        self.alive = alive
        self._lock = threading.Lock()
        self._waiting: dict[int, deque[_Waiter]] = {}
        self.sent = 0
        self.acks = 0

    # --- acks (Zenoh's thread) -------------------------------------------------------------

    def on_ack(self, ack: Mapping[str, Any]) -> None:
        result = int(ack["result"])
        if result == zm.VEHICLE_CMD_RESULT_IN_PROGRESS:
            return
        with self._lock:
            self.acks += 1
            q = self._waiting.get(int(ack["command"]))
            waiter = q.popleft() if q else None
        if waiter is not None:
            waiter.resolve(result)

    # --- sending ------------------------------------------------------------------------------

    def _register(self, cmd: zm.Command, waiter: _Waiter) -> None:
        with self._lock:
            self._waiting.setdefault(cmd.command, deque()).append(waiter)

    def _forget(self, cmd: zm.Command, waiter: _Waiter) -> None:
        with self._lock:
            q = self._waiting.get(cmd.command)
            if q is not None and waiter in q:
                q.remove(waiter)

    def _send(self, cmd: zm.Command) -> None:
        system, component = self.target()
        self.publish(zm.vehicle_command(cmd, self.now_us(), system, component))
        self.sent += 1

    @staticmethod
    def _verdict(cmd: zm.Command, result: int) -> None:
        if result != zm.VEHICLE_CMD_RESULT_ACCEPTED:
            raise CommandFailed(f"{cmd.name}: {zm.ack_result_name(result)}")

    def send_only(self, cmd: zm.Command) -> bool:
        """Publish ``cmd`` once without waiting (the EKF origin: PX4's EKF2 does not
        acknowledge it; the local position shows it taken)."""
        if not self.alive():
            return False
        try:
            self._send(cmd)
        except Exception:
            return False
        return True

    async def run(self, cmd: zm.Command) -> None:
        """Send ``cmd`` until PX4 answers (re-sent every :data:`RESEND_S`) or the timeout;
        :class:`CommandFailed` unless it was accepted."""
        if not self.alive():
            raise CommandFailed(f"{cmd.name}: no autopilot link")
        waiter = _Waiter(asyncio.get_running_loop())
        fut = waiter.future
        assert fut is not None
        self._register(cmd, waiter)
        end = time.monotonic() + self.timeout_s
        try:
            while True:
                try:
                    self._send(cmd)
                except Exception as exc:
                    raise CommandFailed(f"{cmd.name}: not sent: {exc}") from None
                left = end - time.monotonic()
                if left <= 0.0:
                    raise CommandFailed(f"{cmd.name}: no answer")
                with contextlib.suppress(TimeoutError):
                    result = await asyncio.wait_for(asyncio.shield(fut), min(RESEND_S, left))
                    self._verdict(cmd, result)
                    return
        finally:
            self._forget(cmd, waiter)

    def run_blocking(self, cmd: zm.Command) -> None:
        """:meth:`run` for a thread of its own (never the loop): blocks until answered."""
        waiter = _Waiter(None)
        self._register(cmd, waiter)
        end = time.monotonic() + self.timeout_s
        try:
            while True:
                self._send(cmd)
                left = end - time.monotonic()
                if left <= 0.0:
                    raise CommandFailed(f"{cmd.name}: no answer")
                if waiter.event.wait(min(RESEND_S, left)):
                    assert waiter.result is not None
                    self._verdict(cmd, waiter.result)
                    return
        finally:
            self._forget(cmd, waiter)

    def hold_blocking(self) -> str:
        """Hold, else Land (the setpoint watchdog's thread): what succeeded, or
        :class:`CommandFailed`. There is no re-sender to stop on this link: the setpoints
        stop because the watchdog gates every send, and PX4 would leave Offboard on its own
        after ``COM_OF_LOSS_T`` without them; Hold comes first, sooner."""
        errors = []
        for name, cmd in (("hold", zm.HOLD), ("land", zm.LAND)):
            try:
                self.run_blocking(cmd)
                return name
            except Exception as exc:
                errors.append(f"{name}: {exc}")
        raise CommandFailed("; ".join(errors))
