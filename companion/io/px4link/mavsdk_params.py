"""PX4's version and parameters over MAVLink, for a link that carries no parameters (PX4's
Zenoh bridge: :class:`companion.io.px4link.zenoh_link.ZenohLink`).

A MAVSDK ``System`` of its own on ``[mavlink] url``, used only for AUTOPILOT_VERSION and
the parameter protocol (:func:`companion.io.px4_setup.check_px4`): no telemetry is
subscribed, no message rate requested, no setpoint sent. MAVSDK's threading rules are the
package's (:mod:`companion.io.px4link`): discovery through ``first_autopilot_async``, the
blocking reads in an executor.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import TYPE_CHECKING

from companion.io.px4link.mavsdk_commands import set_if_pending
from companion.io.px4link.protocol import CommandFailed
from companion.osthreads import name_new_threads, thread_ids
from companion.px4_params import Finding, Px4Context

if TYPE_CHECKING:
    from mavsdk import Mavsdk, System
    from mavsdk.plugins.mavlink_direct import MavlinkDirect

log = logging.getLogger(__name__)


class MavlinkParams:
    """PX4's version and parameters over MAVLink (module docstring)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._sdk: Mavsdk | None = None
        self._system: System | None = None
        self._direct: MavlinkDirect | None = None
        self.version: tuple[int, int, int] | None = None

    @property
    def connected(self) -> bool:
        return self._system is not None

    async def connect(self, timeout_s: float) -> bool:
        """Find the autopilot on :attr:`url` and read its version; ``False`` when none
        answered within ``timeout_s``."""
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.info import Info

        loop = asyncio.get_running_loop()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        before = thread_ids()
        sdk = self._sdk = Mavsdk(cfg)
        sdk.add_any_connection(self.url)
        name_new_threads(before, "mavsdk")
        fut: asyncio.Future[System | None] = loop.create_future()

        def found(system: System | None) -> None:  # MAVSDK thread
            loop.call_soon_threadsafe(set_if_pending, fut, system)

        handle = sdk.first_autopilot_async(timeout_s, found)
        try:
            system = await asyncio.wait_for(fut, timeout_s + 1.0)
        except TimeoutError:
            system = None
        finally:
            with contextlib.suppress(Exception):
                sdk.cancel_first_autopilot(handle)
        if system is None:
            return False
        self._system = system
        info = Info(system)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            try:
                v = await loop.run_in_executor(None, info.get_version)
                if v.flight_sw_major or v.flight_sw_minor:
                    self.version = (
                        int(v.flight_sw_major),
                        int(v.flight_sw_minor),
                        int(v.flight_sw_patch),
                    )
                    break
            except Exception as exc:  # not received yet
                log.debug("get_version: %s", exc)
            await asyncio.sleep(0.1)
        return True

    def read(self, ctx: Px4Context) -> list[Finding]:
        """The parameter check (blocks: an executor, never the loop)."""
        from mavsdk.plugins.param import Param

        from companion.io.px4_setup import check_px4

        if self._system is None and self._sdk is not None:  # late: look once more
            with contextlib.suppress(Exception):
                self._system = self._sdk.first_autopilot(3.0)
        if self._system is None:
            raise CommandFailed(f"PX4 parameters: no autopilot answered on {self.url}")
        return check_px4(Param(self._system), ctx)

    def send_ekf_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN over MAVLink too (PX4's receiver turns it into the same
        ``vehicle_command`` EKF2 reads); ``False`` without a MAVLink autopilot."""
        system = self._system
        if system is None:
            return False
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        from companion.io.px4link.mavsdk_send import mavlink_message

        if self._direct is None:
            self._direct = MavlinkDirect(system)
        target = int(system.get_system_id())
        msg = mavlink_message(
            "SET_GPS_GLOBAL_ORIGIN",
            target,
            0,
            {
                "target_system": target,
                "latitude": round(lat_deg * 1e7),
                "longitude": round(lon_deg * 1e7),
                "altitude": round(alt_m * 1e3),
                "time_usec": 0,
            },
        )
        try:
            self._direct.send_message(msg)
        except Exception as exc:
            log.warning("SET_GPS_GLOBAL_ORIGIN not sent over MAVLink: %s", exc)
            return False
        return True

    def close(self) -> None:
        sdk, self._sdk, self._system, self._direct = self._sdk, None, None, None
        if sdk is not None:
            with contextlib.suppress(Exception):
                sdk.destroy()
