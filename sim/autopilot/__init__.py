"""``sim.autopilot``: a PX4-like MAVLink vehicle for MAVSDK (issues "MAVLink shim", "Stock PX4").

It behaves as PX4 v1.15 does wherever the service depends on it; every rule, with the PX4
file and parameter it follows and the test that proves it, is in the fidelity table
``sim/autopilot/FIDELITY.md`` (what still differs is listed there too). The parts follow
PX4's own: :mod:`~sim.autopilot.mode_requirements` (commander ``ModeUtil``),
:mod:`~sim.autopilot.failsafe` (commander ``failsafe/``), the arming checks and the
commander state in :mod:`~sim.autopilot.vehicle`, telemetry in
:mod:`~sim.autopilot.telemetry`, MAVLink input in :mod:`~sim.autopilot.handlers`; with
``px4_version = "1.18"``, PX4's Zenoh bridge in :mod:`~sim.autopilot.zenoh_bridge`.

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
