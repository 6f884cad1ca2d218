"""The tables of the companion service's settings (``config/companion.toml``): one
settings class per table, each key declared once on its field (:mod:`companion.params`:
range, unit, default, doc), each rule between keys checked by the class that holds the
keys, on construction (:class:`companion.section.RuleError`), so a
``dataclasses.replace`` cannot build a table the file could not. Read together by
:func:`companion.service.config.load_service_config`.

Every threshold of the safety supervisor lives here (``[safety]``) so the fault matrix
(issue 6) can tighten or loosen each one without code changes. The comments of the shipped
``config/companion.toml`` are generated from the fields' ``doc=`` (:mod:`companion.config_doc`).

Pure: no I/O library is imported (:mod:`companion.service.safety` relies on it); Zenoh
keys are checked by :mod:`companion.keyexpr`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.frames import Vec3
from companion.keyexpr import key_expr_error
from companion.params import (
    boolean,
    degrees,
    integer,
    real,
    settings,
    string,
    strings,
    vector,
)
from companion.pipeline import COMMAND_PATHS, CONTROLLER_NAMES
from companion.section import RuleError

MOCAP_FORWARD_MODES = ("vision_position_estimate", "odometry", "off")
#: ``[zenoh] mode`` (companion.io.zenoh_session.SESSION_MODES, which this module does not import)
ZENOH_MODES = ("peer", "client")
FENCE_GOTO_ACTIONS = ("clamp", "refuse")
CONTROL_TRIGGERS = ("clock", "mocap")

# The settings classes below are built by load_service_config (and by tests, with
# dataclasses.replace). Keys with file_default= may be left out of the file, but their
# constructor arguments stay required, as they were before the declarations moved onto
# the fields.


def check_namespace(owner: object, ns: str) -> None:
    """The vehicle's namespace is a Zenoh key prefix (``[vehicle] namespace``)."""
    if not ns or any(c in ns for c in "*$?# ") or ns.startswith("/") or ns.endswith("/"):
        raise RuleError(
            owner,
            "namespace",
            lambda k: (
                f"{k('namespace')}: {ns!r} is not a Zenoh key prefix "
                "(no wildcards, spaces, '/' ends)"
            ),
        )
    why = key_expr_error(ns)
    if why is not None:
        raise RuleError(
            owner, "namespace", lambda k: f"{k('namespace')}: {ns!r} is not a Zenoh key: {why}"
        )


@settings
class VehicleFiles:
    """``[vehicle]``: the namespace and the files of what the controller is told."""

    namespace: str = string(doc="Zenoh key prefix: <namespace>/cmd, /status, /telemetry")
    model: str = string(default="quadro_xl", doc="config/vehicles/<model>.toml or a .toml path")
    gains: str = string(default="default", doc="config/gains/<gains>.toml or a .toml path")
    planner: str = string(default="planner", doc="config/<planner>.toml or a .toml path")
    estimator: str = string(default="estimator", doc="config/<estimator>.toml or a .toml path")

    def __post_init__(self) -> None:
        check_namespace(self, self.namespace)


