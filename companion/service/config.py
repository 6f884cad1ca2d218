"""The companion service's settings (``config/companion.toml``), range-checked.

Each key is declared once, on its settings field (:mod:`companion.params`: range, unit,
default, doc) and read with :class:`companion.config.Section`: a missing, mistyped,
out-of-range or unknown key raises :class:`companion.config.ConfigError` naming the file and
the dotted key, e.g.::

    config/companion.toml: safety.mocap_hold_after_s: 0.05 must be > safety.mocap_stale_s
        = 0.15 (s): the service would hold before noticing

The tables, their keys and the rules between keys are declared in
:mod:`companion.service.settings`; this module reads the file, its parts (the vehicle,
gain, planner and estimator files) and builds :class:`ServiceConfig`.

Pure: it reads files, and no I/O library is imported (:mod:`companion.service.safety`
relies on it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from companion.config import (
    CONFIG_DIR,
    EstimatorParams,
    GainSet,
    PlannerParams,
    VehicleParams,
    load_estimator,
    load_gains,
    load_planner,
    load_vehicle,
)
from companion.io.rmw_zenoh import Ros2Settings
from companion.mocap_config import MocapIngestConfig
from companion.params import load, read_field
from companion.section import ConfigError, Section
from companion.service.safety_settings import SafetySettings
from companion.service.settings import (
    CommandSettings,
    ControlSettings,
    DebugSettings,
    LogSettings,
    MavlinkSettings,
    MissionSettings,
    OverloadSettings,
    Px4Settings,
    SystemdSettings,
    TelemetrySettings,
    VehicleFiles,
    ZenohSettings,
    check_namespace,
)

DEFAULT_CONFIG = CONFIG_DIR / "companion.toml"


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
    #: [ros2] (optional): odometry to ROS 2 the rmw_zenoh way (companion.io.rmw_zenoh)
    ros2: Ros2Settings
    #: [commands] (optional): rate limits of the command and status queries
    commands: CommandSettings
    #: [overload] (optional): the control loop's overload detector (shed, then hand over)
    overload: OverloadSettings
    #: [px4] (optional): which link carries the setpoints (MAVLink, or PX4's Zenoh bridge)
    px4: Px4Settings = field(default_factory=Px4Settings)

    def __post_init__(self) -> None:
        check_namespace(self, self.namespace)


#: The settings class of each table of the file (:mod:`companion.config_doc` writes the
#: comments of their keys).
TABLES: dict[str, type] = {
    "vehicle": VehicleFiles,
    "control": ControlSettings,
    "mavlink": MavlinkSettings,
    "px4": Px4Settings,
    "mocap": MocapIngestConfig,
    "zenoh": ZenohSettings,
    "mission": MissionSettings,
    "safety": SafetySettings,
    "telemetry": TelemetrySettings,
    "commands": CommandSettings,
    "overload": OverloadSettings,
    "ros2": Ros2Settings,
    "log": LogSettings,
    "debug": DebugSettings,
    "systemd": SystemdSettings,
}


#: where in a ``config/`` folder each ``[vehicle]`` file named by a bare name is
_FOLDERS = {"model": "vehicles", "gains": "gains", "planner": "", "estimator": ""}


def _resolve(s: Section, name: str, value: str, top: Path | None = None) -> str | Path:
    """A ``.toml`` path is taken relative to the config file the key is in. A bare name of
    a ``[vehicle]`` file is looked for beside that file as in ``config/``
    (``vehicles/<model>.toml``, ``gains/<gains>.toml``, ``<planner>.toml``; a key left to its
    default: beside ``top``, the file loaded), so a copy of the repository's ``config/``
    folder (an onboard install's ``/etc/companion``) reads its own files; else the loaders
    look it up in the project's ``config/``."""
    if value.endswith(".toml"):
        p = Path(value)
        return p if p.is_absolute() else (Path(s.source_of(name)).resolve().parent / p)
    folder = _FOLDERS.get(name)
    origin = Path(s.source_of(name)) if s.has(name) else top
    if folder is not None and origin is not None:
        here = origin.resolve().parent / folder / f"{value}.toml"
        if here.is_file():
            return here
    return value


_Part = TypeVar("_Part")


def _load_part(
    s: Section, name: str, value: str, loader: Callable[[str | Path], _Part], top: Path
) -> _Part:
    try:
        return loader(_resolve(s, name, value, top))
    except ConfigError:
        raise
    except FileNotFoundError:
        raise s.error(name, f"{s.key(name)}: {value!r}: file not found") from None


def _optional_table(s: Section, name: str) -> Section:
    """``[name]``, or an empty table when it is absent (every key has a default)."""
    t = s.optional_table(name)
    return t if t is not None else Section({}, s.source, f"{s.key(name)}.")


def load_service_config(path: str | Path = DEFAULT_CONFIG) -> ServiceConfig:
    """Load and check the service configuration; raises :class:`ConfigError` naming the key."""
    path = Path(path)
    s = Section.from_file(path)

    v = s.table("vehicle")
    files = load(VehicleFiles, v)
    vehicle = _load_part(v, "model", files.model, load_vehicle, path)
    gains = _load_part(v, "gains", files.gains, load_gains, path)
    planner = _load_part(v, "planner", files.planner, load_planner, path)
    estimator = _load_part(v, "estimator", files.estimator, load_estimator, path)
    control = load(ControlSettings, s.table("control"))
    mavlink = load(MavlinkSettings, s.table("mavlink"))
    mocap = MocapIngestConfig.from_section(s.table("mocap"))
    z = s.table("zenoh")
    cfg_file = read_field(ZenohSettings, z, "config_file")
    zenoh_settings = load(
        ZenohSettings,
        z,
        config_file=(Path(_resolve(z, "config_file", cfg_file)) if cfg_file else None),
    )
    mission = load(MissionSettings, s.table("mission"))
    safety = load(SafetySettings, s.table("safety"))
    telemetry = load(TelemetrySettings, s.table("telemetry"))
    log = load(LogSettings, s.table("log"))
    debug = load(DebugSettings, _optional_table(s, "debug"))
    ros2 = Ros2Settings.from_section(_optional_table(s, "ros2"))
    commands = load(CommandSettings, _optional_table(s, "commands"))
    overload = load(OverloadSettings, _optional_table(s, "overload"))
    systemd = load(SystemdSettings, _optional_table(s, "systemd"))
    px4 = load(Px4Settings, _optional_table(s, "px4"))
    s.done()
    return ServiceConfig(
        source=str(path),
        namespace=files.namespace,
        vehicle=vehicle,
        gains=gains,
        planner=planner,
        estimator=estimator,
        mocap=mocap,
        control=control,
        mavlink=mavlink,
        zenoh=zenoh_settings,
        mission=mission,
        safety=safety,
        telemetry=telemetry,
        log=log,
        debug=debug,
        systemd_notify=systemd.notify,
        ros2=ros2,
        commands=commands,
        overload=overload,
        px4=px4,
    )
