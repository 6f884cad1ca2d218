"""The tables of the companion service's settings (``config/companion.toml``): one
settings class per table, each key declared once on its field (:mod:`companion.params`:
range, unit, default, doc), each rule between keys checked by the class that holds the
keys, on construction (:class:`companion.section.RuleError`), so a
``dataclasses.replace`` cannot build a table the file could not. Read together by
:func:`companion.service.config.load_service_config`.

``[safety]``, every threshold of the safety supervisor, is in
:mod:`companion.service.safety_settings`. The comments of the shipped
``config/companion.toml`` are generated from the fields' ``doc=`` (:mod:`companion.config_doc`).

Pure: no I/O library is imported (:mod:`companion.service.safety` relies on it); Zenoh
keys are checked by :mod:`companion.keyexpr`.
"""

from __future__ import annotations

from pathlib import Path

from companion.frames import Vec3
from companion.keyexpr import key_expr_error
from companion.params import (
    boolean,
    check_fields,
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
#: ``[px4] link``: how the service talks to PX4 (companion.io.px4link)
PX4_LINKS = ("mavlink", "zenoh")
#: ``[zenoh] mode`` (companion.io.zenoh_session.SESSION_MODES, which this module does not import)
ZENOH_MODES = ("peer", "client")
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

    namespace: str = string(doc="Zenoh key prefix: <namespace>/cmd, /status, /telemetry, /alive")
    model: str = string(
        default="quadro_xl",
        doc="what the controller is told: config/vehicles/<model>.toml (or a .toml path)",
    )
    gains: str = string(default="default", doc="config/gains/<gains>.toml or a .toml path")
    planner: str = string(default="planner", doc="config/<planner>.toml or a .toml path")
    estimator: str = string(default="estimator", doc="config/<estimator>.toml or a .toml path")

    def __post_init__(self) -> None:
        check_namespace(self, self.namespace)


@settings
class ControlSettings:
    controller: str = string(
        choices=CONTROLLER_NAMES, file_default="paper", doc="paper | geometric (Lee et al.)"
    )
    command_path: str = string(
        choices=COMMAND_PATHS,
        file_default="rates",
        doc="rates: body rates + thrust (SET_ATTITUDE_TARGET, or vehicle_rates_setpoint on "
        "px4.link = zenoh; any PX4); actuators: torque + thrust (vehicle_torque_setpoint + "
        "vehicle_thrust_setpoint on px4.link = zenoh, PX4 1.17+; over MAVLink no PX4 engages "
        "SET_ACTUATOR_CONTROL_TARGET: 1.13 sets no offboard flag for it, 1.14 removed it, "
        "only the simulator's test mode debug.nonpx4_actuator_path); motors: per-motor "
        "outputs (actuator_motors, px4.link = zenoh only)",
    )
    control_rate_hz: float = real(
        10.0,
        1000.0,
        "Hz",
        file_default=100.0,
        doc='trigger = "mocap": the lowest control rate (the clock fallback)',
    )
    planner_rate_hz: float = real(
        1.0, 500.0, "Hz", file_default=50.0, doc="at most control_rate_hz"
    )
    analytic_reference_for_geometric: bool = boolean(
        file_default=True,
        doc="feed the geometric controller the path's analytic reference, as the paper fed "
        "Lee the eight's analytic derivatives (docs/paper.md IV-A)",
    )
    trigger: str = string(
        choices=CONTROL_TRIGGERS,
        default="mocap",
        doc="mocap: the controller runs right after each fused mocap sample (at the mocap's "
        "rate), on the control_rate_hz clock while mocap is late (never less often); the "
        "setpoint leaves ~1 ms after the pose arrives (benchmarks.latency, README); "
        "clock: absolute deadlines at control_rate_hz alone (a sample waits up to one "
        "period for the next tick)",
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
        file_default="udpin://127.0.0.1:14540",
        doc="MAVSDK connection URL. udpin://127.0.0.1:PORT: PX4 SITL or the simulator on "
        "this host, bound to loopback (never udpin://0.0.0.0, every interface: README "
        "'Keeping the flight-controller link private'); on a vehicle the serial link, "
        "serial:///dev/ttyAMA0:921600",
    )
    connect_timeout_s: float = real(
        0.1,
        3600.0,
        "s",
        file_default=30.0,
        doc="no autopilot within this at start-up: exit code 3",
    )
    command_timeout_s: float = real(
        0.1,
        30.0,
        "s",
        file_default=3.0,
        doc="arm / mode / land without an answer after this: the command failed",
    )
    imu_rate_hz: float = real(
        10.0,
        1000.0,
        "Hz",
        file_default=100.0,
        doc="HIGHRES_IMU rate requested from PX4 (the estimator fuses it; 200 Hz costs the "
        "service ~6 % of a core more, measured)",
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
        5.0,
        500.0,
        "Hz",
        file_default=50.0,
        doc="ATTITUDE_QUATERNION rate requested from PX4 (pre-arm and in-flight attitude "
        "agreement)",
    )
    imu_gyro_max_rad_s: float = real(
        1.0,
        100.0,
        "rad/s",
        file_default=35.0,
        doc="an IMU sample with a gyro component above this (the sensor's full scale, 2000 "
        "deg/s), or non-finite, is dropped where it enters (counted in status)",
    )
    imu_accel_max_m_s2: float = real(
        10.0,
        2000.0,
        "m/s^2",
        file_default=160.0,
        doc="... with a specific-force component above this (16 g) is dropped",
    )
    mocap_forward: str = string(
        choices=MOCAP_FORWARD_MODES,
        file_default="vision_position_estimate",
        doc="each mocap pose to PX4 (NED/FRD): vision_position_estimate | odometry | off",
    )
    mocap_forward_max_hz: float = real(
        0.0,
        1000.0,
        "Hz",
        default=50.0,
        doc="poses to PX4 at most this often on average (0: every fused sample); PX4 asks "
        "for vision at 30-50 Hz and its EKF2 drops what comes faster than it fuses "
        "(companion.io.ratelimit.Decimator); the service's own estimator fuses every sample",
    )
    # PX4 as the service needs it (companion.px4_params; `companion px4 check` / `apply`)
    ekf_origin_lat_deg: float = real(
        -90.0,
        90.0,
        "deg",
        default=47.397742,
        doc="EKF global origin sent at start (SET_GPS_GLOBAL_ORIGIN): PX4's Hold needs a "
        "global position, which a mocap-only vehicle has only once its origin is set "
        "(default: PX4 SITL's origin)",
    )
    ekf_origin_lon_deg: float = real(-180.0, 180.0, "deg", default=8.545594)
    ekf_origin_alt_m: float = real(-1000.0, 10000.0, "m", default=488.0)
    px4_instance: int = integer(
        0,
        2,
        "index",
        default=1,
        doc="MAV_<i>_* instance of the companion's link (TELEM2 = 1)",
    )
    px4_has_rc: bool = boolean(
        default=False,
        doc="the vehicle has an RC transmitter; without one `px4 apply` disables stick input "
        "(COM_RC_IN_MODE = 4)",
    )
    px4_ev_delay_ms: float = real(
        0.0, 300.0, "ms", default=10.0, doc="the mocap delay EKF2_EV_DELAY must match (+- 20 ms)"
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
        "frozen and dropped (every real sensor has noise; false for a noise-free "
        "simulated IMU, which can repeat itself in a converged hover: sim run --without "
        "imu_noise)",
    )

    def __post_init__(self) -> None:
        url = self.url
        if url.startswith("udpin://:") or "://" not in url:
            raise RuleError(
                self,
                "url",
                lambda k: (
                    f"{k('url')}: {url!r}: use udpin://127.0.0.1:PORT (MAVSDK rejects udpin://:PORT)"
                ),
            )

    def imu_rate_for(self, command_path: str) -> float:
        """The HIGHRES_IMU rate the service requests for ``command_path``."""
        if command_path in ("actuators", "motors"):
            return self.imu_rate_actuators_hz
        return self.imu_rate_hz


def _ros_namespace_error(ns: str) -> str | None:
    """Why ``ns`` cannot prefix PX4's bridged topics ("" = none, PX4's default)."""
    if ns == "":
        return None
    tokens = ns.split("/")
    for tok in tokens:
        if (
            not tok
            or not (tok[0].isalpha() or tok[0] == "_")
            or not all(c.isalnum() or c == "_" for c in tok)
        ):
            return (
                f"{ns!r}: ROS name tokens of letters, digits and '_', not starting with a "
                "digit, separated by '/', without a leading or trailing '/'"
            )
    return None


@settings
class Px4Settings:
    """``[px4]`` (optional): which link carries setpoints, state and commands to PX4."""

    link: str = string(
        choices=PX4_LINKS,
        default="mavlink",
        doc="mavlink: MAVSDK over [mavlink] url (any PX4); zenoh: PX4's own Zenoh bridge "
        "(src/modules/zenoh, PX4 1.17 or newer: uORB topics in rmw_zenoh form; command_path "
        "actuators = torque + thrust, motors = per-motor outputs); parameters stay on "
        "[mavlink] url either way",
    )
    zenoh_domain_id: int = integer(
        0,
        232,
        "id",
        default=0,
        doc="PX4's ZENOH_DOMAIN_ID (its default 0): the first chunk of every bridged key",
    )
    zenoh_namespace: str = string(
        default="",
        doc='prefix of the bridged topics: "" = PX4\'s /fmu/in/..., /fmu/out/... (its '
        'dds_topics.yaml); "uav1" = /uav1/fmu/... (a mapping PX4\'s `zenoh config` wrote)',
    )
    zenoh_listen: tuple[str, ...] = strings(
        default=[],
        doc="Zenoh locators for a session of the link's own (peer mode); both lists empty: "
        "the service's [zenoh] session. PX4's module connects as a client to "
        "tcp/127.0.0.1:7447 by default (CONFIG_ZENOH_DEFAULT_LOCATOR on POSIX)",
    )
    zenoh_connect: tuple[str, ...] = strings(
        default=[], doc="... locators that session connects to"
    )
    params_over_mavlink: bool = boolean(
        default=True,
        doc="link = zenoh: read PX4's version and parameters over [mavlink] url (PX4's "
        "Zenoh bridge carries no parameters); false: none are read (with "
        'mavlink.px4_param_check = "refuse", no takeoff)',
    )

    def __post_init__(self) -> None:
        why = _ros_namespace_error(self.zenoh_namespace)
        if why is not None:
            raise RuleError(self, "zenoh_namespace", lambda k: f"{k('zenoh_namespace')}: {why}")
        _check_locators(self, ("zenoh_listen", "zenoh_connect"))

    @property
    def own_session(self) -> bool:
        """The link opens a Zenoh session of its own (else it uses the service's)."""
        return bool(self.zenoh_listen or self.zenoh_connect)


def _check_locators(obj: object, names: tuple[str, ...]) -> None:
    """Each of ``names`` is a list of Zenoh locators (``tcp/HOST:PORT``), else a RuleError
    naming the first that is not."""
    bad = [n for n in names if not all("/" in e for e in getattr(obj, n))]
    if bad:
        name = bad[0]
        endpoints = list(getattr(obj, name))
        raise RuleError(
            obj,
            name,
            lambda k: (
                f"{k(name)}: {endpoints!r} must be a list of Zenoh locators "
                "such as 'tcp/127.0.0.1:7447'"
            ),
        )


@settings
class ZenohSettings:
    listen: tuple[str, ...] = strings(
        file_default=[],
        doc="Zenoh locators, tcp/HOST:PORT: where `companion cmd/monitor` and the mocap "
        "bridge connect",
    )
    connect: tuple[str, ...] = strings(
        file_default=[], doc="Zenoh locators, tcp/HOST:PORT, to connect to"
    )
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
        "listens); client: one vehicle of a fleet, a client of a Zenoh router (listen = "
        '[], connect = ["tcp/ROUTER:7447"]; config/fleet/, companion.io.zenoh_session); a'
        " config_file must name the same mode or none",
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
        _check_locators(self, ("listen", "connect"))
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
        0.2,
        20.0,
        "m",
        file_default=1.0,
        doc="`takeoff` without an altitude: this high above the take-off point",
    )
    max_takeoff_altitude_m: float = real(0.2, 50.0, "m", file_default=3.0)
    arrival_tolerance_m: float = real(
        0.01,
        2.0,
        "m",
        file_default=0.1,
        doc="a take-off or goto has arrived within this distance ...",
    )
    arrival_speed_m_s: float = real(
        0.01, 2.0, "m/s", file_default=0.15, doc="... and below this speed"
    )
    arrival_settled_tolerance_m: float = real(
        0.01,
        5.0,
        "m",
        file_default=0.3,
        doc="or: slower than arrival_speed_m_s within this distance ...",
    )
    arrival_settle_s: float = real(
        0.0,
        30.0,
        "s",
        file_default=1.0,
        doc="... for this long (a controller without integral keeps an offset)",
    )
    land_speed_m_s: float = real(
        0.05, 3.0, "m/s", file_default=0.5, doc="`land`: descent in offboard at this rate"
    )
    touchdown_height_m: float = real(
        0.0,
        1.0,
        "m",
        file_default=0.06,
        doc="below this height above the take-off point: touchdown",
    )
    spool_down_s: float = real(
        0.0,
        5.0,
        "s",
        file_default=0.5,
        doc="at touchdown the thrust ramps to zero over this, then disarm",
    )
    disarm_timeout_s: float = real(
        0.5,
        60.0,
        "s",
        file_default=5.0,
        doc="touchdown, not disarmed after this: PX4 Land is asked to finish",
    )
    prestream_s: float = real(
        1.0,
        10.0,
        "s",
        file_default=1.2,
        doc="setpoints streamed before offboard is requested (PX4 v1.15 needs only one newer "
        "than COM_OF_LOSS_T; older PX4 documentation asks for more than 1 s, which this keeps)",
    )
    offboard_start_timeout_s: float = real(0.5, 30.0, "s", file_default=5.0)
    takeoff_timeout_s: float = real(
        1.0, 120.0, "s", file_default=15.0, doc="take-off must reach its height within this"
    )
    path_approach_timeout_s: float = real(
        1.0,
        120.0,
        "s",
        file_default=15.0,
        doc="`path`: time allowed to reach the path's start point",
    )
    path_max_speed_m_s: float = real(0.05, 10.0, "m/s", file_default=2.0)
    path_max_duration_s: float = real(1.0, 3600.0, "s", file_default=600.0)
    figure8_center_enu_m: Vec3 = vector(
        -1e3,
        1e3,
        "m",
        file_default=[0.0, 0.0, 1.017037],
        doc="default centre of `path name=figure8`: docs/paper.md eq. (40)'s c; the eight "
        "starts at 1.5 m",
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
class TelemetrySettings:
    rate_hz: float = real(0.5, 200.0, "Hz", file_default=20.0, doc="<namespace>/telemetry JSON")


@settings
class OverloadSettings:
    """``[overload]`` (optional): the control loop's overload detector
    (:mod:`companion.service.overload`): when the service cannot keep its deadlines (a slow
    core, a CPU quota, a noisy neighbour) it first sheds load, then hands the vehicle to PX4
    (Hold, then Land; fault row 29)."""

    enabled: bool = boolean(
        default=True, doc="false: the detector only measures (telemetry), never sheds or acts"
    )
    late_tick_s: float = real(
        0.0,
        1.0,
        "s",
        lo_open=True,
        default=0.005,
        doc="a control tick this much later than its deadline (its trigger, or one control "
        "period after the last tick) is late; a gap of a whole period or more is late too",
    )
    window_s: float = real(0.02, 5.0, "s", default=0.25, doc="the late share is measured over this")
    late_fraction: float = real(
        0.0,
        1.0,
        "1",
        lo_open=True,
        default=0.3,
        doc="overloaded: at least this share of the window's time spent late (a tick stands for "
        "the time since the previous one); clear again below half of it",
    )
    min_late_ticks: int = integer(
        1,
        1000,
        "ticks",
        default=3,
        doc="... and at least this many late ticks in the window, or in a row (one long stall "
        "is the setpoint watchdog's)",
    )
    shed_after_s: float = real(
        0.0,
        5.0,
        "s",
        default=0.25,
        doc="overloaded this long: shed load (flight-log detail, telemetry rate, MPC rate)",
    )
    handover_after_s: float = real(
        0.0,
        30.0,
        "s",
        default=0.5,
        doc="still overloaded this long after shedding began: hand the vehicle to PX4 (Hold, "
        "then Land after safety.hold_before_land_s); more than window_s",
    )
    recover_after_s: float = real(
        0.0, 600.0, "s", default=2.0, doc="clear this long: stop shedding"
    )
    log_keep_one_in: int = integer(
        1,
        1000,
        "records",
        default=5,
        doc="shedding: of the flight log's per-sample and per-tick records (/mocap, /timing, "
        "/estimate, /reference, /command) one in this many is written",
    )
    telemetry_rate_hz: float = real(
        0.1,
        200.0,
        "Hz",
        default=5.0,
        doc="shedding: telemetry at this rate (at most [telemetry]'s)",
    )
    planner_keep_one_in: int = integer(
        1, 100, "steps", default=2, doc="shedding: one MPC step in this many planner periods"
    )

    def __post_init__(self) -> None:
        check_fields(self)  # built in code too (the detector's tests)
        if not self.handover_after_s > self.window_s:
            raise RuleError(
                self,
                "handover_after_s",
                lambda k: (
                    f"{k('handover_after_s')}: {self.handover_after_s} must be > "
                    f"{k('window_s')} = {self.window_s} (s): the window must show the "
                    "shedding's effect before the service hands over"
                ),
            )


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
    total_burst: int = integer(
        1, 100000, "commands", default=200, doc="... in a burst (bounds forged ids)"
    )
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


#: ``[log] when_full`` (companion.log.writer.WHEN_FULL, which this module does not import)
LOG_WHEN_FULL = ("delete_oldest", "stop")


def _absolute_or_none(log_dir: str) -> Path | None:
    # relative to the working directory (systemd: WorkingDirectory=), "" = no log
    return Path(log_dir).absolute() if log_dir else None


@settings
class LogSettings:
    dir: Path | None = string(
        file_default="logs",
        convert=_absolute_or_none,
        doc='MCAP flight logs (relative to the working directory); "" (None): no flight log',
    )
    flush_interval_s: float = real(
        0.05,
        10.0,
        "s",
        file_default=1.0,
        doc="chunk + fsync period: a crash loses at most this much",
    )
    # size cap and disk full (companion/log/writer.py: "Size cap, rotation, disk full")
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
        doc="at max_total_mb: delete_oldest (of this flight's files, keep the newest) | stop "
        "(logging)",
    )
    min_free_mb: float = real(
        0.0,
        1e6,
        "MiB",
        file_default=50.0,
        doc="less free space on the log's disk: stop logging, resume with 1 MiB more (PX4's "
        "logger refuses to log when its SD card is this full)",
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
        file_default=False, doc="`debug-stall S` blocks the control loop S seconds"
    )
    enable_raise_command: bool = boolean(
        file_default=False, doc="`debug-raise` raises inside the control task"
    )
    enable_planner_fault_command: bool = boolean(
        default=False, doc="`debug-planner fail|nan|infeasible N`: planner failures"
    )
    nonpx4_actuator_path: bool = boolean(
        default=False,
        doc='fly command_path = "actuators" on the simulator\'s non-PX4 test mode (sim run '
        "--nonpx4-actuator-offboard); no real PX4 engages that path over MAVLink",
    )


@settings
class SystemdSettings:
    """``[systemd]`` (optional)."""

    notify: bool = boolean(
        default=True, doc="READY=1 / WATCHDOG=1 on $NOTIFY_SOCKET when it is set"
    )