@settings
class ControlSettings:
    controller: str = string(choices=CONTROLLER_NAMES, file_default="paper")
    command_path: str = string(choices=COMMAND_PATHS, file_default="rates")
    control_rate_hz: float = real(10.0, 1000.0, "Hz", file_default=100.0)
    planner_rate_hz: float = real(
        1.0, 500.0, "Hz", file_default=50.0, doc="at most control_rate_hz"
    )
    analytic_reference_for_geometric: bool = boolean(
        file_default=True,
        doc="feed the geometric controller the path's analytic reference (docs/paper.md IV-A)",
    )
    trigger: str = string(
        choices=CONTROL_TRIGGERS,
        default="mocap",
        doc="mocap: the controller runs right after each fused mocap sample, and on the "
        "clock at control_rate_hz while mocap is late (never less often); clock: on "
        "absolute deadlines at control_rate_hz alone (benchmarks.latency)",
    )
    slow_link_rtt_s: float = real(
        0.0,
        1.0,
        "s",
        default=0.03,
        doc="link round trip (TIMESYNC) or twice PX4's IMU lateness above this for 0.1 s: "
        "the rates path sends attitude setpoints instead (0 disables; fault row 12)",
    )
    slow_link_predict_s: float = real(
        0.0,
        0.2,
        "s",
        default=0.045,
        doc="in that mode the controller runs on the estimate and reference this far ahead",
    )

    def __post_init__(self) -> None:
        if self.planner_rate_hz > self.control_rate_hz:
            raise RuleError(
                self,
                "planner_rate_hz",
                lambda k: f"{k('planner_rate_hz')}: must not exceed {k('control_rate_hz')}",
            )


@settings
class MavlinkSettings:
    url: str = string(
        file_default="udpin://0.0.0.0:14540", doc="MAVSDK connection URL (udpin://0.0.0.0:PORT)"
    )
    connect_timeout_s: float = real(
        0.1,
        3600.0,
        "s",
        file_default=30.0,
        doc="wait this long for an autopilot at start-up (then exit 3)",
    )
    command_timeout_s: float = real(
        0.1,
        30.0,
        "s",
        file_default=3.0,
        doc="an arm/mode/land command without an answer fails after this",
    )
    imu_rate_hz: float = real(
        10.0, 1000.0, "Hz", file_default=100.0, doc="HIGHRES_IMU rate requested from PX4"
    )
    imu_rate_actuators_hz: float = real(
        10.0,
        1000.0,
        "Hz",
        file_default=200.0,
        doc="... on the actuators path, whose attitude loop closes on the companion's "
        "estimate of the rates (at 100 Hz the newest sample is up to 10 ms old: the "
        "lockstep's actuator path diverges)",
    )
    attitude_rate_hz: float = real(
        5.0, 500.0, "Hz", file_default=50.0, doc="ATTITUDE_QUATERNION rate requested from PX4"
    )
    imu_gyro_max_rad_s: float = real(
        1.0,
        100.0,
        "rad/s",
        file_default=35.0,
        doc="an IMU sample with a gyro component above this (the sensor's full scale) is dropped",
    )
    imu_accel_max_m_s2: float = real(
        10.0,
        2000.0,
        "m/s^2",
        file_default=160.0,
        doc="an IMU sample with a specific-force component above this is dropped",
    )
    mocap_forward: str = string(
        choices=MOCAP_FORWARD_MODES, file_default="vision_position_estimate"
    )
    # PX4 as the service needs it (companion.px4_params; `companion px4 check` / `apply`)
    ekf_origin_lat_deg: float = real(
        -90.0,
        90.0,
        "deg",
        default=47.397742,
        doc="EKF global origin sent at start (SET_GPS_GLOBAL_ORIGIN): PX4's Hold needs a "
        "global position, which a mocap-only vehicle has only once its origin is set",
    )
    ekf_origin_lon_deg: float = real(-180.0, 180.0, "deg", default=8.545594)
    ekf_origin_alt_m: float = real(-1000.0, 10000.0, "m", default=488.0)
    px4_instance: int = integer(
        0, 2, "index", default=1, doc="the MAVLink instance (MAV_<i>_*) the companion is wired to"
    )
    px4_has_rc: bool = boolean(default=False, doc="the vehicle has an RC transmitter")
    px4_ev_delay_ms: float = real(
        0.0, 300.0, "ms", default=10.0, doc="the mocap delay EKF2_EV_DELAY must match"
    )
    px4_param_check: str = string(
        choices=("refuse", "warn"),
        default="refuse",
        doc="refuse: no takeoff while a dangerous PX4 parameter is wrong; warn: say so only",
    )
    # ingest checks of PX4's streams (companion.io.px4, fault row 26)
    px4_stamp_max_jump_s: float = real(
        0.05,
        60.0,
        "s",
        default=0.5,
        doc="a HIGHRES_IMU / ATTITUDE_QUATERNION stamp that advanced this much more than its "
        "arrival did is dropped (time_jump); stamps that go back are dropped too",
    )
    px4_stamp_confirm_samples: int = integer(
        1,
        1000,
        "samples",
        default=10,
        doc="this many dropped samples agreeing with each other: PX4's clock stepped for good, "
        "the stream is followed again",
    )
    px4_quat_norm_tolerance: float = real(
        1e-6, 0.5, "1", default=0.01, doc="|q| of PX4's attitude off 1 by more: dropped"
    )
    px4_position_max_m: float = real(
        1.0, 1e6, "m", default=1000.0, doc="LOCAL_POSITION_NED beyond this (per axis): dropped"
    )
    px4_velocity_max_m_s: float = real(
        0.1, 1000.0, "m/s", default=50.0, doc="... its velocity beyond this (per axis): dropped"
    )
    px4_frozen_check: bool = boolean(
        default=True,
        doc="in the air, a sample repeating its stream's last values to the last bit is "
        "frozen and dropped (every real sensor has noise; false for a noise-free simulated "
        "IMU, which can repeat itself in a converged hover)",
    )

    def __post_init__(self) -> None:
        url = self.url
        if url.startswith("udpin://:") or "://" not in url:
            raise RuleError(
                self,
                "url",
                lambda k: (
                    f"{k('url')}: {url!r}: use udpin://0.0.0.0:PORT (MAVSDK rejects udpin://:PORT)"
                ),
            )

    def imu_rate_for(self, command_path: str) -> float:
        """The HIGHRES_IMU rate the service requests for ``command_path``."""
        return self.imu_rate_actuators_hz if command_path == "actuators" else self.imu_rate_hz


