"""Settings of the motion-capture ingest (:class:`companion.io.mocap.MocapIngest`), TOML
table ``[mocap]`` of the service config. Pure: the service's settings import these without
Zenoh (the key is checked by :mod:`companion.keyexpr`, not by ``zenoh.KeyExpr``).
"""

from __future__ import annotations

import enum

from companion.frames import MocapFrame
from companion.io.cdr import DEFAULT_MAX_FRAME_ID_BYTES, DEFAULT_MAX_PAYLOAD_BYTES
from companion.keyexpr import key_expr_error
from companion.params import check_fields, integer, load, read_field, real, settings, string
from companion.section import Section

DEFAULT_BODY = "quad"


def default_key(body: str = DEFAULT_BODY) -> str:
    """Default Zenoh key of a rigid body's pose: ``mocap/<body>/pose``."""
    return f"mocap/{body}/pose"


class StampMode(enum.StrEnum):
    """How header stamps are mapped to the receiver's monotonic clock
    (:mod:`companion.io.mocap`)."""

    REALTIME = "realtime"
    ESTIMATE = "estimate"


class Handoff(enum.StrEnum):
    """How samples cross from the Zenoh thread to the asyncio loop
    (:mod:`companion.io.mocap`)."""

    CALLBACK = "callback"
    RING = "ring"


def _none_if_empty(frame_id: str) -> str | None:
    return frame_id or None


@settings
class MocapIngestConfig:
    """Settings of :class:`MocapIngest` (TOML table ``[mocap]``, see :meth:`from_section`)."""

    key: str = string(default=default_key(), doc="Zenoh key; default mocap/<body>/pose")
    frame: MocapFrame = string(
        choices=[m.value for m in MocapFrame],
        default="enu",
        convert=MocapFrame,
        doc="frame the mocap system reports in",
    )
    expected_frame_id: str | None = string(
        default="",
        key="frame_id",
        convert=_none_if_empty,
        doc="header.frame_id to require; '' (None): accept any",
    )
    stamp_mode: StampMode = string(
        choices=[m.value for m in StampMode], default="realtime", convert=StampMode
    )
    min_latency_s: float = real(0.0, 1.0, "s", default=0.0, doc="estimate mode: known minimum")
    offset_window_s: float = real(
        0.05, 600.0, "s", default=2.0, doc="estimate mode: min-filter bucket length"
    )
    max_latency_s: float = real(
        0.0, 10.0, "s", default=0.5, lo_open=True, doc="older samples are rejected (stamp_too_old)"
    )
    max_future_s: float = real(
        0.0, 10.0, "s", default=0.02, doc="samples stamped further ahead are rejected"
    )
    max_payload_bytes: int = integer(100, 1 << 20, "bytes", default=DEFAULT_MAX_PAYLOAD_BYTES)
    max_frame_id_bytes: int = integer(
        1, 4096, "bytes", default=DEFAULT_MAX_FRAME_ID_BYTES, in_file=False
    )
    quat_norm_tolerance: float = real(
        0.0, 0.5, "1", default=1e-3, lo_open=True, doc="reject | |q| - 1 | above this"
    )
    max_abs_position_m: float = real(
        0.0, 1e6, "m", default=1000.0, lo_open=True, doc="reject any |coordinate| above this"
    )
    handoff: Handoff = string(
        choices=[m.value for m in Handoff], default="callback", convert=Handoff
    )
    ring_poll_period_s: float = real(1e-4, 0.1, "s", default=0.001)
    queue_depth: int = integer(
        1, 10_000, "samples", default=32, doc="buffered between the Zenoh thread and the loop"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        why = key_expr_error(self.key)
        if why is not None:
            raise ValueError(f"MocapIngestConfig.key = {self.key!r} is not a Zenoh key: {why}")

    @classmethod
    def from_section(cls, s: Section) -> MocapIngestConfig:
        """Read a ``[mocap]`` table; unknown keys are rejected (:meth:`Section.done`).

        Keys: ``body`` (default ``quad``), ``key`` (default ``mocap/<body>/pose``) and the
        declared fields above (``frame_id`` for ``expected_frame_id``).
        """
        body = s.string("body", default=DEFAULT_BODY)  # only names the default key
        key = read_field(cls, s, "key", default=default_key(body))
        why = key_expr_error(key)
        if why is not None:
            raise s.error("key", f"{s.key('key')} = {key!r} is not a Zenoh key: {why}")
        return load(cls, s, key=key)
