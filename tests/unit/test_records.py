"""The typed records (companion.records): each log channel's dict as logged, parsed back,
and its JSON Schema derived from the dataclass; telemetry and status as sent."""

from __future__ import annotations

import json
import math
from dataclasses import FrozenInstanceError
from typing import Any

import numpy as np
import pytest

from companion.io.jsonfmt import dumps
from companion.planning.references import FigureEight
from companion.records import (
    LOG_RECORDS,
    CommandRecord,
    ConfigStatus,
    ErrorTelemetry,
    EstimateRecord,
    EstimatorTelemetry,
    LogBrief,
    MocapRecord,
    MocapTelemetry,
    ModeRecord,
    Px4Telemetry,
    SafetyTelemetry,
    SessionRecord,
    Status,
    TaskRecord,
    Telemetry,
    TimingRecord,
    WatchdogStatus,
    json_schema,
)
from companion.service.mission import Task

pytestmark = pytest.mark.unit


def test_a_record_is_the_dict_logged_with_t_s_last() -> None:
    rec = TimingRecord(t_s=12.5, lateness_s=1e-4, missed=0, compute_s=2e-4)
    assert rec.as_dict() == {"lateness_s": 1e-4, "missed": 0, "compute_s": 2e-4, "t_s": 12.5}
    assert list(rec.as_dict()) == ["lateness_s", "missed", "compute_s", "t_s"]
    with pytest.raises(FrozenInstanceError):
        rec.missed = 3  # type: ignore[misc]


def test_vectors_round_trip_through_json_nan_as_null() -> None:
    rec = CommandRecord(
        t_s=1.0,
        path="rates",
        sent=False,
        omega_sp_frd_rad_s=np.array([math.nan, 0.0, 1.0]),
        thrust_norm=0.5,
        torque_norm_frd=np.zeros(3),
    )
    logged = json.loads(dumps(rec.as_dict()))
    assert logged["omega_sp_frd_rad_s"][0] is None
    back = CommandRecord.parse(logged)
    assert math.isnan(back.omega_sp_frd_rad_s[0]) and back.omega_sp_frd_rad_s[2] == 1.0
    assert isinstance(back.torque_norm_frd, np.ndarray)
    assert (back.path, back.sent, back.thrust_norm, back.t_s) == ("rates", False, 0.5, 1.0)


def test_a_task_omits_what_it_has_not_and_logs_its_params() -> None:
    hover = Task("takeoff", 3.0, np.array([0.0, 0.0, 1.0]), 0.5, params={"altitude_m": 1.0})
    logged = json.loads(dumps(hover.log_record().as_dict()))
    assert logged == {
        "kind": "takeoff",
        "yaw_enu_rad": 0.5,
        "p_enu_m": [0.0, 0.0, 1.0],
        "altitude_m": 1.0,
        "t_s": 3.0,
    }
    rec = TaskRecord.parse(logged)
    assert rec.kind == "takeoff" and rec.name is None and rec.params == {"altitude_m": 1.0}
    assert json.loads(dumps(rec.as_dict())) == logged
    eight = FigureEight(1.2, (0.0, 0.0, 1.0), start_time_s=8.0, duration_s=4.0)
    path = TaskRecord.parse(Task("path", 7.0, None, 0.0, eight).log_record().as_dict())
    assert (path.name, path.speed_m_s, path.duration_s, path.start_t_s) == (
        "figure8",
        1.2,
        4.0,
        8.0,
    )
    assert path.p_enu_m is None and "p_enu_m" not in path.as_dict()


def test_an_event_is_logged_as_a_mode_record() -> None:
    rec = ModeRecord.event(2.0, "safety", "mocap stale: hold")
    assert rec.as_dict() == {
        "kind": "event",
        "old": "safety",
        "new": "mocap stale: hold",
        "reason": "",
        "t_s": 2.0,
    }


def test_a_null_float_is_nan_and_a_null_optional_none() -> None:
    t = TimingRecord.parse({"t_s": 1.0, "lateness_s": None, "missed": 0, "compute_s": 0.0})
    assert math.isnan(t.lateness_s)
    task = TaskRecord.parse({"t_s": 1.0, "kind": "path", "speed_m_s": None})
    assert task.speed_m_s is None


def test_parse_needs_every_field_without_a_default() -> None:
    with pytest.raises(KeyError, match="new"):
        ModeRecord.parse({"t_s": 0.0, "kind": "state", "old": "idle", "reason": ""})
    assert TaskRecord.parse({"t_s": 0.0, "kind": "idle"}).yaw_enu_rad == 0.0


def test_the_session_is_also_the_file_metadata() -> None:
    s = SessionRecord(
        t_s=0.0,
        namespace="quad1",
        controller="paper",
        command_path="rates",
        vehicle="x500",
        config="c.toml",
        start_utc="2026-01-01T00:00:00Z",
        fence_min_enu_m="[-1, -1, 0]",
        fence_max_enu_m="[1, 1, 2]",
        arm_length_m="0.25",
    )
    assert s.metadata() == {k: v for k, v in s.as_dict().items() if k != "t_s"}
    assert all(isinstance(v, str) for v in s.metadata().values())


