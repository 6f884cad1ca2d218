"""PX4's flight modes, their MAVLink encoding, and the commander rules the shim emulates.

Pure logic, no I/O: every function takes the time (monotonic seconds) as an argument, so
unit tests drive it with made-up clocks (``tests/unit/test_autopilot_rules.py``).

Sources (checked against PX4-Autopilot ``src/modules/commander`` and the PX4 user guide):

* ``px4_custom_mode.h``: HEARTBEAT ``custom_mode = (main << 16) | (sub << 24)``; main modes
  MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7; AUTO sub-modes
  READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6.
* ``Commander::handle_command`` (v1.14): MAV_CMD_DO_SET_MODE reads main mode from param2 and
  sub-mode from param3 when param1 has ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``; a mode that
  cannot run is answered ``MAV_RESULT_TEMPORARILY_REJECTED``, and so is a refused arm or disarm.
* ``HealthAndArmingChecks/checks/offboardCheck.cpp``: the offboard signal is a setpoint
  newer than ``COM_OF_LOSS_T`` (default 1.0 s); what happens when it is lost is
  :mod:`sim.autopilot.failsafe`'s, what each mode needs :mod:`sim.autopilot.mode_requirements`'.
* ``land_detector/MulticopterLandDetector.cpp``: three stages (ground contact, maybe
  landed, landed), each held for a third of ``LNDMC_TRIG_TIME`` (1 s); see :class:`LandDetector`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.frames import Mat3, Vec3

# --- PX4 custom mode encoding ---------------------------------------------------------------

PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7

PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128


#: PX4 ``vehicle_status.nav_state`` values (``msg/VehicleStatus.msg``)
NAV_STATE_ALTCTL = 1
NAV_STATE_POSCTL = 2
NAV_STATE_AUTO_LOITER = 4
NAV_STATE_AUTO_RTL = 5
NAV_STATE_DESCEND = 12
NAV_STATE_TERMINATION = 13
NAV_STATE_OFFBOARD = 14
NAV_STATE_STAB = 15
NAV_STATE_AUTO_TAKEOFF = 17
NAV_STATE_AUTO_LAND = 18


class FlightMode(enum.Enum):
    """The modes (PX4 navigation states) the shim flies: (main, sub, nav_state).

    The HEARTBEAT encoding is PX4's (``mavlink`` module, ``get_px4_custom_mode``): Descend
    reports AUTO.LAND and Termination MANUAL, so they cannot be asked for by mode number.
    Manual, Acro, Mission and the other AUTO sub-modes are not emulated.
    """

    ALTCTL = (PX4_MAIN_ALTCTL, 0, NAV_STATE_ALTCTL)
    POSCTL = (PX4_MAIN_POSCTL, 0, NAV_STATE_POSCTL)
    HOLD = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER, NAV_STATE_AUTO_LOITER)  # "Hold" in MAVSDK
    RTL = (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL, NAV_STATE_AUTO_RTL)
    DESCEND = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND, NAV_STATE_DESCEND)
    TERMINATION = (PX4_MAIN_MANUAL, 0, NAV_STATE_TERMINATION)
    OFFBOARD = (PX4_MAIN_OFFBOARD, 0, NAV_STATE_OFFBOARD)
    STAB = (PX4_MAIN_STABILIZED, 0, NAV_STATE_STAB)
    TAKEOFF = (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF, NAV_STATE_AUTO_TAKEOFF)
    LAND = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND, NAV_STATE_AUTO_LAND)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def nav_state(self) -> int:
        return self.value[2]

    @property
    def custom_mode(self) -> int:
        return encode_custom_mode(self.main, self.sub)

    @property
    def label(self) -> str:
        return _LABELS[self]


_LABELS = {
    FlightMode.ALTCTL: "Altitude",
    FlightMode.POSCTL: "Position",
    FlightMode.HOLD: "Hold",
    FlightMode.RTL: "Return",
    FlightMode.DESCEND: "Descend",
    FlightMode.TERMINATION: "Termination",
    FlightMode.OFFBOARD: "Offboard",
    FlightMode.STAB: "Stabilized",
    FlightMode.TAKEOFF: "Takeoff",
    FlightMode.LAND: "Land",
}
#: the modes a MAVLink client can ask for by number (Descend and Termination are not)
REQUESTABLE = frozenset(set(FlightMode) - {FlightMode.DESCEND, FlightMode.TERMINATION})


def encode_custom_mode(main: int, sub: int) -> int:
    """HEARTBEAT ``custom_mode`` of PX4: main mode in byte 2, sub-mode in byte 3."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main mode {main} / sub-mode {sub} must be bytes")
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode``; the inverse of :func:`encode_custom_mode`."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_from_custom(main: int, sub: int) -> FlightMode | None:
    """The shim's mode for a requested PX4 (main, sub) pair, ``None`` when not emulated.

    As PX4 does (``Commander::handle_command``, DO_SET_MODE), the POSCTL sub-mode (0 =
    POSCTL, 1 = slow) is ignored, and AUTO with sub-mode 0 would mean MISSION (not emulated).
    """
    if main == PX4_MAIN_POSCTL:
        return FlightMode.POSCTL
    if main == PX4_MAIN_AUTO:
        return {
            PX4_SUB_AUTO_LOITER: FlightMode.HOLD,
            PX4_SUB_AUTO_LAND: FlightMode.LAND,
            PX4_SUB_AUTO_TAKEOFF: FlightMode.TAKEOFF,
            PX4_SUB_AUTO_RTL: FlightMode.RTL,
        }.get(sub)
    return {
        PX4_MAIN_OFFBOARD: FlightMode.OFFBOARD,
        PX4_MAIN_ALTCTL: FlightMode.ALTCTL,
        PX4_MAIN_STABILIZED: FlightMode.STAB,
    }.get(main)


