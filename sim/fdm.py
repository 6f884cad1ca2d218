"""JSBSim flight-dynamics model of the Quadro-XL class quadrotor (issue "Simulator" item 2).

*Just over ~600 lines:* the aircraft XML it generates and the unit and frame conversions
at its boundary share JSBSim's structural frame and units, which stay inside this module.

:class:`JsbsimModel` implements :class:`sim.vehicle.PhysicsModel`: SI units, world ENU and
body FLU at its boundary (conversions through :mod:`companion.frames`); JSBSim's feet,
pounds, slugs, NED and FRD stay inside this module.

The aircraft XML is generated at construction from the templates in
``sim/models/quadro_xl/`` and the :class:`sim.vehicle.TrueVehicle` (mass, inertia, CG,
rotor positions and spins from the vehicle config's ``[[motors]]`` table, ``c_T``, ``c_Q``,
motor time constant, drag), written to a temporary directory, loaded, and deleted.

Model (sources and assumptions):

* Rigid body, 6 DoF, integrated by JSBSim at ``physics_dt_s`` (default 2.5 ms, 400 Hz).
  Integrators (``_INTEGRATORS``): Adams-Bashforth 2 for rates and attitude, AB3 for
  position; against RK4 at the same step the error is below 1e-4 rad/s after 0.5 s of a
  rolling manoeuvre (JSBSim's default rectangular Euler for the rotation is 40x worse).
* Rotor ``i``: speed ``w_i`` follows its command with first-order lag
  ``tau w' = w_cmd - w`` (``TrueVehicle.motor_time_constant_s``), discretised exactly for a
  command held over one physics step; thrust ``k_i c_T w_i^2`` along body +z (FLU) at the
  rotor hub (z = 0 of the geometric frame), reaction torque ``k_i c_Q w_i^2`` about body z
  with the sign of docs/paper.md eq. (3) (``Motor.yaw_sign``), ``k_i`` the motor efficiency.
  JSBSim runs FGPropagate first in each frame, so the forces computed in a frame belong to
  the state at its end: they use the rotor speed at the end of the physics step. Rotor
  commands are clipped to ``[0, rotor_speed_max_rad_s]`` (no idle speed here: the ESC map
  of :mod:`sim.autopilot.mixer` keeps armed motors at ``rotor_speed_min_rad_s``).
* Drag: ``-D v_air`` in body axes with ``D = diag(body_drag) + 4 rotor_drag diag(1, 1, 0)``
  (TrueVehicle), at the geometric centre; ``v_air`` is relative to the wind.
* Ground: four STRUCTURE contacts (the skids, :class:`Skids`), linear spring and damper,
  Coulomb friction. The world ENU origin is on the ground: ``z = 0`` is the terrain.
* Planet: a sphere of the WGS84 equatorial radius, not rotating, with surface gravity
  exactly :data:`companion.config.GRAVITY_M_S2` and no J2; the world ENU frame is its
  tangent plane at latitude 0, longitude 0. Over a flight area of ``L`` metres the local
  vertical turns by ``L / 6378 km`` (1.6e-7 rad per metre), and gravity falls as ``1/r^2``
  (3.1e-6 m/s^2 per metre of height); both are ignored.
* ``p_enu_m`` is the position of the **centre of gravity**, ``a_enu_m_s2`` JSBSim's
  inertial acceleration of the CG, both as computed at the start of the last physics step.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from string import Template
from typing import Any

import jsbsim
import numpy as np

from companion.config import GRAVITY_M_S2
from companion.frames import (
    R_enu_flu_from_R_ned_frd,
    R_from_euler_zyx,
    R_ned_frd_from_R_enu_flu,
    Vec3,
    enu_to_ned,
    euler_zyx_from_R,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    orthonormalize,
)
from companion.types import ImuSample, RotorCommand, VehicleState
from sim.vehicle import TrueVehicle

# --- units -----------------------------------------------------------------------------

FT_M = 0.3048  # metres per foot (exact)
IN_M = 0.0254  # metres per inch (exact)
LBF_N = 4.4482216152605  # newtons per pound-force (exact)
LB_KG = 0.45359237  # kilograms per pound (exact)
SLUG_KG = LBF_N / FT_M  # kilograms per slug
LBF_FT_N_M = LBF_N * FT_M  # newton metres per lbf*ft

#: Planet radius (WGS84 semi-major axis) and GM giving exactly GRAVITY_M_S2 at the surface.
PLANET_RADIUS_FT = 20925646.32546
PLANET_GM_FT3_S2 = (GRAVITY_M_S2 / FT_M) * PLANET_RADIUS_FT**2

MODEL_DIR = Path(__file__).resolve().parent / "models" / "quadro_xl"

#: JSBSim integrator choices (``simulation/integrator/...``): 0 none, 1 rectangular Euler,
#: 2 trapezoidal, 3 Adams-Bashforth 2, 4 AB3, 5 AB4. JSBSim's defaults are Euler for the
#: rotational rate and the attitude; AB2 for both cut the error against the RK4 ideal model
#: from 3.8e-3 to 9e-5 rad/s and from 3.4e-3 to 3e-6 rad after a 0.5 s roll, at no cost.
_INTEGRATORS = {
    "simulation/integrator/rate/rotational": 3,
    "simulation/integrator/rate/translational": 3,
    "simulation/integrator/position/rotational": 3,
    "simulation/integrator/position/translational": 4,
}

#: Tangent frame at latitude 0, longitude 0: ``v_ecef = _C_ECEF_NED0 @ v_ned0``
#: (north = ECEF +z, east = ECEF +y, down = ECEF -x).
_C_ECEF_NED0 = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


class _QuietLogger(jsbsim.FGLogger):
    """Drops every JSBSim log record (docs/facts.md: set once per thread)."""

    def set_level(self, level: Any) -> None:
        pass

    def file_location(self, filename: str, line: int) -> None:
        pass

    def message(self, message: str) -> None:
        pass

    def format(self, format: Any) -> None:
        pass

    def flush(self) -> None:
        pass


_QUIET = _QuietLogger()


@dataclass(frozen=True, slots=True)
class Skids:
    """Landing-gear geometry and contact law (assumed: the paper gives none).

    Two skids at ``y = +-half_track_m`` with contact points at ``x = +-half_length_m``,
    ``drop_m`` below the rotor plane (body FLU, from the geometric centre). Per contact: a
    linear spring (``spring_N_m``) and damper (``damping_N_s_m``); with the defaults the
    1.588 kg vehicle sinks 3.9 mm, and the heave mode (50 rad/s) is critically damped.
    """

    half_length_m: float = 0.15
    half_track_m: float = 0.15
    drop_m: float = 0.15
    spring_N_m: float = 1000.0
    damping_N_s_m: float = 40.0
    static_friction: float = 0.8
    dynamic_friction: float = 0.5

    def points_flu_m(self) -> list[tuple[str, np.ndarray]]:
        L, W, D = self.half_length_m, self.half_track_m, self.drop_m
        return [
            ("skid_left_front", np.array([L, W, -D])),
            ("skid_left_back", np.array([-L, W, -D])),
            ("skid_right_front", np.array([L, -W, -D])),
            ("skid_right_back", np.array([-L, -W, -D])),
        ]


@dataclass(frozen=True, slots=True)
class ContactInfo:
    """One skid contact point: where it is (body FLU from the geometric centre) and its load."""

    name: str
    position_flu_m: np.ndarray
    in_contact: bool
    compression_m: float


def _flu_to_structural_m(p_flu_m: np.ndarray) -> np.ndarray:
    """Body FLU (m, from the geometric centre) to JSBSim's structural frame (x aft, y right,
    z up; m, origin at the geometric centre)."""
    return np.array([-p_flu_m[0], -p_flu_m[1], p_flu_m[2]])


def _fmt(x: float) -> str:
    return repr(float(x))


def _load_fragments() -> dict[str, str]:
    text = (MODEL_DIR / "fragments.template.xml").read_text()
    parts: dict[str, str] = {}
    for chunk in text.split("<!-- @@")[1:]:
        name, body = chunk.split("@@ -->", 1)
        parts[name] = body.strip("\n")
    return parts


def build_aircraft_xml(vehicle: TrueVehicle, physics_dt_s: float, skids: Skids) -> str:
    """The JSBSim aircraft definition of ``vehicle`` (templates in ``sim/models/quadro_xl``)."""
    nom = vehicle.nominal
    frag = _load_fragments()
    tau = vehicle.motor_time_constant_s
    alpha = 1.0 if tau <= 0.0 else 1.0 - math.exp(-physics_dt_s / tau)
    cg_str = _flu_to_structural_m(np.asarray(vehicle.cg_offset_flu_m, dtype=float))
    c_T_lbf = nom.c_T_N_s2 / LBF_N
    c_Q_lbf_ft = nom.c_Q_N_m_s2 / LBF_FT_N_M
    props, channels, reactions = [], [], []
    for motor in nom.motors:
        pos = _flu_to_structural_m(np.array([motor.x_flu_m, motor.y_flu_m, 0.0]))
        fields = {
            "N": str(motor.number),
            "LAG_ALPHA": _fmt(alpha),
            "C_T_LBF_S2": _fmt(c_T_lbf),
            "C_Q_LBFFT_S2": _fmt(c_Q_lbf_ft),
            "X_M": _fmt(pos[0]),
            "Y_M": _fmt(pos[1]),
            "Z_M": _fmt(pos[2]),
            "SPIN": motor.spin,
            # Motor.yaw_sign is about FLU z (up); JSBSim's body z points down.
            "TORQUE_DIR_Z": _fmt(-motor.yaw_sign),
        }
        props.append(Template(frag["PROPERTIES"]).substitute(fields))
        channels.append(Template(frag["CHANNEL"]).substitute(fields))
        reactions.append(Template(frag["REACTIONS"]).substitute(fields))
    contacts = []
    for name, p_flu in skids.points_flu_m():
        pos = _flu_to_structural_m(p_flu)
        contacts.append(
            Template(frag["CONTACT"]).substitute(
                NAME=name,
                X_M=_fmt(pos[0]),
                Y_M=_fmt(pos[1]),
                Z_M=_fmt(pos[2]),
                STATIC_FRICTION=_fmt(skids.static_friction),
                DYNAMIC_FRICTION=_fmt(skids.dynamic_friction),
                SPRING_N_M=_fmt(skids.spring_N_m),
                DAMPING_N_S_M=_fmt(skids.damping_N_s_m),
            )
        )
    body_drag = np.asarray(vehicle.body_drag_N_s_m, dtype=float)
    drag_N_s_m = body_drag + 4.0 * vehicle.rotor_drag_N_s_m * np.array([1.0, 1.0, 0.0])
    drag_lbf_per_fps = drag_N_s_m * FT_M / LBF_N
    inertia = np.asarray(vehicle.inertia_kg_m2, dtype=float)
    main = Template((MODEL_DIR / "quadro_xl.template.xml").read_text())
    return main.substitute(
        PLANET_RADIUS_FT=_fmt(PLANET_RADIUS_FT),
        PLANET_GM_FT3_S2=_fmt(PLANET_GM_FT3_S2),
        SPAN_M=_fmt(2.0 * nom.arm_length_m),
        CG_X_M=_fmt(cg_str[0]),
        CG_Y_M=_fmt(cg_str[1]),
        CG_Z_M=_fmt(cg_str[2]),
        IXX_KG_M2=_fmt(inertia[0]),
        IYY_KG_M2=_fmt(inertia[1]),
        IZZ_KG_M2=_fmt(inertia[2]),
        EMPTY_WEIGHT_LBS=_fmt(vehicle.mass_kg / LB_KG),
        CONTACTS="\n".join(contacts),
        ROTOR_PROPERTIES="\n".join(props),
        ROTOR_CHANNELS="\n".join(channels),
        ROTOR_REACTIONS="\n".join(reactions),
        DRAG_X_LBF_PER_FPS=_fmt(drag_lbf_per_fps[0]),
        DRAG_Y_LBF_PER_FPS=_fmt(drag_lbf_per_fps[1]),
        DRAG_Z_LBF_PER_FPS=_fmt(drag_lbf_per_fps[2]),
    )


class JsbsimModel:
    """The Quadro-XL in JSBSim, behind the :class:`sim.vehicle.PhysicsModel` interface.

    ``step(command, dt_s)`` holds the rotor speed commands (rad/s, motor numbering of the
    vehicle config) for ``dt_s``, a whole number of physics steps. Disturbances are set
    with :meth:`set_wind_enu_m_s`, :meth:`set_external_force_enu_N`, :meth:`set_payload`
    and :meth:`set_motor_efficiency` (see :mod:`sim.disturbances`).
    """

    N_PAYLOAD_SLOTS = 2

    def __init__(
        self,
        vehicle: TrueVehicle,
        state: VehicleState | None = None,
        *,
        physics_dt_s: float = 0.0025,
        skids: Skids | None = None,
    ) -> None:
        if not (1e-4 <= physics_dt_s <= 1.0 / 400.0 + 1e-12):
            raise ValueError(
                f"physics_dt_s = {physics_dt_s} s; the physics must run at 400 Hz or faster "
                "(1e-4 <= physics_dt_s <= 0.0025 s)"
            )
        self.vehicle = vehicle
        self.skids = skids or Skids()
        self.physics_dt_s = float(physics_dt_s)
        nom = vehicle.nominal
        self._n_motors = len(nom.motors)
        self._w_max = float(nom.rotor_speed_max_rad_s)
        self._cg0_flu_m = np.asarray(vehicle.cg_offset_flu_m, dtype=float).copy()
        self._mass0_kg = float(vehicle.mass_kg)
        self._payload_kg = np.zeros(self.N_PAYLOAD_SLOTS)
        self._payload_flu_m = np.zeros((self.N_PAYLOAD_SLOTS, 3))
        self._wind_enu_m_s = np.zeros(3)
        self._force_enu_N = np.zeros(3)
        self._efficiency = np.ones(self._n_motors)
        self._thrust_scale = float(vehicle.thrust_scale)
        self._supply = 1.0
        efficiency = np.asarray(vehicle.motor_efficiency, dtype=float)
        if efficiency.shape != (self._n_motors,):
            raise ValueError(f"motor_efficiency {efficiency!r} must have {self._n_motors} entries")

        jsbsim.set_logger(_QUIET)
        xml = build_aircraft_xml(vehicle, self.physics_dt_s, self.skids)
        with tempfile.TemporaryDirectory(prefix="quadro_xl_jsbsim_") as root:
            aircraft_dir = Path(root) / "aircraft" / "quadro_xl"
            aircraft_dir.mkdir(parents=True)
            (aircraft_dir / "quadro_xl.xml").write_text(xml)
            fdm = jsbsim.FGFDMExec(root, None)
            fdm.set_debug_level(0)
            fdm.disable_output()
            fdm.set_dt(self.physics_dt_s)  # docs/facts.md: before load_model()
            if not fdm.load_model("quadro_xl"):
                raise RuntimeError("JSBSim failed to load the generated quadro_xl model")
        self._fdm = fdm
        for name, value in _INTEGRATORS.items():
            fdm[name] = value
        pm = fdm.get_property_manager()

        def node(path: str) -> Any:
            n = pm.get_node(path)
            if n is None:
                raise RuntimeError(f"JSBSim property {path} is missing from the model")
            return n

        numbers = [m.number for m in nom.motors]
        self._cmd = [node(f"fcs/rotor{k}/cmd-rad_sec") for k in numbers]
        self._speed = [node(f"fcs/rotor{k}/speed-rad_sec") for k in numbers]
        self._speed_prev = [node(f"fcs/rotor{k}/speed-prev-rad_sec") for k in numbers]
        self._eff = [node(f"fcs/rotor{k}/efficiency") for k in numbers]
        self._ecef = [node(f"position/ecef-{c}-ft") for c in "xyz"]
        self._v_ned = [node(f"velocities/v-{c}-fps") for c in ("north", "east", "down")]
        self._pqr = [node(f"velocities/{c}-rad_sec") for c in "pqr"]
        self._euler = [node(f"attitude/{c}-rad") for c in ("phi", "theta", "psi")]
        self._acc_i = [node(f"accelerations/{c}idot-ft_sec2") for c in "uvw"]
        self._weight = [node(f"forces/fb{c}-weight-lbs") for c in "xyz"]
        self._mass = node("inertia/mass-slugs")
        self._wind = [node(f"atmosphere/wind-{c}-fps") for c in ("north", "east", "down")]
        self._push = [node(f"external_reactions/push/{c}") for c in "xyz"]
        self._push_loc = [node(f"external_reactions/push/location-{c}-in") for c in "xyz"]
        self._pm_weight = [
            node(f"inertia/pointmass-weight-lbs[{i}]") for i in range(self.N_PAYLOAD_SLOTS)
        ]
        self._pm_loc = [
            [node(f"inertia/pointmass-location-{c}-inches[{i}]") for c in "XYZ"]
            for i in range(self.N_PAYLOAD_SLOTS)
        ]
        self._contact_points = self.skids.points_flu_m()
        self._wow = [node(f"contact/unit[{i}]/WOW") for i in range(len(self._contact_points))]
        self._compression = [
            node(f"contact/unit[{i}]/compression-ft") for i in range(len(self._contact_points))
        ]
        self._ic = {
            name: node(f"ic/{name}")
            for name in (
                "terrain-elevation-ft",
                "lat-gc-rad",
                "long-gc-rad",
                "h-sl-ft",
                "phi-rad",
                "theta-rad",
                "psi-true-rad",
                "vn-fps",
                "ve-fps",
                "vd-fps",
                "p-rad_sec",
                "q-rad_sec",
                "r-rad_sec",
            )
        }
        self._run = fdm.run
        self._t0_s = 0.0
        self._steps = 0
        self._cached_state: VehicleState | None = None
        for i, k in enumerate(efficiency):
            self.set_motor_efficiency(i + 1, float(k))
        self.reset(state if state is not None else self.resting_state())

    # --- geometry helpers ----------------------------------------------------------------

    @property
    def mass_kg(self) -> float:
        """Current total mass (vehicle plus payloads), kg."""
        return self._mass0_kg + float(self._payload_kg.sum())

    @property
    def cg_flu_m(self) -> np.ndarray:
        """Current centre of gravity, body FLU from the geometric centre, m."""
        m = self._payload_kg
        return np.asarray(
            (self._mass0_kg * self._cg0_flu_m + m @ self._payload_flu_m) / self.mass_kg,
            dtype=float,
        )

    def rest_height_m(self) -> float:
        """Height of the CG above the ground when the vehicle sits level on its skids."""
        static_sink_m = (
            self.mass_kg * GRAVITY_M_S2 / (len(self._contact_points) * self.skids.spring_N_m)
        )
        return float(self.skids.drop_m + self.cg_flu_m[2] - static_sink_m)

    def resting_state(
        self, x_m: float = 0.0, y_m: float = 0.0, yaw_enu_rad: float = 0.0, t_s: float = 0.0
    ) -> VehicleState:
        """Level, at rest on the skids at ``(x_m, y_m)``, heading ``yaw_enu_rad``."""
        return VehicleState(
            t_s=t_s,
            p_enu_m=np.array([x_m, y_m, self.rest_height_m()]),
            v_enu_m_s=np.zeros(3),
            R_enu_flu=R_from_euler_zyx(0.0, 0.0, yaw_enu_rad),
            omega_flu_rad_s=np.zeros(3),
        )

    # --- PhysicsModel ----------------------------------------------------------------------

    def reset(self, state: VehicleState, rotor_speeds_rad_s: np.ndarray | None = None) -> None:
        """Start from ``state`` with the rotors at ``rotor_speeds_rad_s`` (default: stopped).

        Wind, external force, payloads and motor efficiencies are kept.
        """
        if not state.is_finite():
            raise ValueError(f"non-finite state {state!r}")
        rotors = (
            np.zeros(self._n_motors)
            if rotor_speeds_rad_s is None
            else np.clip(np.asarray(rotor_speeds_rad_s, dtype=float), 0.0, self._w_max)
        )
        if rotors.shape != (self._n_motors,) or not np.all(np.isfinite(rotors)):
            raise ValueError(f"rotor_speeds_rad_s {rotor_speeds_rad_s!r}: need {self._n_motors}")
        R_enu_flu = orthonormalize(state.R_enu_flu)
        # position: world ENU -> tangent NED -> ECEF of the spherical planet
        p_ecef_ft = _C_ECEF_NED0 @ enu_to_ned(state.p_enu_m) / FT_M
        p_ecef_ft[0] += PLANET_RADIUS_FT
        ic = self._ic
        ic["terrain-elevation-ft"].set_double_value(0.0)
        ic["lat-gc-rad"].set_double_value(
            math.atan2(p_ecef_ft[2], math.hypot(p_ecef_ft[0], p_ecef_ft[1]))
        )
        ic["long-gc-rad"].set_double_value(math.atan2(p_ecef_ft[1], p_ecef_ft[0]))
        ic["h-sl-ft"].set_double_value(float(np.linalg.norm(p_ecef_ft)) - PLANET_RADIUS_FT)
        roll, pitch, yaw = euler_zyx_from_R(R_ned_frd_from_R_enu_flu(R_enu_flu))
        ic["phi-rad"].set_double_value(roll)
        ic["theta-rad"].set_double_value(pitch)
        ic["psi-true-rad"].set_double_value(yaw)
        v_ned_fps = enu_to_ned(state.v_enu_m_s) / FT_M
        ic["vn-fps"].set_double_value(float(v_ned_fps[0]))
        ic["ve-fps"].set_double_value(float(v_ned_fps[1]))
        ic["vd-fps"].set_double_value(float(v_ned_fps[2]))
        pqr = flu_to_frd(state.omega_flu_rad_s)
        ic["p-rad_sec"].set_double_value(float(pqr[0]))
        ic["q-rad_sec"].set_double_value(float(pqr[1]))
        ic["r-rad_sec"].set_double_value(float(pqr[2]))
        self._set_rotors(rotors)
        if not self._fdm.run_ic():
            raise RuntimeError("JSBSim run_ic() failed")
        self._set_rotors(rotors)
        self._apply_environment()
        self._t0_s = float(state.t_s)
        self._steps = 0
        self._cached_state = None

    def _set_rotors(self, rotors: np.ndarray) -> None:
        for i, w in enumerate(rotors):
            value = float(w)
            self._cmd[i].set_double_value(value)
            self._speed[i].set_double_value(value)
            self._speed_prev[i].set_double_value(value)

    def _apply_environment(self) -> None:
        self.set_wind_enu_m_s(self._wind_enu_m_s)
        self.set_external_force_enu_N(self._force_enu_N)
        for i in range(self.N_PAYLOAD_SLOTS):
            self.set_payload(self._payload_kg[i], self._payload_flu_m[i], slot=i)
        for i, k in enumerate(self._efficiency):
            self._eff[i].set_double_value(float(k) * self._thrust_scale * self._supply)

    def step(self, command: RotorCommand, dt_s: float) -> VehicleState:
        """Hold ``command`` (rad/s, clipped to ``[0, w_max]``) for ``dt_s`` (a multiple of
        ``physics_dt_s``) and return the new state."""
        w = np.asarray(command.omega_rad_s, dtype=float)
        if w.shape != (self._n_motors,) or not np.all(np.isfinite(w)):
            raise ValueError(f"rotor command {command.omega_rad_s!r}: need {self._n_motors} finite")
        n_float = dt_s / self.physics_dt_s
        n = round(n_float)
        if n < 1 or abs(n_float - n) > 1e-6 * n:
            raise ValueError(
                f"dt_s = {dt_s} s is not a whole number of physics steps of {self.physics_dt_s} s"
            )
        hi = self._w_max
        for node, value in zip(self._cmd, w.tolist(), strict=True):
            node.set_double_value(0.0 if value < 0.0 else (hi if value > hi else value))
        run = self._run
        for _ in range(n):
            if not run():
                raise RuntimeError("JSBSim run() failed")
        self._steps += n
        self._cached_state = None
        return self.state

    @property
    def t_s(self) -> float:
        return self._t0_s + self._steps * self.physics_dt_s

    def _R_enu_flu(self) -> np.ndarray:
        """Attitude from JSBSim's Euler angles (NED/FRD, z-y-x), converted to ENU/FLU."""
        e = self._euler
        return R_enu_flu_from_R_ned_frd(
            _dcm_from_euler_zyx(
                e[0].get_double_value(), e[1].get_double_value(), e[2].get_double_value()
            )
        )

    def _a_enu_m_s2(self) -> np.ndarray:
        # JSBSim's accelerations/{u,v,w}idot are the inertial acceleration in ECI axes,
        # which here (a planet that does not rotate) are the ECEF axes: x up, y east, z north.
        a = self._acc_i
        return np.array(
            [
                a[1].get_double_value() * FT_M,
                a[2].get_double_value() * FT_M,
                a[0].get_double_value() * FT_M,
            ]
        )

    @property
    def state(self) -> VehicleState:
        if self._cached_state is not None:
            return self._cached_state
        ecef, v, pqr = self._ecef, self._v_ned, self._pqr
        # tangent plane at (0, 0): north = ECEF z, east = ECEF y, up = ECEF x - radius
        p_enu_m = np.array(
            [
                ecef[1].get_double_value() * FT_M,
                ecef[2].get_double_value() * FT_M,
                (ecef[0].get_double_value() - PLANET_RADIUS_FT) * FT_M,
            ]
        )
        v_enu_m_s = ned_to_enu(
            np.array(
                [
                    v[0].get_double_value() * FT_M,
                    v[1].get_double_value() * FT_M,
                    v[2].get_double_value() * FT_M,
                ]
            )
        )
        omega_flu = frd_to_flu(
            np.array(
                [pqr[0].get_double_value(), pqr[1].get_double_value(), pqr[2].get_double_value()]
            )
        )
        self._cached_state = VehicleState(
            t_s=self.t_s,
            p_enu_m=p_enu_m,
            v_enu_m_s=v_enu_m_s,
            R_enu_flu=self._R_enu_flu(),
            omega_flu_rad_s=omega_flu,
            a_enu_m_s2=self._a_enu_m_s2(),
        )
        return self._cached_state

    def imu(self) -> ImuSample:
        """Noise-free gyro and specific force ``R^T a - g_body`` (accelerometer at the CG),
        body FLU; ``g_body`` is JSBSim's gravity at the vehicle (weight over mass)."""
        s = self.state
        m_slug = self._mass.get_double_value()
        g_frd_m_s2 = np.array([n.get_double_value() for n in self._weight]) * (FT_M / m_slug)
        f_flu_m_s2 = s.R_enu_flu.T @ s.a_enu_m_s2 - frd_to_flu(g_frd_m_s2)
        return ImuSample(t_s=s.t_s, omega_flu_rad_s=s.omega_flu_rad_s.copy(), f_flu_m_s2=f_flu_m_s2)

    @property
    def rotor_speeds_rad_s(self) -> np.ndarray:
        """Actual (lagged) rotor speeds at the end of the last physics step, rad/s."""
        return np.array([n.get_double_value() for n in self._speed])

    # --- ground contact ------------------------------------------------------------------

    @property
    def on_ground(self) -> bool:
        """True while any skid contact touches the ground."""
        return any(n.get_double_value() > 0.5 for n in self._wow)

    @property
    def contacts(self) -> tuple[ContactInfo, ...]:
        return tuple(
            ContactInfo(
                name=name,
                position_flu_m=p.copy(),
                in_contact=wow.get_double_value() > 0.5,
                compression_m=comp.get_double_value() * FT_M,
            )
            for (name, p), wow, comp in zip(
                self._contact_points, self._wow, self._compression, strict=True
            )
        )

    # --- disturbances ----------------------------------------------------------------------

    def set_wind_enu_m_s(self, wind_enu_m_s: Vec3) -> None:
        """Air velocity over the ground, world ENU, m/s (acts through the drag terms only)."""
        w = _finite_vec3(wind_enu_m_s, "wind_enu_m_s")
        self._wind_enu_m_s = w
        for node, value in zip(self._wind, enu_to_ned(w) / FT_M, strict=True):
            node.set_double_value(float(value))

    def set_external_force_enu_N(self, force_enu_N: Vec3) -> None:
        """External force at the centre of gravity, world ENU, N (held until changed)."""
        f = _finite_vec3(force_enu_N, "force_enu_N")
        self._force_enu_N = f
        for node, value in zip(self._push, enu_to_ned(f) / LBF_N, strict=True):
            node.set_double_value(float(value))

    def set_payload(self, mass_kg: float, position_flu_m: Vec3, *, slot: int = 0) -> None:
        """Attach a point mass (kg) at ``position_flu_m`` (body FLU from the geometric centre);
        ``mass_kg = 0`` removes it. Mass, CG and inertia change at once."""
        if not 0 <= slot < self.N_PAYLOAD_SLOTS:
            raise ValueError(f"payload slot {slot} not in 0..{self.N_PAYLOAD_SLOTS - 1}")
        if not (math.isfinite(mass_kg) and 0.0 <= mass_kg <= 10.0 * self._mass0_kg):
            raise ValueError(f"payload mass_kg = {mass_kg} must be in [0, 10 x vehicle mass]")
        p = _finite_vec3(position_flu_m, "position_flu_m")
        if float(np.max(np.abs(p))) > 5.0:
            raise ValueError(f"payload position {p!r} m is more than 5 m from the centre")
        self._payload_kg[slot] = float(mass_kg)
        self._payload_flu_m[slot] = p
        self._pm_weight[slot].set_double_value(float(mass_kg) / LB_KG)
        for node, value in zip(self._pm_loc[slot], _flu_to_structural_m(p) / IN_M, strict=True):
            node.set_double_value(float(value))
        # keep the push acting at the (new) centre of gravity
        for node, value in zip(
            self._push_loc, _flu_to_structural_m(self.cg_flu_m) / IN_M, strict=True
        ):
            node.set_double_value(float(value))

    def set_motor_efficiency(self, motor_number: int, efficiency: float) -> None:
        """Scale motor ``motor_number``'s (1-based, config numbering) thrust and reaction
        torque by ``efficiency`` in [0, 1] (a weak motor or damaged propeller)."""
        if not 1 <= motor_number <= self._n_motors:
            raise ValueError(f"motor_number {motor_number} not in 1..{self._n_motors}")
        if not (math.isfinite(efficiency) and 0.0 <= efficiency <= 1.0):
            raise ValueError(f"motor efficiency {efficiency} must be in [0, 1]")
        self._efficiency[motor_number - 1] = efficiency
        self._eff[motor_number - 1].set_double_value(
            float(efficiency) * self._thrust_scale * self._supply
        )

    def set_supply_scale(self, scale: float) -> None:
        if not (math.isfinite(scale) and 0.0 < scale <= 1.5):
            raise ValueError(f"supply scale {scale} must be in (0, 1.5]")
        if scale == self._supply:
            return
        self._supply = float(scale)
        k = self._thrust_scale * self._supply
        for node, eff in zip(self._eff, self._efficiency, strict=True):
            node.set_double_value(float(eff) * k)

    @property
    def wind_enu_m_s(self) -> np.ndarray:
        return self._wind_enu_m_s.copy()

    @property
    def external_force_enu_N(self) -> np.ndarray:
        return self._force_enu_N.copy()

    @property
    def motor_efficiency(self) -> np.ndarray:
        return self._efficiency.copy()


def _dcm_from_euler_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """``Rz(psi) Ry(theta) Rx(phi)`` written out: the same matrix as
    :func:`companion.frames.R_from_euler_zyx` (a test checks it), four times faster; used on
    every step to read JSBSim's attitude (body FRD to local NED)."""
    cr, sr = math.cos(phi), math.sin(phi)
    cp, sp = math.cos(theta), math.sin(theta)
    cy, sy = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _finite_vec3(v: Vec3, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {v!r} must be 3 finite numbers")
    return a.copy()
