"""PX4-like inner loop: attitude P controller, body-rate PID, mixer and ESC map.

This is what an attitude-rate + thrust setpoint meets on a real PX4 multicopter (issue
"Simulator" item 3), in PX4's own frames (world NED, body FRD; quaternions (w, x, y, z)
as in :mod:`companion.frames`):

* :class:`AttitudeController` — PX4 ``src/modules/mc_att_control/AttitudeControl``:
  quaternion setpoint -> body-rate setpoint, roll/pitch prioritised over yaw
  (``MC_YAW_WEIGHT``), rates limited to ``MC_*RATE_MAX``.
* :class:`AngularVelocityFilter` — PX4
  ``src/modules/sensors/vehicle_angular_velocity/VehicleAngularVelocity.cpp``: the gyro
  through a 2-pole Butterworth low-pass at ``IMU_GYRO_CUTOFF`` (default 40 Hz), and the
  angular acceleration as the backward difference of that *filtered* rate through a
  first-order (``AlphaFilter``) low-pass at ``IMU_DGYRO_CUTOFF`` (default 20 Hz); defaults
  from ``imu_gyro_parameters.yaml``. PX4 filters at the raw gyro rate (kHz) and publishes
  at ``IMU_GYRO_RATEMAX``; here both run at the inner loop's rate.
* :class:`RateController` — PX4 ``src/lib/rate_control/rate_control.cpp``: ``torque = P e +
  I + FF sp - D alpha`` per FRD axis with ``e = sp - omega`` on the filtered rate and the D
  term on the filtered angular acceleration; the integrator (gain scaled down for large
  errors like PX4's ``i_factor``, clamped to ``MC_*_INT_LIM``) is frozen while landed and
  in the direction of a saturation reported by the mixer on the previous cycle
  (anti-windup). Then :class:`sim.autopilot.mixer.Mixer` and
  :class:`sim.autopilot.mixer.EscMap` turn the normalised torques and the collective thrust
  into rotor speed commands, so a collective thrust ``t`` gives
  ``ThrustCurve.newtons_from_normalised(t)`` newtons.

Gains: PX4's defaults from ``config/sim/rate_control.toml``, the airframe's values (the
vehicle file's ``[px4]`` table, written by ``python -m sim autotune``) on top
(:func:`load_rate_control_params`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import CONFIG_DIR, VehicleParams
from companion.frames import Quat, Vec3
from companion.params import load, real, settings, vector
from companion.section import Section
from companion.types import RotorCommand
from sim.autopilot.mixer import EscMap, Mixer, MixResult
from sim.vehicle import TrueVehicle

#: PX4 rate_control.cpp: the I gain falls as (1 - (e / 400 deg/s)^2).
I_FACTOR_RATE_RAD_S = math.radians(400.0)
#: PX4 mc_rate_control: dt is constrained to [0.125 ms, 20 ms].
DT_MIN_S = 0.000125
DT_MAX_S = 0.02


# --- parameters --------------------------------------------------------------------------


@settings
class AxisRateGains:
    """One axis of PX4's rate controller: ``MC_ROLLRATE_K``, ``_P``, ``_I``, ``_D``, ``_FF``
    and ``MC_RR_INT_LIM`` (pitch: ``MC_PITCHRATE_*``, ``MC_PR_INT_LIM``; yaw:
    ``MC_YAWRATE_*``, ``MC_YR_INT_LIM``). Units: normalised torque per rad/s of error (P),
    per rad of integrated error (I), per rad/s^2 (D), per rad/s of setpoint (FF). PX4
    multiplies P, I and D (not FF) by K."""

    k: float = real(0.0, 20.0, "1 (PX4 MC_*RATE_K)", lo_open=True)
    p: float = real(0.0, 5.0, "1/(rad/s)")
    i: float = real(0.0, 5.0, "1/rad")
    d: float = real(0.0, 1.0, "1/(rad/s^2)")
    ff: float = real(0.0, 5.0, "1/(rad/s)")
    int_lim: float = real(0.0, 1.0, "normalised torque")


@settings
class RateControlParams:
    """``[rate_control]``, with one sub-table per axis."""

    roll: AxisRateGains
    pitch: AxisRateGains
    yaw: AxisRateGains
    gyro_cutoff_hz: float = real(
        0.0,
        1000.0,
        "Hz (0: no filter)",
        default=40.0,
        doc="PX4 IMU_GYRO_CUTOFF (default 40 Hz); 0 disables the filter",
    )
    dgyro_cutoff_hz: float = real(
        0.0,
        1000.0,
        "Hz (0: no filter)",
        default=20.0,
        doc="PX4 IMU_DGYRO_CUTOFF (default 20 Hz); 0 disables the filter",
    )
    yaw_torque_cutoff_hz: float = real(
        0.0,
        1000.0,
        "Hz (0: no filter)",
        default=2.0,
        doc="PX4 MC_YAW_TQ_CUTOFF (default 2 Hz): first-order low-pass on the yaw torque "
        "setpoint (mc_rate_control, PX4 >= 1.16, PX4-Autopilot #24173; v1.15 has none)",
    )

    def axes(self) -> tuple[AxisRateGains, AxisRateGains, AxisRateGains]:
        return (self.roll, self.pitch, self.yaw)


@settings
class AttitudeControlParams:
    """PX4 ``MC_ROLL_P``, ``MC_PITCH_P``, ``MC_YAW_P`` (1/s), ``MC_YAW_WEIGHT`` and
    ``MC_ROLLRATE_MAX``, ``MC_PITCHRATE_MAX``, ``MC_YAWRATE_MAX`` (here in rad/s, FRD)."""

    roll_p: float = real(0.0, 20.0, "1/s")
    pitch_p: float = real(0.0, 20.0, "1/s")
    yaw_p: float = real(0.0, 20.0, "1/s")
    yaw_weight: float = real(0.0, 1.0, "1")
    rate_max_frd_rad_s: tuple[float, float, float] = vector(
        0.0,
        2000.0,
        "deg/s",
        key="rate_max_deg_s",
        lo_open=True,
        convert=math.radians,
        field_unit="rad/s",
        as_tuple=True,
    )


@settings
class InnerLoopParams:
    """Everything :class:`AttitudeController` and :class:`RateController` need.

    ``loop_rate_hz`` is the rate the MAVLink shim and the lockstep loop should run them at.
    """

    loop_rate_hz: float = real(250.0, 2000.0, "Hz")
    rate: RateControlParams  # [rate_control]
    attitude: AttitudeControlParams  # [attitude_control]
    source: str = ""  # the file it was loaded from


def load_rate_control_params(
    path_or_name: str | Path = "rate_control", vehicle: VehicleParams | None = None
) -> InnerLoopParams:
    """Load ``config/sim/<name>.toml`` (or a path to a TOML file): PX4's defaults, then the
    airframe's values of ``vehicle``'s ``[px4]`` table on top (as PX4's airframe file sets
    them), so each vehicle flies its own tuned gains."""
    p = Path(path_or_name)
    path = p if (p.suffix == ".toml" or p.exists()) else CONFIG_DIR / "sim" / f"{p}.toml"
    s = Section.from_file(path)
    r = s.table("rate_control")
    rate = load(
        RateControlParams,
        r,
        roll=load(AxisRateGains, r.table("roll")),
        pitch=load(AxisRateGains, r.table("pitch")),
        yaw=load(AxisRateGains, r.table("yaw")),
    )
    attitude = load(AttitudeControlParams, s.table("attitude_control"))
    params = load(InnerLoopParams, s, rate=rate, attitude=attitude, source=str(path))
    if vehicle is not None:
        known = {spec[0] for spec in px4_param_specs(params)}
        for name, value in vehicle.px4_params:
            if name in known:
                params = apply_px4_param(params, name, value)
        params = replace(params, source=f"{path} + {vehicle.name} [px4]")
        rate = params.rate
    for key in ("gyro_cutoff_hz", "dgyro_cutoff_hz", "yaw_torque_cutoff_hz"):
        if getattr(rate, key) >= 0.5 * params.loop_rate_hz:
            raise r.error(
                key,
                f"rate_control.{key} = {getattr(rate, key)} must be below half of "
                f"loop_rate_hz = {params.loop_rate_hz} (Nyquist)",
            )
    return params


# PX4 parameter names of the inner loop, for the shim's PARAM protocol.
_AXIS_NAMES = (
    ("roll", "MC_ROLLRATE", "MC_RR_INT_LIM"),
    ("pitch", "MC_PITCHRATE", "MC_PR_INT_LIM"),
    ("yaw", "MC_YAWRATE", "MC_YR_INT_LIM"),
)
_AXIS_FIELDS = (
    ("K", "k", 0.01, 20.0),
    ("P", "p", 0.0, 5.0),
    ("I", "i", 0.0, 5.0),
    ("D", "d", 0.0, 1.0),
    ("FF", "ff", 0.0, 5.0),
)
_ATT_FIELDS = (
    ("MC_ROLL_P", "roll_p", 0.0, 20.0),
    ("MC_PITCH_P", "pitch_p", 0.0, 20.0),
    ("MC_YAW_P", "yaw_p", 0.0, 20.0),
    ("MC_YAW_WEIGHT", "yaw_weight", 0.0, 1.0),
)
_RATE_MAX_NAMES = ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_YAWRATE_MAX")
_FILTER_FIELDS = (
    ("IMU_GYRO_CUTOFF", "gyro_cutoff_hz", 0.0, 1000.0),
    ("IMU_DGYRO_CUTOFF", "dgyro_cutoff_hz", 0.0, 1000.0),
    ("MC_YAW_TQ_CUTOFF", "yaw_torque_cutoff_hz", 0.0, 1000.0),
)


def px4_param_specs(params: InnerLoopParams) -> list[tuple[str, float, float, float]]:
    """``(PX4 name, current value, min, max)`` of every inner-loop parameter (rate limits in
    deg/s, as PX4 has them)."""
    out: list[tuple[str, float, float, float]] = []
    for axis, prefix, int_name in _AXIS_NAMES:
        g = getattr(params.rate, axis)
        for suffix, field, lo, hi in _AXIS_FIELDS:
            out.append((f"{prefix}_{suffix}", float(getattr(g, field)), lo, hi))
        out.append((int_name, float(g.int_lim), 0.0, 1.0))
    for name, field, lo, hi in _ATT_FIELDS:
        out.append((name, float(getattr(params.attitude, field)), lo, hi))
    for name, value in zip(_RATE_MAX_NAMES, params.attitude.rate_max_frd_rad_s, strict=True):
        out.append((name, math.degrees(value), 1.0, 2000.0))
    for name, field, lo, hi in _FILTER_FIELDS:
        out.append((name, float(getattr(params.rate, field)), lo, hi))
    return out


def apply_px4_param(params: InnerLoopParams, name: str, value: float) -> InnerLoopParams:
    """``params`` with PX4 parameter ``name`` set to ``value`` (unknown names: unchanged)."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} = {value} is not finite")
    for axis, prefix, int_name in _AXIS_NAMES:
        g = getattr(params.rate, axis)
        for suffix, field, _, _ in _AXIS_FIELDS:
            if name == f"{prefix}_{suffix}":
                return replace(
                    params, rate=replace(params.rate, **{axis: replace(g, **{field: value})})
                )
        if name == int_name:
            return replace(params, rate=replace(params.rate, **{axis: replace(g, int_lim=value)}))
    for pname, field, _, _ in _ATT_FIELDS:
        if name == pname:
            changes: dict[str, Any] = {field: value}
            return replace(params, attitude=replace(params.attitude, **changes))
    for pname, field, _, _ in _FILTER_FIELDS:
        if name == pname:
            filter_change: dict[str, Any] = {field: value}
            return replace(params, rate=replace(params.rate, **filter_change))
    if name in _RATE_MAX_NAMES:
        limits = list(params.attitude.rate_max_frd_rad_s)
        limits[_RATE_MAX_NAMES.index(name)] = math.radians(value)
        rate_max = (limits[0], limits[1], limits[2])
        return replace(params, attitude=replace(params.attitude, rate_max_frd_rad_s=rate_max))
    return params


