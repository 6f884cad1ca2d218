"""The simulator's ground truth, logged for scoring a full-stack flight (``python -m sim
run --truth-log FILE``): what the service's estimate-scored RMSE cannot see.

A CSV of ``t_mono_s,x_enu_m,y_enu_m,z_enu_m``: the true position of the mocap body point
(where the markers define the body origin, the point the service estimates) at each
physics tick the logger samples, stamped with the tick's ``time.monotonic()`` (Linux's
CLOCK_MONOTONIC, the clock of the service's flight-log ``t_s`` on the same host). Lines are
flushed every second, so a killed run keeps all but the last second.
``companion report LOG --truth FILE`` (:func:`companion.report.read_truth_csv`) scores
the flight against it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Protocol

import numpy as np

from companion.types import VehicleState

HEADER = "t_mono_s,x_enu_m,y_enu_m,z_enu_m"


class _StampedTruth(Protocol):
    def stamped_true_state(self) -> tuple[VehicleState, float]: ...


class TruthLogger:
    """A thread sampling ``source.stamped_true_state()`` at ``rate_hz`` into ``path``."""

    def __init__(
        self,
        source: _StampedTruth,
        path: Path,
        body_point_flu_m: tuple[float, float, float] | np.ndarray,
        rate_hz: float = 100.0,
    ) -> None:
        self.source, self.path, self.rate_hz = source, Path(path), rate_hz
        self.body_point_flu_m = np.asarray(body_point_flu_m, dtype=float)
        self.rows = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth-log", daemon=True)

    def start(self) -> TruthLogger:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        last_t = -1.0
        next_flush = time.monotonic() + 1.0
        with self.path.open("w", buffering=1 << 16) as f:
            f.write(HEADER + "\n")
            while not self._stop.wait(1.0 / self.rate_hz):
                state, t_mono = self.source.stamped_true_state()
                if t_mono <= last_t or not state.is_finite():
                    continue
                last_t = t_mono
                p = state.p_enu_m + state.R_enu_flu @ self.body_point_flu_m
                f.write(f"{t_mono:.6f},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}\n")
                self.rows += 1
                if time.monotonic() >= next_flush:
                    f.flush()
                    next_flush += 1.0