def mode_from_set_mode_command(param1: float, param2: float, param3: float) -> FlightMode | None:
    """The mode a MAV_CMD_DO_SET_MODE asks for (PX4 reads p2 main, p3 sub when p1 has the
    custom-mode flag; the armed bit 128 in p1 only mirrors ``base_mode`` and is ignored)."""
    if not all(math.isfinite(p) for p in (param1, param2, param3)):
        return None
    base_mode = int(param1)
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    return mode_from_custom(int(param2), int(param3))


def base_mode(armed: bool) -> int:
    """HEARTBEAT ``base_mode``: custom mode enabled, plus the armed flag."""
    return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


# --- offboard signal ------------------------------------------------------------------------


class OffboardSignal:
    """PX4's offboard signal (commander ``HealthAndArmingChecks/checks/offboardCheck.cpp``):
    *available* while the newest offboard setpoint (its ``offboard_control_mode``) is at
    most ``COM_OF_LOSS_T`` old; *lost* otherwise. One setpoint suffices: the "above 2 Hz
    for a second" of PX4's guide is not in its code (MAVSDK's examples set one setpoint
    and start offboard at once). The position-setpoint rule (lost while a position setpoint
    meets an invalid local position) is the vehicle's (:meth:`PX4Vehicle.available`)."""

    def __init__(self, loss_timeout_s: float = 1.0) -> None:
        if not loss_timeout_s > 0.0:
            raise ValueError("COM_OF_LOSS_T must be positive")
        self.loss_timeout_s = loss_timeout_s
        self._last_s: float | None = None

    def reset(self) -> None:
        self._last_s = None

    def on_setpoint(self, t_s: float) -> None:
        self._last_s = t_s

    def last_setpoint_s(self) -> float | None:
        return self._last_s

    def available(self, t_s: float) -> bool:
        """``now < timestamp + COM_OF_LOSS_T`` for the newest setpoint."""
        return self._last_s is not None and t_s - self._last_s <= self.loss_timeout_s

    def lost(self, t_s: float) -> bool:
        return not self.available(t_s)