# --- filters -------------------------------------------------------------------------------


class LowPassFilter2p:
    """PX4 ``math::LowPassFilter2p``: 2-pole Butterworth biquad (pass-through when the
    cutoff is 0 or not below Nyquist)."""

    def __init__(self, sample_freq_hz: float, cutoff_freq_hz: float) -> None:
        self.set_cutoff(sample_freq_hz, cutoff_freq_hz)
        self._d1 = 0.0
        self._d2 = 0.0

    def set_cutoff(self, sample_freq_hz: float, cutoff_freq_hz: float) -> None:
        self.sample_freq_hz = sample_freq_hz
        self.cutoff_freq_hz = cutoff_freq_hz
        if cutoff_freq_hz <= 0.0 or sample_freq_hz <= 0.0 or cutoff_freq_hz >= 0.5 * sample_freq_hz:
            self.enabled = False
            self._b = (1.0, 0.0, 0.0)
            self._a = (0.0, 0.0)
            return
        self.enabled = True
        fr = sample_freq_hz / cutoff_freq_hz
        ohm = math.tan(math.pi / fr)
        cos_pi_4 = math.cos(math.pi / 4.0)
        c = 1.0 + 2.0 * cos_pi_4 * ohm + ohm * ohm
        b0 = ohm * ohm / c
        self._b = (b0, 2.0 * b0, b0)
        self._a = (2.0 * (ohm * ohm - 1.0) / c, (1.0 - 2.0 * cos_pi_4 * ohm + ohm * ohm) / c)

    def reset(self, sample: float) -> float:
        if not self.enabled:
            return sample
        b = self._b
        dval = sample / (b[0] + b[1] + b[2])
        self._d1 = dval
        self._d2 = dval
        return sample

    def apply(self, sample: float) -> float:
        if not self.enabled:
            return sample
        a1, a2 = self._a
        b0, b1, b2 = self._b
        d0 = sample - self._d1 * a1 - self._d2 * a2
        out = d0 * b0 + self._d1 * b1 + self._d2 * b2
        self._d2 = self._d1
        self._d1 = d0
        return out