@settings
class ZenohSettings:
    listen: tuple[str, ...] = strings(file_default=[], doc="Zenoh locators, tcp/HOST:PORT")
    connect: tuple[str, ...] = strings(file_default=[], doc="Zenoh locators, tcp/HOST:PORT")
    #: a path relative to the config file, "" = none (None); resolved by the loader
    config_file: Path | None = string(
        file_default="",
        doc="optional Zenoh JSON5 config file (authentication, TLS, access control); when "
        "set, listen/connect above are applied on top of it",
    )
    mode: str = string(
        choices=ZENOH_MODES,
        default="peer",
        doc="peer: vehicles, ground stations and the mocap bridge meet directly (the vehicle "
        "listens); client: the session connects to a Zenoh router (connect = the router, "
        "listen = []), as every vehicle of a fleet does (companion.io.zenoh_session); a "
        "config_file must name the same mode or none",
    )
    connect_timeout_s: float = real(
        0.0,
        3600.0,
        "s",
        default=10.0,
        doc="client mode: wait this long for the router at start-up, then exit 1 (systemd "
        "restarts the service); once connected, a lost router is reconnected to for good",
    )

    def __post_init__(self) -> None:
        not_locators = [
            n for n in ("listen", "connect") if not all("/" in e for e in getattr(self, n))
        ]
        if not_locators:
            name = not_locators[0]
            endpoints = list(getattr(self, name))
            raise RuleError(
                self,
                name,
                lambda k: (
                    f"{k(name)}: {endpoints!r} must be a list of Zenoh locators "
                    "such as 'tcp/127.0.0.1:7447'"
                ),
            )
        if self.mode == "client":
            listen = list(self.listen)
            if listen:
                raise RuleError(
                    self,
                    "listen",
                    lambda k: (
                        f"{k('listen')}: {listen!r}: a Zenoh client does not listen "
                        '(mode = "client" connects to a router); set listen = []'
                    ),
                )
            if not self.connect and self.config_file is None:
                raise RuleError(
                    self,
                    "connect",
                    lambda k: (
                        f'{k("connect")}: mode = "client" needs the router\'s endpoint, '
                        'e.g. ["tcp/HOST:7447"]'
                    ),
                )


