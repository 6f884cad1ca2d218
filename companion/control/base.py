"""The one interface every position+attitude controller implements.

A controller is pure: state, reference and time in, command out. It may keep internal
state (an observer integral, the previous reference for derivatives) that only
:meth:`Controller.step` changes and :meth:`Controller.reset` clears.
"""

from __future__ import annotations

from typing import Protocol

from companion.types import ControlOutput, Reference, VehicleState


class Controller(Protocol):
    name: str

    def reset(self) -> None:
        """Forget internal state (observer integral, derivative memory)."""

    def step(
        self, state: VehicleState, ref: Reference, t_s: float, *, on_ground: bool = False
    ) -> ControlOutput:
        """One control step at time ``t_s`` (s, monotonic).

        ``on_ground`` freezes integral action (the disturbance observer) while landed.
        """
        ...