class AlphaFilter:
    """PX4 ``AlphaFilter``: first-order low-pass ``y += alpha (x - y)`` with
    ``alpha = dt / (dt + 1 / (2 pi f_c))`` (pass-through when the cutoff is 0 or not below
    Nyquist), as ``VehicleAngularVelocity`` filters the angular acceleration."""

    def __init__(self, sample_freq_hz: float, cutoff_freq_hz: float) -> None:
        self.set_cutoff(sample_freq_hz, cutoff_freq_hz)
        self.state = 0.0

    def set_cutoff(self, sample_freq_hz: float, cutoff_freq_hz: float) -> None:
        if cutoff_freq_hz <= 0.0 or sample_freq_hz <= 0.0 or cutoff_freq_hz >= 0.5 * sample_freq_hz:
            self.alpha = 1.0
            return
        dt = 1.0 / sample_freq_hz
        tau = 1.0 / (2.0 * math.pi * cutoff_freq_hz)
        self.alpha = dt / (dt + tau)

    def reset(self, sample: float) -> None:
        self.state = sample

    def apply(self, sample: float) -> float:
        self.state += self.alpha * (sample - self.state)
        return self.state


class AngularVelocityFilter:
    """PX4 ``VehicleAngularVelocity`` (no notches configured, PX4's default): the gyro
    through ``LowPassFilter2p`` at ``IMU_GYRO_CUTOFF``, the angular acceleration as the
    backward difference of the filtered rate through ``AlphaFilter`` at
    ``IMU_DGYRO_CUTOFF``. All FRD, rad/s and rad/s^2."""

    def __init__(self, params: RateControlParams, sample_freq_hz: float) -> None:
        self.params = params
        self.sample_freq_hz = sample_freq_hz
        self._lpf = [LowPassFilter2p(sample_freq_hz, params.gyro_cutoff_hz) for _ in range(3)]
        self._dlpf = [AlphaFilter(sample_freq_hz, params.dgyro_cutoff_hz) for _ in range(3)]
        self.reset()

    def set_sample_rate(self, sample_freq_hz: float) -> None:
        self.sample_freq_hz = sample_freq_hz
        for f in self._lpf:
            f.set_cutoff(sample_freq_hz, self.params.gyro_cutoff_hz)
        for d in self._dlpf:
            d.set_cutoff(sample_freq_hz, self.params.dgyro_cutoff_hz)

    def reset(self) -> None:
        self._prev: list[float] | None = None
        for d in self._dlpf:
            d.reset(0.0)

    def update(self, gyro_frd_rad_s: list[float], dt_s: float) -> tuple[list[float], list[float]]:
        """(filtered rate, filtered angular acceleration) after one gyro sample."""
        prev = self._prev
        if prev is None:
            # PX4 resets the filters to the first sample (no start-up transient)
            for a in range(3):
                self._lpf[a].reset(gyro_frd_rad_s[a])
            w = list(gyro_frd_rad_s)
            self._prev = w
            return w, [0.0, 0.0, 0.0]
        w = [self._lpf[a].apply(gyro_frd_rad_s[a]) for a in range(3)]
        alpha = [self._dlpf[a].apply((w[a] - prev[a]) / dt_s) for a in range(3)]
        self._prev = w
        return w, alpha