@settings
class MissionSettings:
    takeoff_altitude_m: float = real(
        0.2, 20.0, "m", file_default=1.0, doc="default `takeoff` height above the take-off point"
    )
    max_takeoff_altitude_m: float = real(0.2, 50.0, "m", file_default=3.0)
    arrival_tolerance_m: float = real(
        0.01, 2.0, "m", file_default=0.1, doc="a goto/take-off is done within this distance ..."
    )
    arrival_speed_m_s: float = real(
        0.01, 2.0, "m/s", file_default=0.15, doc="... and below this speed"
    )
    arrival_settled_tolerance_m: float = real(
        0.01,
        5.0,
        "m",
        file_default=0.3,
        doc="or: slower than that for arrival_settle_s within this",
    )
    arrival_settle_s: float = real(0.0, 30.0, "s", file_default=1.0)
    land_speed_m_s: float = real(
        0.05, 3.0, "m/s", file_default=0.5, doc="descent rate of `land` (offboard)"
    )
    touchdown_height_m: float = real(
        0.0,
        1.0,
        "m",
        file_default=0.06,
        doc="below this height above the take-off point: touchdown",
    )
    spool_down_s: float = real(
        0.0, 5.0, "s", file_default=0.5, doc="thrust ramp to zero at touchdown"
    )
    disarm_timeout_s: float = real(
        0.5,
        60.0,
        "s",
        file_default=5.0,
        doc="touchdown -> disarmed; after it PX4 Land is asked to finish",
    )
    prestream_s: float = real(
        1.0,
        10.0,
        "s",
        file_default=1.2,
        doc="idle setpoints streamed before offboard is requested (PX4 v1.15 needs only one "
        "newer than COM_OF_LOSS_T; older PX4 documentation asks > 1 s, which this keeps)",
    )
    offboard_start_timeout_s: float = real(0.5, 30.0, "s", file_default=5.0)
    takeoff_timeout_s: float = real(
        1.0, 120.0, "s", file_default=15.0, doc="take-off must reach its height within this"
    )
    path_approach_timeout_s: float = real(
        1.0, 120.0, "s", file_default=15.0, doc="flying to a path's start point"
    )
    path_max_speed_m_s: float = real(0.05, 10.0, "m/s", file_default=2.0)
    path_max_duration_s: float = real(1.0, 3600.0, "s", file_default=600.0)
    figure8_center_enu_m: Vec3 = vector(
        -1e3,
        1e3,
        "m",
        file_default=[0.0, 0.0, 1.017037],
        doc="default centre of `path name=figure8`",
    )
    figure8_yaw_enu_rad: float = degrees(-180.0, 180.0, key="figure8_yaw_enu_deg", file_default=0.0)

    def __post_init__(self) -> None:
        if self.takeoff_altitude_m > self.max_takeoff_altitude_m:
            raise RuleError(
                self,
                "takeoff_altitude_m",
                lambda k: (
                    f"{k('takeoff_altitude_m')}: must not exceed {k('max_takeoff_altitude_m')}"
                ),
            )


