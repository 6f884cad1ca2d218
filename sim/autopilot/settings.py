"""Settings of the MAVLink shim (``config/sim/autopilot.toml``), read with the project's
range-checked :class:`companion.config.Section`; each key is declared once, on its field
(:mod:`companion.params`), and the same ranges hold when the settings are built in code.

Everything has a default, so ``AutopilotConfig()`` is PX4 SITL's offboard link: system 1,
component 1, local port 14580, sending to 127.0.0.1:14540 (MAVSDK ``udpin://127.0.0.1:14540``).
``params`` overrides PX4 parameter defaults by name (``COM_OF_LOSS_T = 0.5``).
"""

from __future__ import annotations

from dataclasses import field, replace
from pathlib import Path

from companion.config import CONFIG_DIR, load_px4_params
from companion.params import (
    boolean,
    check_fields,
    degrees,
    integer,
    load,
    real,
    settings,
    string,
    vector,
)
from companion.section import RuleError, Section
from sim.imu_model import ImuErrors

MODELS = ("auto", "ideal", "jsbsim")


@settings
class AutopilotConfig:
    system_id: int = integer(1, 250, "MAVLink id", default=1)
    component_id: int = integer(1, 255, "MAVLink id", default=1)
    remote_host: str = string(default="127.0.0.1")
    remote_port: int = integer(1, 65535, "UDP port", default=14540)
    local_host: str = string(default="127.0.0.1")
    local_port: int = integer(
        0,
        65535,
        "UDP port",
        default=14580,
        doc="PX4 SITL binds 14580 for the offboard link; 0 = any free port",
    )
    physics_rate_hz: float = real(250.0, 2000.0, "Hz", default=400.0)
    position_control_rate_hz: float = real(
        10.0, 2000.0, "Hz", default=100.0, doc="at most physics_rate_hz"
    )
    max_datagrams_per_tick: int = integer(1, 10000, "datagrams", default=16)
    ev_required: bool = boolean(
        default=True,
        doc="vision must be fused before the position is valid (arming needs it); when false "
        "the shim uses the true position until vision arrives, like a GPS-aided PX4",
    )
    gcs_remote_port: int = integer(
        0,
        65535,
        "port",
        default=14550,
        doc="a ground station's MAVLink instance (Normal mode) sends here, as PX4 SITL's to "
        "14550 (0: no such instance)",
    )
    gcs_local_port: int = integer(
        0,
        65535,
        "port",
        default=0,
        doc="the ground station instance's own port (0: any; PX4 SITL binds 18570, a ground "
        "station learns it from the datagrams)",
    )
    px4_version: str = string(
        choices=("1.18", "1.15", "1.13"),
        default="1.15",
        doc="the PX4 it behaves as: 1.18 (1.15's rules here, plus PX4's Zenoh bridge: "
        "sim.autopilot.zenoh_bridge), 1.15 (AUTOPILOT_VERSION 1.15.0, no "
        "SET_ACTUATOR_CONTROL_TARGET) or 1.13 (that message read as normalised roll, pitch, "
        "yaw torque and thrust into the mixer)",
    )
    vehicle: str = string(default="quadro_xl")
    model: str = string(
        choices=MODELS,
        default="auto",
        doc="auto: JSBSim (sim.fdm) when available, else the ideal model",
    )
    rate_control: str = string(default="rate_control", doc="inner-loop gain file under config/sim/")
    seed: int = integer(0, 2**31 - 1, "1", default=0)
    initial_position_enu_m: tuple[float, float, float] = vector(
        -1e4, 1e4, "m", as_tuple=True, default=[0.0, 0.0, 0.0]
    )
    initial_yaw_enu_rad: float = degrees(-360.0, 360.0, key="initial_yaw_enu_deg", default=0.0)
    home_lat_deg: float = real(
        -90.0, 90.0, "deg", default=47.397742, doc="PX4 SITL's default origin"
    )
    home_lon_deg: float = real(-180.0, 180.0, "deg", default=8.545594)
    home_alt_m: float = real(-500.0, 9000.0, "m", default=488.0)
    #: the file's [params] table (names checked when the vehicle starts)
    params: dict[str, float] = field(default_factory=dict)
    #: ``[imu_errors]``: the flight controller IMU's noise and bias (sim.imu_model), which
    #: PX4's inner loop, its attitude estimate and HIGHRES_IMU see
    imu_errors: ImuErrors = field(default_factory=ImuErrors)

    def with_changes(self, **changes: object) -> AutopilotConfig:
        return replace(self, **changes)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        check_fields(self)
        if self.position_control_rate_hz > self.physics_rate_hz:
            raise RuleError(
                self,
                "position_control_rate_hz",
                lambda k: f"{k('position_control_rate_hz')} must be 10 Hz .. physics_rate_hz",
            )


def load_autopilot_config(path_or_name: str | Path = "autopilot") -> AutopilotConfig:
    """Read ``[autopilot]`` and optional ``[params]`` from a TOML file (path, or a name
    under ``config/sim/``). Unknown keys are rejected with the key named."""
    p = Path(path_or_name)
    if not (p.suffix == ".toml" or p.exists()):
        p = CONFIG_DIR / "sim" / f"{path_or_name}.toml"
    s = Section.from_file(p)
    t = s.optional_table("imu_errors")
    imu_errors = ImuErrors() if t is None else load(ImuErrors, t)
    cfg = load(
        AutopilotConfig,
        s.table("autopilot"),
        params=load_px4_params(s, "params"),
        imu_errors=imu_errors,
    )
    s.done()
    return cfg
