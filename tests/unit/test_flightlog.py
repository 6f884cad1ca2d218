"""Flight log round trip (companion.log, companion.report): MCAP written by the thread, read back,
torn files tolerated, and report traces that score a known error."""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from companion.log.reader import read_flight_log
from companion.log.schema import CHANNELS
from companion.log.writer import FlightLogWriter
from companion.planning.references import FigureEight
from companion.records import (
    LOG_RECORDS,
    CommandRecord,
    EstimateRecord,
    ModeRecord,
    TimingRecord,
)
from companion.report import traces_from_log
from companion.service.mission import Task

pytestmark = pytest.mark.unit


def _fly(writer: FlightLogWriter, t0: float, offset_m: np.ndarray) -> FigureEight:
    """Log a 3 s hover task then a 4 s figure-eight flown with a constant offset."""
    hover_p = np.array([0.0, 0.0, 1.0])
    writer.write("/task", t0, Task("hover", t0, hover_p).log_record().as_dict())
    eight = FigureEight(1.2, (0.0, 0.0, 1.0), start_time_s=t0 + 5.0, duration_s=4.0)
    writer.write("/task", t0 + 5.0, Task("path", t0 + 5.0, None, 0.0, eight).log_record().as_dict())
    for k in range(int(9.5 * 100)):
        t = t0 + k / 100
        p = hover_p + 0.01 if t < t0 + 5.0 else eight.position(t) + offset_m
        est = EstimateRecord(
            t_s=t,
            p_enu_m=p,
            v_enu_m_s=np.zeros(3),
            q_enu_flu=np.array([1.0, 0, 0, 0]),
            omega_flu_rad_s=np.zeros(3),
            a_enu_m_s2=np.zeros(3),
        )
        writer.write(est.TOPIC, t, est.as_dict())
        timing = TimingRecord(t_s=t, lateness_s=1e-4, compute_s=2e-4, missed=0)
        writer.write(timing.TOPIC, t, timing.as_dict())
    mode = ModeRecord(t_s=t0 + 9.5, kind="state", old="flying", new="landing", reason="land")
    writer.write(mode.TOPIC, mode.t_s, mode.as_dict())
    return eight


def test_round_trip_and_report_traces(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    w = FlightLogWriter(
        path, flush_interval_s=0.2, metadata={"controller": "paper", "command_path": "rates"}
    )
    w.start()
    offset = np.array([0.03, 0.0, -0.04])  # 5 cm
    _fly(w, 100.0, offset)
    w.write(
        "/command",
        100.0,
        {
            "path": "rates",
            "omega_sp_frd_rad_s": np.array([math.nan, 0, 0]),
            "thrust_norm": 0.5,
            "torque_norm_frd": np.zeros(3),
            "sent": False,
        },
    )
    w.close()
    data = read_flight_log(path)
    assert not data.truncated
    assert data.metadata["controller"] == "paper"
    assert len(data.topic("/estimate")) == 950 and len(data.topic("/timing")) == 950
    assert data.topic("/command")[0]["omega_sp_frd_rad_s"][0] is None  # NaN -> null
    assert math.isnan(data.records(CommandRecord)[0].omega_sp_frd_rad_s[0])
    assert data.records(ModeRecord)[-1].new == "landing"
    assert data.records(TimingRecord)[0] == TimingRecord(
        t_s=100.0, lateness_s=1e-4, compute_s=2e-4, missed=0
    )
    traces = traces_from_log(data)
    kinds = sorted(t.scenario for t in traces)
    assert kinds == ["eight-1.2", "hover"]
    eight = next(t for t in traces if t.scenario == "eight-1.2")
    assert eight.controller == "paper" and eight.path == "rates"
    assert eight.metrics()["rmse_cm"] == pytest.approx(5.0, abs=0.01)
    hover = next(t for t in traces if t.scenario == "hover")
    assert hover.metrics()["rmse_cm"] == pytest.approx(100 * math.sqrt(3) * 0.01, abs=0.01)


def test_a_killed_writer_leaves_a_file_readable_up_to_the_last_flush(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    w = FlightLogWriter(path, flush_interval_s=0.2)
    w.start()
    for k in range(300):
        w.write("/timing", float(k), {"lateness_s": 0.0, "compute_s": 0.0, "missed": 0})
    time.sleep(0.7)  # at least two flushes
    # simulate SIGKILL: copy the file as it is on disk now, without close()
    torn = tmp_path / "torn.mcap"
    shutil.copy(path, torn)
    with open(torn, "ab") as fh:
        fh.write(b"\x06\x40\x00\x00")  # half a record header, as a crash mid-write leaves
    w.close()
    data = read_flight_log(torn)
    assert data.truncated
    ts = [m["t_s"] for m in data.topic("/timing")]
    assert ts == [float(k) for k in range(300)]
    assert data.metadata == {}


def test_every_topic_has_a_json_schema() -> None:
    for topic in LOG_RECORDS:
        name, schema = CHANNELS[topic]
        props = json.loads(schema)["properties"]
        assert topic.startswith("/") and name.startswith("companion.")
        assert "t_s" in props
