"""``sim.autopilot``: a PX4-like MAVLink vehicle for MAVSDK (issue "MAVLink shim").

``Autopilot`` (the real-time runner) and ``AutopilotConfig`` are imported lazily, so the
inner-loop modules of this package (``mixer``, ``rate_control``) load without pymavlink.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Autopilot", "AutopilotConfig", "load_autopilot_config"]


def __getattr__(name: str) -> Any:
    if name == "Autopilot":
        from sim.autopilot.runner import Autopilot

        return Autopilot
    if name in ("AutopilotConfig", "load_autopilot_config"):
        from sim.autopilot import settings

        return getattr(settings, name)
    raise AttributeError(name)