@settings
class SafetySettings:
    # mocap freshness (age of the last accepted sample, receiver monotonic clock)
    mocap_stale_s: float = real(
        0.01, 5.0, "s", file_default=0.15, doc="flagged stale (task continues on the estimate)"
    )
    mocap_hold_after_s: float = real(
        0.01, 10.0, "s", file_default=0.5, doc="suspend the task, hold on the estimate"
    )
    mocap_land_after_s: float = real(0.02, 30.0, "s", file_default=2.0, doc="still stale: PX4 Land")
    mocap_resume_after_s: float = real(
        0.0, 10.0, "s", file_default=0.2, doc="fresh again for this long: resume"
    )
    mocap_frozen_after_s: float = real(
        0.02,
        10.0,
        "s",
        file_default=0.2,
        doc="identical poses for this long, vehicle moving: frozen",
    )
    frozen_gyro_rad_s: float = real(
        0.0,
        10.0,
        "rad/s",
        file_default=0.03,
        doc="|gyro| above this: PX4's IMU says the vehicle moves",
    )
    frozen_accel_m_s2: float = real(
        0.0, 50.0, "m/s^2", file_default=0.3, doc="||f| - g| above this: moving"
    )
    # pre-arm and in-flight attitude agreement, mocap vs PX4
    prearm_tilt_tolerance_rad: float = degrees(
        0.5, 180.0, key="prearm_tilt_tolerance_deg", file_default=10.0
    )
    prearm_yaw_tolerance_rad: float = degrees(
        0.5,
        180.0,
        key="prearm_yaw_tolerance_deg",
        file_default=20.0,
        doc="180 deg disables the yaw part (PX4 fuses vision yaw)",
    )
    divergence_tilt_rad: float = degrees(
        1.0, 180.0, key="divergence_tilt_deg", file_default=20.0, doc="in flight"
    )
    divergence_yaw_rad: float = degrees(1.0, 180.0, key="divergence_yaw_deg", file_default=30.0)
    divergence_s: float = real(
        0.0,
        10.0,
        "s",
        file_default=0.2,
        doc="disagreement for this long in flight: hold then land",
    )
    prearm_height_range_m: tuple[float, float] = vector(
        -1e4,
        1e4,
        "m",
        length=2,
        as_tuple=True,
        file_default=[-0.1, 0.5],
        doc="on the ground before take-off the mocap height must lie in [low, high] (the "
        "mocap origin on the floor, z up: a NED/ENU mix-up flips the sign of the height)",
    )
    max_estimator_resets_in_flight: int = integer(
        0,
        100,
        "resets",
        file_default=1,
        doc="estimator resets that moved the estimate by more than 0.25 m (a moved mocap "
        "frame, a re-identified body, a frame mix-up) tolerated in one flight; one more aborts",
    )
    # limits
    max_tilt_rad: float = degrees(
        5.0,
        89.0,
        key="max_tilt_deg",
        file_default=60.0,
        doc="attitude (estimate) beyond this for limit_persist_s: abort",
    )
    max_body_rate_rad_s: float = real(
        0.1, 50.0, "rad/s", file_default=6.0, doc="commanded rates are clamped to this"
    )
    abort_body_rate_rad_s: float = real(
        0.1,
        100.0,
        "rad/s",
        file_default=12.0,
        doc="measured rate beyond this for limit_persist_s: abort",
    )
    limit_persist_s: float = real(0.0, 10.0, "s", file_default=0.3)
    thrust_min: float = real(
        0.0,
        1.0,
        "1",
        file_default=0.05,
        doc="commanded normalised thrust clamped into [min, max] in flight",
    )
    thrust_max: float = real(0.0, 1.0, "1", file_default=0.95)
    max_nonfinite_outputs: int = integer(
        1, 1000, "commands", file_default=5, doc="consecutive non-finite commands before abort"
    )
    saturation_land_after_s: float = real(
        0.0,
        60.0,
        "s",
        file_default=1.5,
        doc="thrust demand at thrust_max (or a motor at full output) this long in flight: "
        "land (more mass than the motors carry, a weak rotor; 0 disables)",
    )
    # local geofence (world ENU box)
    fence_min_enu_m: Vec3 = vector(-1e4, 1e4, "m", file_default=[-3.0, -3.0, -0.2])
    fence_max_enu_m: Vec3 = vector(-1e4, 1e4, "m", file_default=[3.0, 3.0, 3.0])
    fence_margin_m: float = real(
        0.0, 10.0, "m", file_default=0.3, doc="estimate further outside than this: abort"
    )
    fence_goto: str = string(choices=FENCE_GOTO_ACTIONS, file_default="refuse")
    # link, watchdog, failsafe sequence
    px4_telemetry_timeout_s: float = real(
        0.05,
        10.0,
        "s",
        file_default=0.5,
        doc="PX4 attitude/IMU older than this: not flowing",
    )
    setpoint_watchdog_s: float = real(
        0.02,
        5.0,
        "s",
        file_default=0.2,
        doc="control loop silent this long: the watchdog thread holds",
    )
    setpoint_watchdog_stall_grace_s: float = real(
        0.0,
        1.0,
        "s",
        file_default=0.1,
        doc="the watchdog thread itself woke late (the whole process was stalled): the loop "
        "gets this plus the lateness after the stall before the trip (0: trip at once)",
    )
    watchdog_then_land: bool = boolean(file_default=True)
    hold_before_land_s: float = real(
        0.0, 60.0, "s", file_default=2.0, doc="abort: PX4 Hold for this long, then PX4 Land"
    )
    # bad data from PX4 (every sample of its IMU or attitude dropped at the ingest, while
    # they keep coming: fault row 26)
    px4_data_hold_after_s: float = real(
        0.05,
        10.0,
        "s",
        default=0.5,
        doc="suspend the task and hold on the estimate (mocap only); with mocap stale too: "
        "PX4 Land",
    )
    px4_data_land_after_s: float = real(
        0.1, 600.0, "s", default=5.0, doc="still bad: PX4 Land (the autopilot is suspect)"
    )
    px4_data_resume_after_s: float = real(
        0.0, 30.0, "s", default=1.0, doc="good again this long: resume (as after mocap)"
    )

    def __post_init__(self) -> None:
        lo, hi = self.prearm_height_range_m
        if not hi > lo:
            raise RuleError(
                self,
                "prearm_height_range_m",
                lambda k: (
                    f"{k('prearm_height_range_m')}: [{lo}, {hi}] must be [low, high] "
                    "with high > low"
                ),
            )
        out_of_order = [o for o in _SAFETY_ORDER if getattr(self, o[1]) <= getattr(self, o[0])]
        if out_of_order:
            lo_key, hi_key, why = out_of_order[0]
            lo_s, hi_s = getattr(self, lo_key), getattr(self, hi_key)
            raise RuleError(
                self,
                hi_key,
                lambda k: f"{k(hi_key)}: {hi_s} must be > {k(lo_key)} = {lo_s} (s): {why}",
            )
        if not np.all(self.fence_max_enu_m > self.fence_min_enu_m):
            raise RuleError(
                self,
                "fence_max_enu_m",
                lambda k: (
                    f"{k('fence_max_enu_m')}: must exceed {k('fence_min_enu_m')} on every axis"
                ),
            )
        if self.thrust_max <= self.thrust_min:
            raise RuleError(
                self, "thrust_max", lambda k: f"{k('thrust_max')}: must exceed {k('thrust_min')}"
            )
        if self.abort_body_rate_rad_s < self.max_body_rate_rad_s:
            raise RuleError(
                self,
                "abort_body_rate_rad_s",
                lambda k: f"{k('abort_body_rate_rad_s')}: must be >= {k('max_body_rate_rad_s')}",
            )