# --- attitude control ------------------------------------------------------------------------


_Q = tuple[float, float, float, float]


def _qmul(a: _Q, b: _Q) -> _Q:
    """Hamilton product on float tuples (w, x, y, z), as :func:`companion.frames.quat_multiply`."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qconj(q: _Q) -> _Q:
    return (q[0], -q[1], -q[2], -q[3])


def _unit(q: Quat, name: str) -> _Q:
    v = [float(c) for c in np.asarray(q, dtype=float).ravel()]
    n = math.sqrt(sum(c * c for c in v)) if len(v) == 4 else math.nan
    if not math.isfinite(n) or n < 1e-6:
        raise ValueError(f"{name} = {q!r} is not a usable quaternion (w, x, y, z)")
    return (v[0] / n, v[1] / n, v[2] / n, v[3] / n)


def _dcm_z(q: _Q) -> tuple[float, float, float]:
    """Third column of the rotation matrix of ``q`` (body z in the world frame)."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _quat_from_two_vectors(src: tuple[float, ...], dst: tuple[float, ...]) -> _Q:
    sx, sy, sz = src
    dx, dy, dz = dst
    cx, cy, cz = sy * dz - sz * dy, sz * dx - sx * dz, sx * dy - sy * dx
    dt = sx * dx + sy * dy + sz * dz
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dt < 0.0:
        # opposite vectors: rotate by pi about any axis perpendicular to src
        ax, ay, az = abs(sx), abs(sy), abs(sz)
        if ax < ay:
            cx, cy, cz = (0.0, sz, -sy) if ax < az else (sy, -sx, 0.0)
        else:
            cx, cy, cz = (-sz, 0.0, sx) if ay < az else (sy, -sx, 0.0)
        w = 0.0
    else:
        w = dt + math.sqrt((sx * sx + sy * sy + sz * sz) * (dx * dx + dy * dy + dz * dz))
    n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
    return (w / n, cx / n, cy / n, cz / n)