# --- land detector ---------------------------------------------------------------------------


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True, slots=True)
class LandDetectorParams:
    """PX4's ``LNDMC_*`` defaults (``src/modules/land_detector/land_detector_params*.yaml``)."""

    z_vel_max_m_s: float = 0.25  # LNDMC_Z_VEL_MAX
    xy_vel_max_m_s: float = 1.5  # LNDMC_XY_VEL_MAX
    rot_max_rad_s: float = math.radians(20.0)  # LNDMC_ROT_MAX (roll and pitch)
    #: LNDMC_TRIG_TIME: "total time it takes to go through all three land detection stages"
    #: (ground contact, maybe landed, landed): each stage holds a third of it
    trigger_time_s: float = 1.0


#: a commanded descent faster than this (m/s, NED down) is "in descend" (the land detector's
#: ground contact needs one in the climb-rate-controlled modes; the shim's threshold)
IN_DESCEND_VZ_M_S = 0.3
FREEFALL_SPECIFIC_FORCE_M_S2 = 2.0  # MulticopterLandDetector::_get_freefall_state
FREEFALL_G_M_S2 = 9.80665  # standard gravity (companion.config.GRAVITY_M_S2)
FREEFALL_TRIGGER_S = 0.3  # FREEFALL_TRIGGER_TIME_US
LOW_THRUST_OF_RANGE = 0.3  # ground contact: thrust within 30 % of [MPC_THR_MIN, hover]
#: ... relaxed to 60 % while the hover-thrust estimate is valid (_get_ground_contact_state)
LOW_THRUST_OF_RANGE_HTE = 0.6
HTE_VALID_FOR_S = 1.0  # an estimate counts as valid for 1 s after its last valid status
MIN_THRUST_OF_RANGE = 0.1  # maybe landed: within 10 % (climb-rate-controlled modes)
MAYBE_LANDED_WIDENING = 2.5  # thresholds widened while maybe landed (propellers throttling)


class _Hysteresis:
    """PX4's ``systemlib::Hysteresis`` as the land detector sets it: false -> true only after
    the input was true for ``rise_s``; true -> false at once."""

    def __init__(self, rise_s: float) -> None:
        self.rise_s = rise_s
        self.state = False
        self._since: float | None = None

    def update(self, value: bool, t_s: float) -> bool:
        if not value:
            self.state, self._since = False, None
        elif not self.state:
            if self._since is None:
                self._since = t_s
            self.state = t_s - self._since >= self.rise_s
        return self.state

    def force(self, value: bool) -> None:
        self.state, self._since = value, None