#: ``(earlier, later, why)``: a later stage of a failsafe must come after the earlier one
_SAFETY_ORDER = (
    ("mocap_stale_s", "mocap_hold_after_s", "the service would hold before noticing"),
    ("mocap_hold_after_s", "mocap_land_after_s", "it would land before holding"),
    ("px4_data_hold_after_s", "px4_data_land_after_s", "it would land before holding"),
)


@settings
class TelemetrySettings:
    rate_hz: float = real(0.5, 200.0, "Hz", file_default=20.0)


@settings
class CommandSettings:
    """``[commands]`` (optional): rate limits of the ``<ns>/cmd`` and ``<ns>/status``
    queries, per source (companion.io.ratelimit; fault row 28). A query over its limit is
    answered at once from Zenoh's thread: a command with ``accepted: false, reason: "rate
    limited ..."``, a status with the last status built."""

    rate_hz: float = real(0.1, 1000.0, "1/s", default=20.0, doc="commands per source")
    burst: int = integer(1, 10000, "commands", default=40, doc="... in a burst")
    total_rate_hz: float = real(
        0.1, 10000.0, "1/s", default=100.0, doc="commands from all sources together"
    )
    total_burst: int = integer(1, 100000, "commands", default=200)
    status_rate_hz: float = real(0.1, 1000.0, "1/s", default=20.0, doc="status per source")
    status_burst: int = integer(1, 10000, "queries", default=40)
    status_total_rate_hz: float = real(
        0.1, 10000.0, "1/s", default=50.0, doc="status built from all sources together"
    )
    status_total_burst: int = integer(1, 100000, "queries", default=100)
    max_sources: int = integer(
        1,
        10000,
        "sources",
        default=64,
        doc="sources tracked (Zenoh session ids); the least recently seen is forgotten",
    )