def quat_from_two_vectors(src: Vec3, dst: Vec3) -> Quat:
    """PX4 ``matrix::Quaternion(src, dst)``: the shortest rotation taking ``src`` to ``dst``
    (a rotation by pi about an axis perpendicular to ``src`` when they are opposite)."""
    s = tuple(float(c) for c in src)
    d = tuple(float(c) for c in dst)
    return np.array(_quat_from_two_vectors(s, d))


class AttitudeController:
    """PX4 ``AttitudeControl::update``: ``q_sp_ned_frd``, ``q_ned_frd`` -> FRD rate setpoint."""

    def __init__(self, params: InnerLoopParams | AttitudeControlParams) -> None:
        p = params.attitude if isinstance(params, InnerLoopParams) else params
        self.params = p
        self._yaw_w = min(1.0, max(0.0, p.yaw_weight))
        # PX4 setProportionalGain: compensate the yaw weight's rescaling of the output
        yaw_p = p.yaw_p / self._yaw_w if self._yaw_w > 1e-4 else p.yaw_p
        self._gain = (p.roll_p, p.pitch_p, yaw_p)
        self._rate_max = tuple(float(v) for v in p.rate_max_frd_rad_s)

    def reset(self) -> None:
        """Stateless (kept for the shim's uniform reset)."""

    def update(
        self, q_sp_ned_frd: Quat, q_ned_frd: Quat, *, yawspeed_sp_rad_s: float = math.nan
    ) -> np.ndarray:
        """Body-rate setpoint (FRD, rad/s); ``yawspeed_sp_rad_s`` is a feed-forward about
        world down (PX4 ``yawspeed_setpoint``), ignored when NaN."""
        q = _unit(q_ned_frd, "q_ned_frd")
        qd = _unit(q_sp_ned_frd, "q_sp_ned_frd")
        # reduced attitude: tilt the current thrust axis onto the desired one, yaw ignored
        qd_red = _quat_from_two_vectors(_dcm_z(q), _dcm_z(qd))
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd  # thrust axes opposite: full attitude control (PX4 corner case)
        else:
            qd_red = _qmul(qd_red, q)
        # mix the full and the reduced setpoint with the yaw weight
        q_mix = _qmul(_qconj(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])  # canonicalize
        w0 = min(1.0, max(-1.0, q_mix[0]))
        w3 = min(1.0, max(-1.0, q_mix[3]))
        yw = self._yaw_w
        qd = _qmul(qd_red, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
        # quaternion error (rotation from q to qd) as 2 sin(angle / 2) * axis
        qe = _qmul(_qconj(q), qd)
        sign = 2.0 if qe[0] >= 0.0 else -2.0
        g = self._gain
        rate = [sign * qe[1] * g[0], sign * qe[2] * g[1], sign * qe[3] * g[2]]
        if math.isfinite(yawspeed_sp_rad_s):
            # world z (down) in body axes: third row of R(q)
            w, x, y, z = q
            ez_body = (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
            for i in range(3):
                rate[i] += ez_body[i] * yawspeed_sp_rad_s
        lim = self._rate_max
        return np.array([min(lim[i], max(-lim[i], rate[i])) for i in range(3)])


# --- rate control ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RateControlStatus:
    """Diagnostics of the last :meth:`RateController.update` (all FRD, normalised torque)."""

    torque_sp_norm_frd: np.ndarray
    integrator_frd: np.ndarray
    angular_accel_frd_rad_s2: np.ndarray
    mix: MixResult
    rotor_speed_cmd_rad_s: np.ndarray


def _floats3(v: Vec3 | list[float]) -> list[float]:
    out = v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]
    if len(out) != 3:
        raise ValueError(f"{v!r} must be a 3-vector (FRD, rad/s)")
    return [float(c) for c in out]


class RateController:
    """PX4 rate PID + mixer + ESC map: ``update(...) -> RotorCommand`` (rad/s)."""

    def __init__(
        self,
        params: InnerLoopParams | RateControlParams,
        vehicle: VehicleParams | TrueVehicle,
        *,
        loop_rate_hz: float | None = None,
    ) -> None:
        rp = params.rate if isinstance(params, InnerLoopParams) else params
        nominal = vehicle.nominal if isinstance(vehicle, TrueVehicle) else vehicle
        self.params = rp
        self.vehicle = nominal
        self.mixer = Mixer(nominal)
        self.esc = EscMap(nominal)
        axes = rp.axes()
        self._p = [a.k * a.p for a in axes]
        self._i = [a.k * a.i for a in axes]
        self._d = [a.k * a.d for a in axes]
        self._ff = [a.ff for a in axes]
        self._lim = [a.int_lim for a in axes]
        rate = loop_rate_hz
        if rate is None:
            rate = params.loop_rate_hz if isinstance(params, InnerLoopParams) else 400.0
        self._filter_dt_s = 1.0 / rate
        self.gyro_filter = AngularVelocityFilter(rp, rate)
        # PX4 >= 1.16 MulticopterRateControl: _output_lpf_yaw (AlphaFilter) at MC_YAW_TQ_CUTOFF
        self.yaw_torque_filter = AlphaFilter(rate, rp.yaw_torque_cutoff_hz)
        self._last: tuple[list[float], list[float], list[float], MixResult, np.ndarray] | None
        self.reset()

    def reset(self) -> None:
        """Clear the integrator, the D-term filter and the saturation flags (PX4 does this
        when disarmed)."""
        self._int = [0.0, 0.0, 0.0]
        self._sat_pos = (False, False, False)
        self._sat_neg = (False, False, False)
        self.gyro_filter.reset()
        self.yaw_torque_filter.reset(0.0)
        self.omega_filtered_frd_rad_s = np.zeros(3)
        self._last = None

    @property
    def status(self) -> RateControlStatus | None:
        """Diagnostics of the last :meth:`update` (None before the first one)."""
        if self._last is None:
            return None
        torque, integ, alpha, result, omega_cmd = self._last
        return RateControlStatus(
            torque_sp_norm_frd=np.array(torque),
            integrator_frd=np.array(integ),
            angular_accel_frd_rad_s2=np.array(alpha),
            mix=result,
            rotor_speed_cmd_rad_s=omega_cmd.copy(),
        )

    @property
    def integrator_frd(self) -> np.ndarray:
        return np.array(self._int)

    def update(
        self,
        omega_sp_frd_rad_s: Vec3,
        thrust_norm: float,
        omega_frd_rad_s: Vec3,
        dt_s: float,
        *,
        landed: bool,
    ) -> RotorCommand:
        """One PX4 rate-controller cycle on one gyro sample ``omega_frd_rad_s`` (the raw
        gyro: :class:`AngularVelocityFilter` filters it first); returns rotor speed
        commands (rad/s, armed). A NaN axis of ``omega_sp_frd_rad_s`` holds the current
        (filtered) rate (``MulticopterRateControl::Run``: a non-finite setpoint axis is
        replaced by ``vehicle_angular_velocity``). ``landed``: PX4's ``maybe_landed ||
        landed``, which freezes the integrator (``RateControl::update``)."""
        sp = _floats3(omega_sp_frd_rad_s)
        w = _floats3(omega_frd_rad_s)
        t = float(thrust_norm)
        sp_known = [c for c in sp if not math.isnan(c)]
        if not (math.isfinite(sum(sp_known) + w[0] + w[1] + w[2] + t + dt_s) and dt_s > 0.0):
            raise ValueError(
                f"non-finite or invalid rate-controller input: sp={sp}, omega={w}, "
                f"thrust={t}, dt={dt_s}"
            )
        dt = min(DT_MAX_S, max(DT_MIN_S, dt_s))
        if abs(dt - self._filter_dt_s) > 0.05 * self._filter_dt_s:
            self._filter_dt_s = dt
            self.gyro_filter.set_sample_rate(1.0 / dt)
            self.yaw_torque_filter.set_cutoff(1.0 / dt, self.params.yaw_torque_cutoff_hz)
        # PX4 vehicle_angular_velocity: the filtered rate, and the D term on the measured
        # (filtered) angular acceleration
        w, alpha = self.gyro_filter.update(w, dt)
        self.omega_filtered_frd_rad_s = np.array(w)
        sp = [w[a] if math.isnan(sp[a]) else sp[a] for a in range(3)]
        torque = [0.0, 0.0, 0.0]
        integ = self._int
        for a in range(3):
            e = sp[a] - w[a]
            torque[a] = self._p[a] * e + integ[a] - self._d[a] * alpha[a] + self._ff[a] * sp[a]
            if not landed:
                # PX4 updateIntegral: no further wind-up into a reported saturation
                if self._sat_pos[a] and e > 0.0:
                    e = 0.0
                if self._sat_neg[a] and e < 0.0:
                    e = 0.0
                i_factor = e / I_FACTOR_RATE_RAD_S
                i_factor = max(0.0, 1.0 - i_factor * i_factor)
                rate_i = integ[a] + i_factor * self._i[a] * e * dt
                if math.isfinite(rate_i):
                    lim = self._lim[a]
                    integ[a] = lim if rate_i > lim else (-lim if rate_i < -lim else rate_i)
        # PX4 >= 1.16: the yaw torque low-passed (rotor inertia's high-frequency torque)
        torque[2] = self.yaw_torque_filter.apply(torque[2])
        result = self.mixer.mix(torque, t)
        self._sat_pos = result.saturation_positive
        self._sat_neg = result.saturation_negative
        omega_cmd = self.esc.rotor_speed_rad_s(result.motor_norm)
        self._last = (torque, list(integ), alpha, result, omega_cmd)
        return RotorCommand(omega_rad_s=omega_cmd)

    def stopped_command(self) -> RotorCommand:
        """Rotors off (disarmed)."""
        return RotorCommand(omega_rad_s=np.zeros(self.mixer.n_motors))
