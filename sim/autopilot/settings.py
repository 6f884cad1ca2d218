"""Settings of the MAVLink shim (``config/sim/autopilot.toml``), read with the project's
range-checked :class:`companion.config.Section`.

Everything has a default, so ``AutopilotConfig()`` is PX4 SITL's offboard link: system 1,
component 1, local port 14580, sending to 127.0.0.1:14540 (MAVSDK ``udpin://0.0.0.0:14540``).
``params`` overrides PX4 parameter defaults by name (``COM_OF_LOSS_T = 0.5``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from companion.config import CONFIG_DIR, ConfigError, Section

MODELS = ("auto", "ideal", "jsbsim")


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    system_id: int = 1
    component_id: int = 1
    remote_host: str = "127.0.0.1"
    remote_port: int = 14540
    local_host: str = "127.0.0.1"
    local_port: int = 14580  # PX4 SITL binds 14580 for the offboard link; 0 = any free port
    physics_rate_hz: float = 400.0
    position_control_rate_hz: float = 100.0
    max_datagrams_per_tick: int = 16
    #: vision must be fused before the position is valid (arming needs it); when false the
    #: shim uses the true position until vision arrives, like a GPS-aided PX4
    ev_required: bool = True
    vehicle: str = "quadro_xl"
    model: str = "auto"  # "auto": JSBSim (sim.fdm) when available, else the ideal model
    rate_control: str = "rate_control"  # inner-loop gain file under config/sim/
    seed: int = 0
    control_port: int = 0  # UDP JSON control channel on 127.0.0.1 (0 = off)
    initial_position_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw_enu_rad: float = 0.0
    home_lat_deg: float = 47.397742  # PX4 SITL's default origin
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    params: dict[str, float] = field(default_factory=dict)

    def with_changes(self, **changes: object) -> AutopilotConfig:
        return replace(self, **changes)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        for name in ("remote_port", "local_port", "control_port"):
            port = getattr(self, name)
            if not 0 <= port <= 65535 or (name == "remote_port" and port == 0):
                raise ValueError(f"{name} = {port} is not a valid UDP port")
        if not 1 <= self.system_id <= 250 or not 1 <= self.component_id <= 255:
            raise ValueError(f"system/component id {self.system_id}/{self.component_id} invalid")
        if not 250.0 <= self.physics_rate_hz <= 2000.0:
            raise ValueError(f"physics_rate_hz = {self.physics_rate_hz} must be 250..2000 Hz")
        if not 10.0 <= self.position_control_rate_hz <= self.physics_rate_hz:
            raise ValueError("position_control_rate_hz must be 10 Hz .. physics_rate_hz")
        if not 1 <= self.max_datagrams_per_tick <= 10000:
            raise ValueError("max_datagrams_per_tick must be 1..10000")
        if self.model not in MODELS:
            raise ValueError(f"model = {self.model!r} must be one of {MODELS}")
        if not all(math.isfinite(v) for v in self.initial_position_enu_m):
            raise ValueError("initial_position_enu_m must be finite")


def load_autopilot_config(path_or_name: str | Path = "autopilot") -> AutopilotConfig:
    """Read ``[autopilot]`` and optional ``[params]`` from a TOML file (path, or a name
    under ``config/sim/``). Unknown keys are rejected with the key named."""
    p = Path(path_or_name)
    if not (p.suffix == ".toml" or p.exists()):
        p = CONFIG_DIR / "sim" / f"{path_or_name}.toml"
    s = Section.from_file(p)
    a = s.table("autopilot")
    d = AutopilotConfig()
    cfg = AutopilotConfig(
        system_id=a.integer("system_id", 1, 250, d.system_id),
        component_id=a.integer("component_id", 1, 255, d.component_id),
        remote_host=a.string("remote_host", default=d.remote_host),
        remote_port=a.integer("remote_port", 1, 65535, d.remote_port),
        local_host=a.string("local_host", default=d.local_host),
        local_port=a.integer("local_port", 0, 65535, d.local_port),
        physics_rate_hz=a.number("physics_rate_hz", 250.0, 2000.0, "Hz", d.physics_rate_hz),
        position_control_rate_hz=a.number(
            "position_control_rate_hz", 10.0, 2000.0, "Hz", d.position_control_rate_hz
        ),
        max_datagrams_per_tick=a.integer("max_datagrams_per_tick", 1, 10000, 16),
        ev_required=a.boolean("ev_required", d.ev_required),
        vehicle=a.string("vehicle", default=d.vehicle),
        model=a.string("model", MODELS, d.model),
        rate_control=a.string("rate_control", default=d.rate_control),
        seed=a.integer("seed", 0, 2**31 - 1, d.seed),
        control_port=a.integer("control_port", 0, 65535, d.control_port),
        initial_position_enu_m=tuple(  # type: ignore[arg-type]
            float(v) for v in a.vector("initial_position_enu_m", -1e4, 1e4, "m", 3, [0.0, 0.0, 0.0])
        ),
        initial_yaw_enu_rad=math.radians(
            a.number("initial_yaw_enu_deg", -360.0, 360.0, "deg", 0.0)
        ),
        home_lat_deg=a.number("home_lat_deg", -90.0, 90.0, "deg", d.home_lat_deg),
        home_lon_deg=a.number("home_lon_deg", -180.0, 180.0, "deg", d.home_lon_deg),
        home_alt_m=a.number("home_alt_m", -500.0, 9000.0, "m", d.home_alt_m),
        params=_params_table(s),
    )
    a.done()
    s.done()
    return cfg


def _params_table(s: Section) -> dict[str, float]:
    t = s.optional_table("params")
    if t is None:
        return {}
    raw = t._data  # names are checked against the parameter table when the vehicle starts
    out: dict[str, float] = {}
    for name in raw:
        out[name] = t.number(name, -1e9, 1e9, "PX4 parameter")
    t.done()
    for name in out:
        if len(name) > 16 or not name.replace("_", "").isalnum() or name.upper() != name:
            raise ConfigError(s.source, f"params.{name}", f"params.{name}: not a PX4 name")
    return out
