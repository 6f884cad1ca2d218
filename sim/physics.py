"""The simulator's one physics factory: JSBSim (:mod:`sim.fdm`) or the ideal rigid body
(:mod:`sim.ideal`) behind :class:`sim.vehicle.PhysicsModel`. It lives apart from
:mod:`sim.vehicle`, which both models import, so that neither imports its factory back.
"""

from __future__ import annotations

from companion.types import VehicleState
from sim.vehicle import PhysicsModel, TrueVehicle

PHYSICS_MODELS = ("auto", "jsbsim", "ideal")


def make_physics(
    kind: str,
    true_vehicle: TrueVehicle,
    physics_dt_s: float,
    state: VehicleState | None = None,
    *,
    rest_at: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> PhysicsModel:
    """The physics model ``kind`` (``jsbsim``, ``ideal``, or ``auto``: JSBSim when it can be
    imported), starting from ``state``, or at rest on the ground at ``rest_at``
    (``x_m, y_m, yaw_enu_rad``). The one factory of the simulator: the real-time autopilot
    and the lockstep loop both use it."""
    if kind not in PHYSICS_MODELS:
        raise ValueError(f"unknown physics model {kind!r}; choose one of {PHYSICS_MODELS}")
    model: PhysicsModel
    if kind in ("auto", "jsbsim"):
        try:
            from sim.fdm import JsbsimModel
        except ImportError:
            if kind == "jsbsim":
                raise
        else:
            model = JsbsimModel(true_vehicle, state, physics_dt_s=physics_dt_s)
            if state is None:
                model.reset(model.resting_state(*rest_at))
            return model
    from sim.ideal import IdealModel

    model = IdealModel(true_vehicle, state, physics_dt_s=physics_dt_s)
    if state is None:
        model.reset(model.resting_state(*rest_at))
    return model


def physics_name(model: PhysicsModel) -> str:
    """``"jsbsim"`` or ``"ideal"``: which model ``make_physics`` gave."""
    return "jsbsim" if type(model).__name__ == "JsbsimModel" else "ideal"
