"""``[safety]`` of the companion service's settings (``config/companion.toml``): every
threshold of the safety supervisor (:mod:`companion.service.safety`) lives here so the fault
matrix (issue 6) can tighten or loosen each one without code changes. Each key is declared
once on its field (:mod:`companion.params`); the rules between keys are checked on
construction (:class:`companion.section.RuleError`), as for the other tables
(:mod:`companion.service.settings`).

Pure: no I/O library is imported (:mod:`companion.service.safety` relies on it).
"""

from __future__ import annotations

import numpy as np

from companion.frames import Vec3
from companion.params import boolean, degrees, integer, real, settings, string, vector
from companion.section import RuleError

FENCE_GOTO_ACTIONS = ("clamp", "refuse")


@settings
class SafetySettings:
    # mocap freshness (age of the last accepted sample, receiver monotonic clock)
    mocap_stale_s: float = real(
        0.01,
        5.0,
        "s",
        file_default=0.15,
        doc="flagged stale in telemetry, task continues on the estimate",
    )
    mocap_hold_after_s: float = real(
        0.01,
        10.0,
        "s",
        file_default=0.5,
        doc="task suspended: hold the estimated position (offboard)",
    )
    mocap_land_after_s: float = real(
        0.02,
        30.0,
        "s",
        file_default=2.0,
        doc="still no mocap: PX4 Land (PX4 alone reacts after 5 s)",
    )
    mocap_resume_after_s: float = real(
        0.0,
        10.0,
        "s",
        file_default=0.2,
        doc="fresh again this long: hover where it is, task resumed as hover",
    )
    mocap_frozen_after_s: float = real(
        0.02,
        10.0,
        "s",
        file_default=0.2,
        doc="identical poses with new stamps this long while the vehicle moves: frozen",
    )
    frozen_gyro_rad_s: float = real(
        0.0,
        10.0,
        "rad/s",
        file_default=0.03,
        doc="PX4's gyro above this: the vehicle is moving",
    )
    frozen_accel_m_s2: float = real(
        0.0, 50.0, "m/s^2", file_default=0.3, doc="||specific force| - g| above this: moving"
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
        doc="180 disables the yaw part (when PX4 takes its yaw from vision)",
    )
    divergence_tilt_rad: float = degrees(
        1.0,
        180.0,
        key="divergence_tilt_deg",
        file_default=20.0,
        doc="in flight, for divergence_s: hold then land",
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
        doc="estimator resets that moved the estimate by more than 0.25 m to mocap (a moved "
        "mocap frame, a re-identified body, a frame mix-up) tolerated in one flight; one "
        "more aborts",
    )
    # limits
    max_tilt_rad: float = degrees(
        5.0,
        89.0,
        key="max_tilt_deg",
        file_default=60.0,
        doc="estimated tilt beyond this for limit_persist_s: abort",
    )
    max_body_rate_rad_s: float = real(
        0.1, 50.0, "rad/s", file_default=6.0, doc="commanded body rates clamped to this"
    )
    abort_body_rate_rad_s: float = real(
        0.1,
        100.0,
        "rad/s",
        file_default=12.0,
        doc="measured body rate beyond this for limit_persist_s: abort",
    )
    limit_persist_s: float = real(0.0, 10.0, "s", file_default=0.3)
    thrust_min: float = real(
        0.0,
        1.0,
        "1",
        file_default=0.05,
        doc="commanded normalised thrust clamped into [thrust_min, thrust_max] in flight",
    )
    thrust_max: float = real(0.0, 1.0, "1", file_default=0.95)
    max_nonfinite_outputs: int = integer(
        1,
        1000,
        "commands",
        file_default=5,
        doc="consecutive non-finite commands (never sent) before abort",
    )
    saturation_land_after_s: float = real(
        0.0,
        60.0,
        "s",
        file_default=1.5,
        doc="thrust demand at thrust_max (or a motor at full output) this long in flight: PX4"
        " Land (more mass than the motors carry, a weak rotor; 0 disables)",
    )
    # local geofence (world ENU box)
    fence_min_enu_m: Vec3 = vector(-1e4, 1e4, "m", file_default=[-3.0, -3.0, -0.2])
    fence_max_enu_m: Vec3 = vector(-1e4, 1e4, "m", file_default=[3.0, 3.0, 3.0])
    fence_margin_m: float = real(
        0.0, 10.0, "m", file_default=0.3, doc="estimate further outside than this: abort"
    )
    fence_goto: str = string(
        choices=FENCE_GOTO_ACTIONS,
        file_default="refuse",
        doc="goto outside the fence: refuse | clamp",
    )
    # link, watchdog, failsafe sequence
    px4_telemetry_timeout_s: float = real(
        0.05,
        10.0,
        "s",
        file_default=0.5,
        doc="PX4 attitude / IMU older than this: not flowing",
    )
    setpoint_watchdog_s: float = real(
        0.02,
        5.0,
        "s",
        file_default=0.2,
        doc="control loop silent this long: the watchdog thread commands Hold",
    )
    setpoint_watchdog_stall_grace_s: float = real(
        0.0,
        1.0,
        "s",
        file_default=0.1,
        doc="... unless the watchdog thread itself woke late (the whole process was stalled, "
        "e.g. vCPU steal): the loop gets this plus the stall's length to catch up (0: "
        "trip at once)",
    )
    watchdog_then_land: bool = boolean(file_default=True, doc="after a watchdog Hold, land")
    hold_before_land_s: float = real(
        0.0, 60.0, "s", file_default=2.0, doc="abort / failsafe: PX4 Hold this long, then PX4 Land"
    )
    # bad data from PX4 (every sample of its IMU or attitude dropped at the ingest, while
    # they keep coming: fault row 26)
    px4_data_hold_after_s: float = real(
        0.05,
        10.0,
        "s",
        default=0.5,
        doc="task suspended, hold on the estimate (mocap alone); mocap stale as well: PX4 "
        "Land at once",
    )
    px4_data_land_after_s: float = real(
        0.1, 600.0, "s", default=5.0, doc="still bad: PX4 Land (the autopilot is suspect)"
    )
    px4_data_resume_after_s: float = real(
        0.0, 30.0, "s", default=1.0, doc="good again this long (and mocap fresh): resume"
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