class LandDetector:
    """PX4's multicopter land detector, its three stages (PX4
    ``src/modules/land_detector/MulticopterLandDetector.cpp``, ``LandDetector.cpp``):

    * **ground contact**: low thrust (within 30 % of the range ``[MPC_THR_MIN, hover]``, 60 %
      while the hover-thrust estimate is valid; ``hover`` is the estimate's last valid value
      with ``MPC_USE_HTE`` = 1, PX4's default, else ``MPC_THR_HOVER``), no
      vertical movement (``LNDMC_Z_VEL_MAX``) and no horizontal movement
      (``LNDMC_XY_VEL_MAX``); in the climb-rate-controlled modes (Hold, Land, Position,
      position offboard setpoints) also a commanded descent, until maybe landed;
    * **maybe landed**: ground contact, minimal thrust (within 10 % of the range, or
      ``MPC_MANTHR_MIN`` + 0.01 without climb-rate control), not rotating (roll and pitch
      rate below ``LNDMC_ROT_MAX``), not in free fall;
    * **landed**: maybe landed.

    Each stage must hold for a third of ``LNDMC_TRIG_TIME``; any stage clears at once. While
    maybe landed the movement thresholds are 2.5 x wider. PX4's position controller acts on
    the stages (:func:`sim.autopilot.position_control.limit_thrust_during_landing`): no
    horizontal thrust on ground contact, no thrust at all when maybe landed, which is what
    lets a landing settle. Disarmed: all stages true.
    """

    def __init__(self, params: LandDetectorParams | None = None) -> None:
        self.params = params or LandDetectorParams()
        stage = self.params.trigger_time_s / 3.0
        self._freefall = _Hysteresis(FREEFALL_TRIGGER_S)
        self._contact = _Hysteresis(stage)
        self._maybe = _Hysteresis(stage)
        self._landed = _Hysteresis(stage)
        self.reset(True)

    @property
    def landed(self) -> bool:
        return self._landed.state

    @property
    def maybe_landed(self) -> bool:
        return self._maybe.state

    @property
    def ground_contact(self) -> bool:
        return self._contact.state

    def set_trigger_time(self, trigger_time_s: float) -> None:
        """``LNDMC_TRIG_TIME`` changed."""
        from dataclasses import replace

        self.params = replace(self.params, trigger_time_s=trigger_time_s)
        for h in (self._contact, self._maybe, self._landed):
            h.rise_s = trigger_time_s / 3.0

    def reset(self, landed: bool = True) -> None:
        for h in (self._contact, self._maybe, self._landed):
            h.force(landed)
        self._freefall.force(False)
        # MulticopterLandDetector: hoverThrottle from MPC_THR_HOVER until an estimate arrives
        self._hover_estimate: float | None = None
        self._hte_last_valid_s: float | None = None
        self._hte_valid = False
        self._in_descend = False

    @property
    def hover_thrust_estimate_valid(self) -> bool:
        """The detector's ``_hover_thrust_estimate_valid`` (kept through a descent)."""
        return self._hte_valid

    def update(
        self,
        t_s: float,
        v_ned_m_s: tuple[float, float, float],
        omega_frd_rad_s: tuple[float, float, float],
        thrust_norm: float,
        hover_thrust_norm: float,
        *,
        min_thrust_norm: float = 0.12,
        manual_min_thrust_norm: float = 0.08,
        climb_rate_control: bool = False,
        in_descend: bool = False,
        specific_force_m_s2: float = 9.81,
        armed: bool = True,
        hover_estimate: HoverThrustEstimator | None = None,
    ) -> bool:
        """One update (the shim's tick); returns :attr:`landed`. ``thrust_norm``: the
        collective thrust commanded (0..1); ``hover_thrust_norm``: ``MPC_THR_HOVER``;
        ``hover_estimate``: PX4's ``mc_hover_thrust_estimator`` (``MPC_USE_HTE`` = 1)."""
        p = self.params
        if hover_estimate is not None and hover_estimate.valid:
            self._hover_estimate = hover_estimate.hover_thrust
            self._hte_last_valid_s = t_s
        last = self._hte_last_valid_s
        hte_valid = last is not None and t_s - last < HTE_VALID_FOR_S
        if not self._in_descend or hte_valid:
            # "continue using valid hover thrust if it became invalid during descent"
            self._hte_valid = hte_valid
        if self._hover_estimate is not None:
            hover_thrust_norm = self._hover_estimate
        self._in_descend = climb_rate_control and in_descend
        vx, vy, vz = v_ned_m_s
        wide = MAYBE_LANDED_WIDENING if self._maybe.state else 1.0
        self._freefall.update(specific_force_m_s2 < FREEFALL_SPECIFIC_FORCE_M_S2, t_s)
        # in PX4's order (LandDetector::Run): each stage reads the one before, just updated
        if not armed:
            for h in (self._contact, self._maybe, self._landed):
                h.update(True, t_s)
            return self._landed.state
        span = hover_thrust_norm - min_thrust_norm
        vertical = abs(vz) > p.z_vel_max_m_s * wide
        horizontal = math.hypot(vx, vy) > p.xy_vel_max_m_s
        low = LOW_THRUST_OF_RANGE_HTE if self._hte_valid else LOW_THRUST_OF_RANGE
        contact = thrust_norm <= min_thrust_norm + span * low
        if climb_rate_control and not self._maybe.state and not self._landed.state:
            contact = contact and in_descend
        self._contact.update(contact and not horizontal and not vertical, t_s)
        floor = (
            min_thrust_norm + span * MIN_THRUST_OF_RANGE
            if climb_rate_control
            else manual_min_thrust_norm + 0.01
        )
        rotating = math.hypot(omega_frd_rad_s[0], omega_frd_rad_s[1]) > p.rot_max_rad_s * wide
        self._maybe.update(
            thrust_norm <= floor
            and not self._freefall.state
            and not rotating
            and self._contact.state,
            t_s,
        )
        self._landed.update(self._maybe.state, t_s)
        return self._landed.state


