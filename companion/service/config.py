"""The companion service's settings (``config/companion.toml``), range-checked.

Read with :class:`companion.config.Section`: a missing, mistyped, out-of-range or unknown
key raises :class:`companion.config.ConfigError` naming the file and the dotted key, e.g.::

    config/companion.toml: safety.mocap_hold_after_s = 0.05 must be > safety.mocap_stale_s
        = 0.15 (s): the service would hold before it noticed the mocap was stale

Every threshold of the safety supervisor lives here (``[safety]``) so the fault matrix
(issue 6) can tighten or loosen each one without code changes. The meaning of each key is
commented in the shipped ``config/companion.toml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from companion.config import (
    CONFIG_DIR,
    ConfigError,
    EstimatorParams,
    GainSet,
    PlannerParams,
    Section,
    VehicleParams,
    load_estimator,
    load_gains,
    load_planner,
    load_vehicle,
)
from companion.frames import Vec3
from companion.io.mocap import MocapIngestConfig
from companion.pipeline import COMMAND_PATHS, CONTROLLER_NAMES

DEFAULT_CONFIG = CONFIG_DIR / "companion.toml"
MOCAP_FORWARD_MODES = ("vision_position_estimate", "odometry", "off")
FENCE_GOTO_ACTIONS = ("clamp", "refuse")
CONTROL_TRIGGERS = ("clock", "mocap")


@dataclass(frozen=True, slots=True)
class ControlSettings:
    controller: str  # "paper" | "geometric"
    command_path: str  # "rates" | "actuators"
    control_rate_hz: float
    planner_rate_hz: float
    #: feed the geometric controller the path's analytic reference (PAPER.md IV-A)
    analytic_reference_for_geometric: bool
    #: "clock": control on absolute deadlines at control_rate_hz; "mocap": right after
    #: each fused mocap sample, on the clock while mocap is late (benchmarks.latency)
    trigger: str = "clock"
    #: link round trip (TIMESYNC) or twice PX4's IMU lateness above this for 0.1 s: the
    #: rates path sends attitude setpoints instead (0 disables; fault row 12)
    slow_link_rtt_s: float = 0.03
    #: in that mode the controller runs on the estimate and reference this far ahead
    slow_link_predict_s: float = 0.045


@dataclass(frozen=True, slots=True)
class MavlinkSettings:
    url: str  # MAVSDK connection URL, e.g. udpin://0.0.0.0:14540
    connect_timeout_s: float  # wait this long for an autopilot at start-up (then exit 3)
    command_timeout_s: float  # an arm/mode/land command without an answer fails after this
    imu_rate_hz: float  # HIGHRES_IMU rate requested from PX4
    attitude_rate_hz: float  # ATTITUDE_QUATERNION rate requested from PX4
    mocap_forward: str  # "vision_position_estimate" | "odometry" | "off"


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    #: optional Zenoh JSON5 config file (authentication, TLS, access control); when set,
    #: ``listen``/``connect`` above are applied on top of it
    config_file: Path | None


@dataclass(frozen=True, slots=True)
class MissionSettings:
    takeoff_altitude_m: float  # default `takeoff` height above the take-off point
    max_takeoff_altitude_m: float
    arrival_tolerance_m: float  # a goto/take-off is done within this distance ...
    arrival_speed_m_s: float  # ... and below this speed
    arrival_settled_tolerance_m: float  # or: slower than that for arrival_settle_s within this
    arrival_settle_s: float
    land_speed_m_s: float  # descent rate of `land` (offboard)
    touchdown_height_m: float  # below this height above the take-off point: touchdown
    spool_down_s: float  # thrust ramp to zero at touchdown
    disarm_timeout_s: float  # touchdown -> disarmed; after it PX4 Land is asked to finish
    prestream_s: float  # setpoints streamed before offboard is requested (PX4: > 1 s)
    offboard_start_timeout_s: float
    takeoff_timeout_s: float  # take-off must reach its height within this
    path_approach_timeout_s: float  # flying to a path's start point
    path_max_speed_m_s: float
    path_max_duration_s: float
    figure8_center_enu_m: Vec3  # default centre of `path name=figure8`
    figure8_yaw_enu_rad: float


@dataclass(frozen=True, slots=True)
class SafetySettings:
    # mocap freshness (age of the last accepted sample, receiver monotonic clock)
    mocap_stale_s: float  # flagged stale (task continues on the estimate)
    mocap_hold_after_s: float  # suspend the task, hold on the estimate
    mocap_land_after_s: float  # still stale: PX4 Land
    mocap_resume_after_s: float  # fresh again for this long: resume
    mocap_frozen_after_s: float  # identical poses for this long, vehicle moving: frozen
    frozen_gyro_rad_s: float  # |gyro| above this: PX4's IMU says the vehicle moves
    frozen_accel_m_s2: float  # ||f| - g| above this: moving
    # pre-arm and in-flight attitude agreement, mocap vs PX4
    prearm_tilt_tolerance_rad: float
    prearm_yaw_tolerance_rad: float  # pi disables the yaw part (PX4 fuses vision yaw)
    divergence_tilt_rad: float  # in flight
    divergence_yaw_rad: float
    divergence_s: float  # disagreement for this long in flight: hold then land
    #: on the ground before take-off the mocap height must lie in this range (the mocap
    #: origin on the floor, z up: a NED/ENU mix-up flips the sign of the height)
    prearm_height_range_m: tuple[float, float]
    #: estimator resets that moved the estimate by more than 0.25 m (a moved mocap frame,
    #: a re-identified body, a frame mix-up) tolerated in one flight; one more aborts
    max_estimator_resets_in_flight: int
    # limits
    max_tilt_rad: float  # attitude (estimate) beyond this for limit_persist_s: abort
    max_body_rate_rad_s: float  # commanded rates are clamped to this
    abort_body_rate_rad_s: float  # measured rate beyond this for limit_persist_s: abort
    limit_persist_s: float
    thrust_min: float  # commanded normalised thrust clamped into [min, max] in flight
    thrust_max: float
    max_nonfinite_outputs: int  # consecutive non-finite commands before abort
    #: thrust demand at thrust_max (or a motor at full output) this long in flight: land
    #: (more mass than the motors carry, a weak rotor; 0 disables)
    saturation_land_after_s: float
    # local geofence (world ENU box)
    fence_min_enu_m: Vec3
    fence_max_enu_m: Vec3
    fence_margin_m: float  # estimate further outside than this: abort
    fence_goto: str  # "clamp" | "refuse"
    # link, watchdog, failsafe sequence
    px4_telemetry_timeout_s: float  # PX4 attitude/IMU older than this: not "flowing"
    setpoint_watchdog_s: float  # control loop silent this long: the watchdog thread holds
    #: the watchdog thread itself woke late (the whole process was stalled): the loop gets
    #: this plus the lateness after the stall before the trip (0: trip at once)
    setpoint_watchdog_stall_grace_s: float
    watchdog_then_land: bool
    hold_before_land_s: float  # abort: PX4 Hold for this long, then PX4 Land


@dataclass(frozen=True, slots=True)
class TelemetrySettings:
    rate_hz: float


@dataclass(frozen=True, slots=True)
class LogSettings:
    dir: Path | None  # None: no flight log
    flush_interval_s: float


@dataclass(frozen=True, slots=True)
class DebugSettings:
    enable_stall_command: bool  # `debug-stall S`: block the control loop S seconds
    enable_raise_command: bool  # `debug-raise`: raise inside the control task
    enable_planner_fault_command: bool = False  # `debug-planner KIND N`: planner failures


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    source: str
    namespace: str
    vehicle: VehicleParams
    gains: GainSet
    planner: PlannerParams
    estimator: EstimatorParams
    mocap: MocapIngestConfig
    control: ControlSettings
    mavlink: MavlinkSettings
    zenoh: ZenohSettings
    mission: MissionSettings
    safety: SafetySettings
    telemetry: TelemetrySettings
    log: LogSettings
    debug: DebugSettings
    systemd_notify: bool


def _err(s: Section, name: str, message: str) -> ConfigError:
    return ConfigError(s.source, s.key(name), f"{s.key(name)}: {message}")


def _endpoints(s: Section, name: str) -> tuple[str, ...]:
    raw = s._get(name, [], required=False)  # Section has no list-of-strings accessor
    if not isinstance(raw, list) or not all(isinstance(e, str) and "/" in e for e in raw):
        raise _err(
            s, name, f"{raw!r} must be a list of Zenoh locators such as 'tcp/127.0.0.1:7447'"
        )
    return tuple(raw)


def _range(s: Section, name: str, default: list[float]) -> tuple[float, float]:
    lo, hi = s.vector(name, -1e4, 1e4, "m", 2, default)
    if not hi > lo:
        raise _err(s, name, f"[{lo}, {hi}] must be [low, high] with high > low")
    return float(lo), float(hi)


def _key_prefix(s: Section, name: str) -> str:
    ns = s.string(name)
    if not ns or any(c in ns for c in "*$?# ") or ns.startswith("/") or ns.endswith("/"):
        raise _err(s, name, f"{ns!r} is not a Zenoh key prefix (no wildcards, spaces, '/' ends)")
    try:
        zenoh.KeyExpr(ns)
    except Exception as exc:  # zenoh.ZError
        raise _err(s, name, f"{ns!r} is not a Zenoh key: {exc}") from None
    return ns


def _resolve(base: Path, value: str) -> str | Path:
    """A ``.toml`` path is taken relative to the config file; a bare name is looked up in
    the project's ``config/`` folders by the loaders."""
    if value.endswith(".toml"):
        p = Path(value)
        return p if p.is_absolute() else (base / p)
    return value


