"""PX4's mode and arming commands through MAVSDK (arm, disarm, kill, Hold, Land, offboard
start and stop), and the blocking Hold of the setpoint watchdog's thread.

On the loop nothing blocks: each command is MAVSDK's ``*_async(callback)`` variant, the
callback (MAVSDK's thread) resolves an asyncio future through ``call_soon_threadsafe``,
bounded by the command timeout (:func:`call_async`); a denied, failed or unanswered command
raises :class:`~companion.io.px4link.protocol.CommandFailed`.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from companion.io.px4link.protocol import CommandFailed

if TYPE_CHECKING:
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard

_T = TypeVar("_T")


def set_if_pending(fut: asyncio.Future[_T], value: _T) -> None:
    """Resolve ``fut`` unless it is done (cancelled, timed out) already."""
    if not fut.done():
        fut.set_result(value)


def enum_name(value: object) -> str:
    """A MAVSDK enum's member name (``FlightMode.OFFBOARD`` -> ``"OFFBOARD"``)."""
    return str(getattr(value, "name", value))


async def call_async(
    loop: asyncio.AbstractEventLoop, fn: Callable[..., object], timeout_s: float, *args: object
) -> object:
    """``fn(*args, callback)`` (a MAVSDK ``*_async``), awaited: what the callback gave."""
    fut: asyncio.Future[object] = loop.create_future()

    def done(result: object, _ud: object) -> None:  # MAVSDK thread
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(set_if_pending, fut, result)

    fn(*args, done)
    try:
        return await asyncio.wait_for(fut, timeout_s)
    except TimeoutError:
        raise CommandFailed(f"{getattr(fn, '__name__', fn)}: no answer") from None


class MavsdkCommands:
    """The commands to one connected autopilot. ``alive()``: MAVSDK is not closed."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        action: Action,
        offboard: Offboard,
        timeout_s: float,
        alive: Callable[[], bool],
    ) -> None:
        from mavsdk.plugins.action import ActionResult
        from mavsdk.plugins.offboard import OffboardResult

        self.loop = loop
        self.action = action
        self.offboard = offboard
        self.timeout_s = timeout_s
        self.alive = alive
        self._action_ok = ActionResult.SUCCESS
        self._offboard_ok = OffboardResult.SUCCESS

    async def call(self, fn: Callable[..., object], *args: object) -> object:
        """:func:`call_async` with this link's timeout, while MAVSDK is open."""
        if not self.alive():
            raise CommandFailed("no autopilot link")
        return await call_async(self.loop, fn, self.timeout_s, *args)

    async def _command(self, name: str, fn: Callable[..., object], success: object) -> None:
        result = await self.call(fn)
        if result != success:
            raise CommandFailed(f"{name}: {enum_name(result)}")

    async def arm(self) -> None:
        await self._command("arm", self.action.arm_async, self._action_ok)

    async def disarm(self) -> None:
        await self._command("disarm", self.action.disarm_async, self._action_ok)

    async def kill(self) -> None:
        await self._command("kill", self.action.kill_async, self._action_ok)

    async def hold(self) -> None:
        await self._command("hold", self.action.hold_async, self._action_ok)

    async def land(self) -> None:
        await self._command("land", self.action.land_async, self._action_ok)

    async def offboard_start(self) -> None:
        await self._command("offboard start", self.offboard.start_async, self._offboard_ok)

    async def offboard_stop(self) -> None:
        """Stop MAVSDK's setpoint re-sending and ask PX4 for Hold."""
        await self._command("offboard stop", self.offboard.stop_async, self._offboard_ok)

    def hold_blocking(self) -> str:
        """Stop offboard (MAVSDK stops re-sending, PX4 gets Hold); else Hold; else Land.

        Blocking: call from a thread of its own, never from the loop or a MAVSDK callback.
        Returns what succeeded (``"offboard_stop"``, ``"hold"``, ``"land"``) or raises
        :class:`CommandFailed`.
        """
        errors = []
        try:
            self.offboard.stop()
            return "offboard_stop"
        except Exception as exc:
            errors.append(f"offboard stop: {exc}")
        for name, call in (("hold", self.action.hold), ("land", self.action.land)):
            try:
                call()
                return name
            except Exception as exc:
                errors.append(f"{name}: {exc}")
        raise CommandFailed("; ".join(errors))