# --- hover-thrust estimator (src/modules/mc_hover_thrust_estimator) ----------------------


@dataclass(frozen=True)
class HoverThrustParams:
    """PX4's ``HTE_*`` defaults (``hover_thrust_estimator_params.c``)."""

    ht_noise: float = 0.0036  # HTE_HT_NOISE: process noise (normalised thrust / s)
    ht_err_init: float = 0.1  # HTE_HT_ERR_INIT: initial standard deviation
    acc_gate: float = 3.0  # HTE_ACC_GATE: innovation gate (SD)
    vxy_thr_m_s: float = 10.0  # HTE_VXY_THR: above it the measurement noise grows
    vz_thr_m_s: float = 2.0  # HTE_VZ_THR
    #: the module runs on vehicle_local_position (EKF2's output at ~100 Hz)
    rate_hz: float = 100.0


class HoverThrustEstimator:
    """PX4's ``MulticopterHoverThrustEstimator`` and its ``ZeroOrderHoverThrustEkf``: one
    state, the hover thrust ``Th``, observed through the vertical acceleration
    ``a_up = g T / Th - g`` with the thrust ``T`` along world up. The accelerometer noise is
    learnt from the residuals (2 s), a gated innovation is rejected, and a sustained offset
    bumps the variance. It runs armed and in the air (PX4: ``dist_bottom`` > 1 m once not
    landed); the estimate is *valid* 2 s after its variance fell below 0.001 (with a
    passing innovation test when it was invalid). Disarmed it restarts from
    ``MPC_THR_HOVER``."""

    _NOISE_TAU_S = 2.0
    _LPF_TAU_S = 1.0

    def __init__(self, hover_thrust_param: float, params: HoverThrustParams | None = None) -> None:
        self.params = params or HoverThrustParams()
        self._valid_hyst = _Hysteresis(2.0)
        self.reset(hover_thrust_param)

    def reset(self, hover_thrust_param: float) -> None:
        self.hover_thrust = min(0.9, max(0.1, hover_thrust_param))
        self.var = self.params.ht_err_init**2
        self._acc_var = 5.0
        self._residual_lpf = 0.0
        self._ratio_lpf = 0.0
        self._last_s: float | None = None
        self._valid_hyst.force(False)
        self.in_air = False

    @property
    def valid(self) -> bool:
        return self._valid_hyst.state

    def update(
        self,
        t_s: float,
        *,
        armed: bool,
        landed: bool,
        height_m: float,
        a_up_m_s2: float,
        thrust_up_norm: float,
        v_ned_m_s: tuple[float, float, float],
        hover_thrust_param: float,
    ) -> None:
        """One local-position update (call at any rate; it runs at ``rate_hz``)."""
        if self._last_s is not None and t_s - self._last_s < 1.0 / self.params.rate_hz - 1e-9:
            return
        dt = 0.0 if self._last_s is None else t_s - self._last_s
        self._last_s = t_s
        if landed:
            self.in_air = False
        elif height_m > 1.0:
            self.in_air = True
        if not (armed and self.in_air and 0.001 < dt < 1.0 and math.isfinite(a_up_m_s2)):
            self._valid_hyst.update(False, t_s)
            if not armed:
                self.reset(hover_thrust_param)
                self._last_s = t_s
            return
        p = self.params
        self.var += p.ht_noise**2 * dt * dt
        g = 9.80665
        vx, vy, vz = v_ned_m_s
        scale = max(
            max(abs(vz) - p.vz_thr_m_s + 1.0, 1.0),
            max(math.hypot(vx, vy) - p.vxy_thr_m_s + 1.0, 1.0),
        )
        th = self.hover_thrust
        h = -g * thrust_up_norm / (th * th)
        r = self._acc_var * scale * scale
        innov_var = max(h * self.var * h + r, r)
        innov = a_up_m_s2 - (g * thrust_up_norm / th - g)
        ratio = innov * innov / (p.acc_gate**2 * innov_var)
        residual = innov
        if ratio < 1.0:
            k = self.var * h / innov_var
            self.hover_thrust = min(0.9, max(0.1, th + k * innov))
            self.var = min(1.0, max(1e-10, (1.0 - k * h) * self.var))
            residual = a_up_m_s2 - (g * thrust_up_norm / self.hover_thrust - g)
        elif abs(self._ratio_lpf) > 0.2:
            self.var += 1e3 * p.ht_noise**2 * dt  # a sudden change: open the estimate up
        a = dt / (self._LPF_TAU_S + dt)
        self._residual_lpf = (1.0 - a) * self._residual_lpf + a * residual
        signed = math.copysign(min(1.0, ratio), innov)
        self._ratio_lpf = (1.0 - a) * self._ratio_lpf + a * signed
        an = dt / (self._NOISE_TAU_S + dt)
        res = residual - self._residual_lpf
        self._acc_var = min(
            400.0, max(1.0, (1.0 - an) * self._acc_var + an * (res * res + h * self.var * h))
        )
        ok = self.var < 0.001
        if not self.valid:
            ok = ok and ratio < 1.0
        self._valid_hyst.update(ok, t_s)