#: ``[log] when_full`` (companion.flightlog.WHEN_FULL, which this module does not import)
LOG_WHEN_FULL = ("delete_oldest", "stop")


def _absolute_or_none(log_dir: str) -> Path | None:
    # relative to the working directory (systemd: WorkingDirectory=), "" = no log
    return Path(log_dir).absolute() if log_dir else None


@settings
class LogSettings:
    dir: Path | None = string(
        file_default="logs",
        convert=_absolute_or_none,
        doc="MCAP flight logs (relative to the working directory); '' (None): no flight log",
    )
    flush_interval_s: float = real(0.05, 10.0, "s", file_default=1.0)
    # size cap and disk full (companion.flightlog: "Size cap, rotation, disk full")
    max_file_mb: float = real(
        1.0,
        1e6,
        "MiB",
        file_default=100.0,
        doc="a file is finished (summary, footer) and the next one started (<name>-002.mcap, "
        "...) before it would pass this",
    )
    max_total_mb: float = real(
        0.0,
        1e7,
        "MiB",
        file_default=2048.0,
        doc="cap over one flight's files (0: none); at least twice max_file_mb",
    )
    when_full: str = string(
        choices=LOG_WHEN_FULL,
        file_default="delete_oldest",
        doc="at max_total_mb: delete the flight's oldest file (keep the newest), or stop logging",
    )
    min_free_mb: float = real(
        0.0,
        1e6,
        "MiB",
        file_default=50.0,
        doc="less free space on the log's disk: stop logging (resume with 1 MiB more)",
    )
    retry_s: float = real(
        0.5,
        600.0,
        "s",
        file_default=5.0,
        doc="logging stopped (disk full, write error): look for room this often",
    )

    def __post_init__(self) -> None:
        total, file = self.max_total_mb, self.max_file_mb
        if 0 < total < 2 * file:
            raise RuleError(
                self,
                "max_total_mb",
                lambda k: (
                    f"{k('max_total_mb')}: {total:g} MiB must be at least twice "
                    f"{k('max_file_mb')} ({file:g} MiB), or 0 for no cap"
                ),
            )


@settings
class DebugSettings:
    enable_stall_command: bool = boolean(
        file_default=False, doc="`debug-stall S`: block the control loop S seconds"
    )
    enable_raise_command: bool = boolean(
        file_default=False, doc="`debug-raise`: raise inside the control task"
    )
    enable_planner_fault_command: bool = boolean(
        default=False, doc="`debug-planner KIND N`: planner failures"
    )


@settings
class SystemdSettings:
    """``[systemd]`` (optional)."""

    notify: bool = boolean(default=True, doc="READY=1 / WATCHDOG=1 on $NOTIFY_SOCKET")
