"""The typed records (companion.records): each log channel's dict as logged, parsed back,
and its JSON Schema derived from the dataclass."""

from __future__ import annotations

import json
import math
from dataclasses import FrozenInstanceError

import numpy as np
import pytest

from companion.io.jsonfmt import dumps
from companion.planning.references import FigureEight
from companion.records import (
    LOG_RECORDS,
    CommandRecord,
    EstimateRecord,
    MocapRecord,
    ModeRecord,
    SessionRecord,
    TaskRecord,
    TimingRecord,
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
    rec = TaskRecord.parse({**hover.log_record(), "t_s": 3.0})
    assert rec.kind == "takeoff" and rec.name is None and rec.params == {"altitude_m": 1.0}
    assert json.loads(dumps(rec.as_dict())) == {**hover.log_record(), "t_s": 3.0}
    eight = FigureEight(1.2, (0.0, 0.0, 1.0), start_time_s=8.0, duration_s=4.0)
    path = TaskRecord.parse({**Task("path", 7.0, None, 0.0, eight).log_record(), "t_s": 7.0})
    assert (path.name, path.speed_m_s, path.duration_s, path.start_t_s) == (
        "figure8",
        1.2,
        4.0,
        8.0,
    )
    assert path.p_enu_m is None and "p_enu_m" not in path.as_dict()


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