def test_each_schema_is_derived_from_its_fields() -> None:
    for topic, cls in LOG_RECORDS.items():
        schema = json_schema(cls)
        assert cls.TOPIC == topic and schema["title"] == cls.SCHEMA_NAME
        assert next(iter(schema["properties"])) == "t_s"
    est = json_schema(EstimateRecord)["properties"]
    assert est["p_enu_m"] == {"type": "array", "items": {"type": "number"}}
    assert json_schema(TimingRecord)["properties"]["missed"] == {"type": "integer"}
    assert json_schema(MocapRecord)["properties"]["used"] == {"type": "boolean"}
    task = json_schema(TaskRecord)["properties"]
    assert task["name"] == {"type": "string"} and "params" not in task


def _telemetry(**blocks: Any) -> Telemetry:
    base: dict[str, Any] = {
        "ns": "quad1",
        "t_s": 5.0,
        "state": "flying",
        "state_age_s": 1.5,
        "task": {"kind": "hover", "yaw_enu_rad": 0.0, "age_s": 1.0},
        "px4": Px4Telemetry(
            connected=True,
            armed=True,
            mode="OFFBOARD",
            landed="IN_AIR",
            attitude_age_s=0.01,
            imu_age_s=0.004,
            imu_rate_hz=250.0,
            link_delay_s=0.002,
            slow_link=False,
            rejected={},
            data_bad_s=0.0,
            imu_degraded=False,
        ),
        "pose": None,
        "reference": None,
        "error": ErrorTelemetry(p_enu_m=np.array([0.01, 0.0, 0.0]), norm_m=0.01),
        "command": None,
        "timing": {"control": {"ticks": 10}, "planner": {}},
        "safety": SafetyTelemetry(level="ok", flags=[], last_event="", watchdog_trips=0),
        "mocap": MocapTelemetry(
            age_s=0.004,
            frozen=False,
            frozen_since_s=None,
            accepted=10,
            rejected=0,
            latency_p50_ms=0.6,
            source=None,
        ),
        "estimator": EstimatorTelemetry(mode="inertial", healthy=True, position_std_m=4e-4),
        "planner": {"status": "solved"},
        "log": LogBrief(state="writing", reason="", dropped=0),
    }
    return Telemetry(**{**base, **blocks})


def test_telemetry_is_the_json_object_it_always_was() -> None:
    tm = _telemetry()
    msg = json.loads(dumps(tm.as_dict()))
    assert list(msg)[:4] == ["schema", "ns", "t_s", "state"]
    assert msg["schema"] == "companion.telemetry/1" and msg["pose"] is None
    assert msg["error"] == {"p_enu_m": [0.01, 0.0, 0.0], "norm_m": 0.01}
    assert msg["log"] == {"state": "writing", "reason": "", "dropped": 0}
    back = Telemetry.parse(msg)
    assert back.error is not None and back.error.norm_m == 0.01
    assert back.px4.mode == "OFFBOARD" and back.mocap.frozen_since_s is None
    assert back.safety.flags == [] and back.task["kind"] == "hover"
    assert json.loads(dumps(back.as_dict())) == msg


def test_status_is_the_telemetry_and_its_own_blocks() -> None:
    st = Status(
        telemetry=_telemetry(),
        estimator_stats={"resets": 0},
        mocap_source=None,
        mocap_ingest=None,
        counters={"setpoints_sent": 3},
        watchdog=WatchdogStatus(
            trips=0,
            bound_s=0.05,
            last_trip_silence_s=math.nan,
            last_trip_result="",
            host_stalls=0,
            last_host_stall_s=math.nan,
        ),
        prearm=[],
        events=[{"t_s": 1.0, "kind": "state", "text": "ready"}],
        logging=None,
        queries={},
        config=ConfigStatus(
            source="c.toml",
            vehicle="x500",
            controller="paper",
            command_path="rates",
            control_rate_hz=100.0,
            planner_rate_hz=20.0,
            log_file=None,
            fence_min_enu_m=(-1.0, -1.0, 0.0),
            fence_max_enu_m=(1.0, 1.0, 2.0),
            arm_length_m=0.25,
        ),
    )
    msg = json.loads(dumps(st.as_dict()))
    assert list(msg)[: len(_telemetry().as_dict())] == list(_telemetry().as_dict())
    assert list(msg)[-10:] == [
        "estimator_stats",
        "mocap_source",
        "mocap_ingest",
        "counters",
        "watchdog",
        "prearm",
        "events",
        "logging",
        "queries",
        "config",
    ]
    back = Status.parse(msg)
    assert back.telemetry.ns == "quad1" and back.config.vehicle == "x500"
    assert list(back.config.fence_max_enu_m) == [1.0, 1.0, 2.0]
    assert back.events[0]["text"] == "ready"
    with pytest.raises(KeyError, match="config"):
        Status.parse({k: v for k, v in msg.items() if k != "config"})