def _load_part(s: Section, name: str, base: Path, loader: object, default: str) -> object:
    value = s.string(name, default=default)
    try:
        return loader(_resolve(base, value))  # type: ignore[operator]
    except ConfigError:
        raise
    except FileNotFoundError:
        raise _err(s, name, f"{value!r}: file not found") from None


def load_service_config(path: str | Path = DEFAULT_CONFIG) -> ServiceConfig:
    """Load and check the service configuration; raises :class:`ConfigError` naming the key."""
    path = Path(path)
    s = Section.from_file(path)
    base = path.resolve().parent

    v = s.table("vehicle")
    namespace = _key_prefix(v, "namespace")
    vehicle = _load_part(v, "model", base, load_vehicle, "quadro_xl")
    gains = _load_part(v, "gains", base, load_gains, "default")
    planner = _load_part(v, "planner", base, load_planner, "planner")
    estimator = _load_part(v, "estimator", base, load_estimator, "estimator")
    v.done()

    c = s.table("control")
    control = ControlSettings(
        controller=c.string("controller", CONTROLLER_NAMES, "paper"),
        command_path=c.string("command_path", COMMAND_PATHS, "rates"),
        control_rate_hz=c.number("control_rate_hz", 10.0, 1000.0, "Hz", 100.0),
        planner_rate_hz=c.number("planner_rate_hz", 1.0, 500.0, "Hz", 50.0),
        analytic_reference_for_geometric=c.boolean("analytic_reference_for_geometric", True),
        trigger=c.string("trigger", CONTROL_TRIGGERS, "clock"),
        slow_link_rtt_s=c.number("slow_link_rtt_s", 0.0, 1.0, "s", 0.03),
        slow_link_predict_s=c.number("slow_link_predict_s", 0.0, 0.2, "s", 0.045),
    )
    if control.planner_rate_hz > control.control_rate_hz:
        raise _err(c, "planner_rate_hz", "must not exceed control.control_rate_hz")
    c.done()

    m = s.table("mavlink")
    url = m.string("url", default="udpin://0.0.0.0:14540")
    if url.startswith("udpin://:") or "://" not in url:
        raise _err(m, "url", f"{url!r}: use udpin://0.0.0.0:PORT (MAVSDK rejects udpin://:PORT)")
    mavlink = MavlinkSettings(
        url=url,
        connect_timeout_s=m.number("connect_timeout_s", 0.1, 3600.0, "s", 30.0),
        command_timeout_s=m.number("command_timeout_s", 0.1, 30.0, "s", 3.0),
        imu_rate_hz=m.number("imu_rate_hz", 10.0, 1000.0, "Hz", 100.0),
        attitude_rate_hz=m.number("attitude_rate_hz", 5.0, 500.0, "Hz", 50.0),
        mocap_forward=m.string("mocap_forward", MOCAP_FORWARD_MODES, "vision_position_estimate"),
    )
    m.done()

    mocap = MocapIngestConfig.from_section(s.table("mocap"))

    z = s.table("zenoh")
    cfg_file = z.string("config_file", default="")
    zenoh_settings = ZenohSettings(
        listen=_endpoints(z, "listen"),
        connect=_endpoints(z, "connect"),
        config_file=(Path(_resolve(base, cfg_file)) if cfg_file else None),
    )
    z.done()

    mi = s.table("mission")
    mission = MissionSettings(
        takeoff_altitude_m=mi.number("takeoff_altitude_m", 0.2, 20.0, "m", 1.0),
        max_takeoff_altitude_m=mi.number("max_takeoff_altitude_m", 0.2, 50.0, "m", 3.0),
        arrival_tolerance_m=mi.number("arrival_tolerance_m", 0.01, 2.0, "m", 0.1),
        arrival_speed_m_s=mi.number("arrival_speed_m_s", 0.01, 2.0, "m/s", 0.15),
        arrival_settled_tolerance_m=mi.number("arrival_settled_tolerance_m", 0.01, 5.0, "m", 0.3),
        arrival_settle_s=mi.number("arrival_settle_s", 0.0, 30.0, "s", 1.0),
        land_speed_m_s=mi.number("land_speed_m_s", 0.05, 3.0, "m/s", 0.5),
        touchdown_height_m=mi.number("touchdown_height_m", 0.0, 1.0, "m", 0.06),
        spool_down_s=mi.number("spool_down_s", 0.0, 5.0, "s", 0.5),
        disarm_timeout_s=mi.number("disarm_timeout_s", 0.5, 60.0, "s", 5.0),
        prestream_s=mi.number("prestream_s", 1.0, 10.0, "s", 1.2),
        offboard_start_timeout_s=mi.number("offboard_start_timeout_s", 0.5, 30.0, "s", 5.0),
        takeoff_timeout_s=mi.number("takeoff_timeout_s", 1.0, 120.0, "s", 15.0),
        path_approach_timeout_s=mi.number("path_approach_timeout_s", 1.0, 120.0, "s", 15.0),
        path_max_speed_m_s=mi.number("path_max_speed_m_s", 0.05, 10.0, "m/s", 2.0),
        path_max_duration_s=mi.number("path_max_duration_s", 1.0, 3600.0, "s", 600.0),
        figure8_center_enu_m=mi.vector(
            "figure8_center_enu_m", -1e3, 1e3, "m", 3, [0.0, 0.0, 1.017037]
        ),
        figure8_yaw_enu_rad=math.radians(
            mi.number("figure8_yaw_enu_deg", -180.0, 180.0, "deg", 0.0)
        ),
    )
    if mission.takeoff_altitude_m > mission.max_takeoff_altitude_m:
        raise _err(mi, "takeoff_altitude_m", "must not exceed mission.max_takeoff_altitude_m")
    mi.done()

    sa = s.table("safety")
    safety = SafetySettings(
        mocap_stale_s=sa.number("mocap_stale_s", 0.01, 5.0, "s", 0.15),
        mocap_hold_after_s=sa.number("mocap_hold_after_s", 0.01, 10.0, "s", 0.5),
        mocap_land_after_s=sa.number("mocap_land_after_s", 0.02, 30.0, "s", 2.0),
        mocap_resume_after_s=sa.number("mocap_resume_after_s", 0.0, 10.0, "s", 0.2),
        mocap_frozen_after_s=sa.number("mocap_frozen_after_s", 0.02, 10.0, "s", 0.2),
        frozen_gyro_rad_s=sa.number("frozen_gyro_rad_s", 0.0, 10.0, "rad/s", 0.03),
        frozen_accel_m_s2=sa.number("frozen_accel_m_s2", 0.0, 50.0, "m/s^2", 0.3),
        prearm_tilt_tolerance_rad=math.radians(
            sa.number("prearm_tilt_tolerance_deg", 0.5, 180.0, "deg", 10.0)
        ),
        prearm_yaw_tolerance_rad=math.radians(
            sa.number("prearm_yaw_tolerance_deg", 0.5, 180.0, "deg", 20.0)
        ),
        divergence_tilt_rad=math.radians(sa.number("divergence_tilt_deg", 1.0, 180.0, "deg", 20.0)),
        divergence_yaw_rad=math.radians(sa.number("divergence_yaw_deg", 1.0, 180.0, "deg", 30.0)),
        divergence_s=sa.number("divergence_s", 0.0, 10.0, "s", 0.2),
        prearm_height_range_m=_range(sa, "prearm_height_range_m", [-0.1, 0.5]),
        max_estimator_resets_in_flight=sa.integer("max_estimator_resets_in_flight", 0, 100, 1),
        max_tilt_rad=math.radians(sa.number("max_tilt_deg", 5.0, 89.0, "deg", 60.0)),
        max_body_rate_rad_s=sa.number("max_body_rate_rad_s", 0.1, 50.0, "rad/s", 6.0),
        abort_body_rate_rad_s=sa.number("abort_body_rate_rad_s", 0.1, 100.0, "rad/s", 12.0),
        limit_persist_s=sa.number("limit_persist_s", 0.0, 10.0, "s", 0.3),
        thrust_min=sa.number("thrust_min", 0.0, 1.0, "1", 0.05),
        thrust_max=sa.number("thrust_max", 0.0, 1.0, "1", 0.95),
        max_nonfinite_outputs=sa.integer("max_nonfinite_outputs", 1, 1000, 5),
        saturation_land_after_s=sa.number("saturation_land_after_s", 0.0, 60.0, "s", 1.5),
        fence_min_enu_m=sa.vector("fence_min_enu_m", -1e4, 1e4, "m", 3, [-3.0, -3.0, -0.2]),
        fence_max_enu_m=sa.vector("fence_max_enu_m", -1e4, 1e4, "m", 3, [3.0, 3.0, 3.0]),
        fence_margin_m=sa.number("fence_margin_m", 0.0, 10.0, "m", 0.3),
        fence_goto=sa.string("fence_goto", FENCE_GOTO_ACTIONS, "refuse"),
        px4_telemetry_timeout_s=sa.number("px4_telemetry_timeout_s", 0.05, 10.0, "s", 0.5),
        setpoint_watchdog_s=sa.number("setpoint_watchdog_s", 0.02, 5.0, "s", 0.2),
        setpoint_watchdog_stall_grace_s=sa.number(
            "setpoint_watchdog_stall_grace_s", 0.0, 1.0, "s", 0.1
        ),
        watchdog_then_land=sa.boolean("watchdog_then_land", True),
        hold_before_land_s=sa.number("hold_before_land_s", 0.0, 60.0, "s", 2.0),
    )
    order = [
        ("mocap_stale_s", "mocap_hold_after_s", "the service would hold before noticing"),
        ("mocap_hold_after_s", "mocap_land_after_s", "it would land before holding"),
    ]
    for lo, hi, why in order:
        if getattr(safety, hi) <= getattr(safety, lo):
            raise _err(
                sa,
                hi,
                f"{getattr(safety, hi)} must be > safety.{lo} = {getattr(safety, lo)} (s): {why}",
            )
    if not np.all(safety.fence_max_enu_m > safety.fence_min_enu_m):
        raise _err(sa, "fence_max_enu_m", "must exceed safety.fence_min_enu_m on every axis")
    if safety.thrust_max <= safety.thrust_min:
        raise _err(sa, "thrust_max", "must exceed safety.thrust_min")
    if safety.abort_body_rate_rad_s < safety.max_body_rate_rad_s:
        raise _err(sa, "abort_body_rate_rad_s", "must be >= safety.max_body_rate_rad_s")
    sa.done()

    t = s.table("telemetry")
    telemetry = TelemetrySettings(rate_hz=t.number("rate_hz", 0.5, 200.0, "Hz", 20.0))
    t.done()

    lg = s.table("log")
    log_dir = lg.string("dir", default="logs")
    log = LogSettings(
        # relative to the working directory (systemd: WorkingDirectory=), "" = no log
        dir=Path(log_dir).absolute() if log_dir else None,
        flush_interval_s=lg.number("flush_interval_s", 0.05, 10.0, "s", 1.0),
    )
    lg.done()

    d = s.optional_table("debug")
    if d is None:
        debug = DebugSettings(False, False)
    else:
        debug = DebugSettings(
            enable_stall_command=d.boolean("enable_stall_command", False),
            enable_raise_command=d.boolean("enable_raise_command", False),
            enable_planner_fault_command=d.boolean("enable_planner_fault_command", False),
        )
        d.done()

    sd = s.optional_table("systemd")
    notify = True
    if sd is not None:
        notify = sd.boolean("notify", True)
        sd.done()
    s.done()
    return ServiceConfig(
        source=str(path),
        namespace=namespace,
        vehicle=vehicle,  # type: ignore[arg-type]
        gains=gains,  # type: ignore[arg-type]
        planner=planner,  # type: ignore[arg-type]
        estimator=estimator,  # type: ignore[arg-type]
        mocap=mocap,
        control=control,
        mavlink=mavlink,
        zenoh=zenoh_settings,
        mission=mission,
        safety=safety,
        telemetry=telemetry,
        log=log,
        debug=debug,
        systemd_notify=notify,
    )