def detect_landing(
    ld: LandDetector,
    hte: HoverThrustEstimator,
    now_s: float,
    param: Callable[[str], float],
    climb_rate_descend: tuple[bool, bool],
    *,
    armed: bool,
    thrust_norm: float,
    v_ned_m_s: Vec3,
    omega_frd_rad_s: Vec3,
    a_ned_m_s2: Vec3,
    R_ned_frd: Mat3,
    height_m: float,
) -> bool:
    """One tick of PX4's hover-thrust estimator, then of its land detector (the vehicle's
    estimate, ``param``: PX4 parameter values, ``climb_rate_descend``: the mode's climb-rate
    control and commanded descent); returns whether the vehicle is landed."""
    thrust = thrust_norm if armed else 0.0
    vel = (float(v_ned_m_s[0]), float(v_ned_m_s[1]), float(v_ned_m_s[2]))
    ax, ay, az = (float(c) for c in a_ned_m_s2)
    hover = param("MPC_THR_HOVER")
    hte.update(
        now_s,
        armed=armed,
        landed=ld.landed,
        height_m=height_m,
        a_up_m_s2=-az,
        thrust_up_norm=thrust * float(R_ned_frd[2, 2]),  # body -z thrust along world up
        v_ned_m_s=vel,
        hover_thrust_param=hover,
    )
    return ld.update(
        now_s,
        vel,
        (float(omega_frd_rad_s[0]), float(omega_frd_rad_s[1]), float(omega_frd_rad_s[2])),
        thrust,
        hover,
        min_thrust_norm=param("MPC_THR_MIN"),
        manual_min_thrust_norm=param("MPC_MANTHR_MIN"),
        climb_rate_control=climb_rate_descend[0],
        in_descend=climb_rate_descend[1],
        specific_force_m_s2=math.hypot(ax, ay, az - FREEFALL_G_M_S2),
        armed=armed,
        hover_estimate=hte,
    )
