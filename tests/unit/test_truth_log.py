"""The simulator's truth log and ``companion report --truth`` scoring against it (issue
"Honest numbers" item 8): the demo's RMSE against the truth beside the estimate's."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from companion.frames import R_from_euler_zyx
from companion.report import FlightTrace, read_truth_csv, with_truth
from companion.types import VehicleState
from sim.truth import HEADER, TruthLogger

pytestmark = pytest.mark.unit


class _Moving:
    """A vehicle moving east at 1 m/s, yawed 90 deg, stamped on the monotonic clock."""

    def stamped_true_state(self) -> tuple[VehicleState, float]:
        t = time.monotonic()
        R = R_from_euler_zyx(0.0, 0.0, np.pi / 2)
        return VehicleState(t, np.array([t, 0.0, 1.0]), np.zeros(3), R, np.zeros(3)), t


def test_the_truth_log_holds_the_body_point_on_the_monotonic_clock(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    log = TruthLogger(_Moving(), path, (-0.01, 0.0, 0.0), rate_hz=200.0).start()
    # rows, not wall time: at nice 19 beside make test's flights, 0.3 s once gave 7 rows
    t_end = time.monotonic() + 20.0
    while log.rows <= 20 and time.monotonic() < t_end:
        time.sleep(0.05)
    log.stop()
    t, p = read_truth_csv(path)
    assert path.read_text().splitlines()[0] == HEADER
    assert len(t) > 20 and np.all(np.diff(t) > 0)
    # the markers' point 1 cm behind the CG: yawed 90 deg, that is 1 cm south (-y)
    assert np.allclose(p[:, 0], t, atol=1e-6)
    assert np.allclose(p[:, 1], -0.01, atol=1e-6) and np.allclose(p[:, 2], 1.0)


def test_a_cut_line_is_skipped_and_a_foreign_file_refused(tmp_path: Path) -> None:
    path = tmp_path / "truth.csv"
    path.write_text(f"{HEADER}\n1.0,0,0,1\n2.0,1,0,1\n3.0,2,0")  # the writer was killed
    t, _ = read_truth_csv(path)
    assert t.tolist() == [1.0, 2.0]
    path.write_text("time,x,y,z\n1,2,3,4\n")
    with pytest.raises(ValueError, match="not a truth log"):
        read_truth_csv(path)


def test_a_trace_scored_against_the_truth_uses_the_truth_at_its_times() -> None:
    t_rel = np.linspace(0.0, 4.0, 401)
    ref = np.zeros((t_rel.size, 3))
    est = np.zeros((t_rel.size, 3))  # the estimate believes it is exactly on the reference
    trace = FlightTrace("hover", "paper", "rates", t_rel, est, ref)
    t_truth = np.linspace(99.0, 105.0, 61)  # the flight started at monotonic 100 s
    p_truth = np.column_stack([np.full(61, 0.02), np.zeros(61), np.zeros(61)])  # 2 cm east
    scored = with_truth(trace, 100.0, (t_truth, p_truth))
    assert trace.metrics()["rmse_cm"] == 0.0
    assert scored.metrics()["rmse_cm"] == pytest.approx(2.0)
    assert scored.path == "rates, truth"
    # truth that does not cover the flight gives no number, not a wrong one
    short = with_truth(trace, 100.0, (t_truth[:20], p_truth[:20]))
    assert short.metrics()["rmse_cm"] == float("inf")
