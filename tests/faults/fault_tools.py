"""Measuring tools for the fault matrix: a background recorder of the simulator's truth
and mode next to the service's telemetry, on the one clock both processes share
(CLOCK_MONOTONIC on this host), and timeline helpers."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from service_harness import Flight


@dataclass(frozen=True)
class TruthSample:
    t_s: float  # monotonic time the true state belongs to
    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    mode: str
    armed: bool
    landed: bool
    failsafe: str


class Recorder:
    """Polls the simulator's status at ``rate_hz`` in a thread (truth, PX4 mode, armed);
    the service's telemetry is in ``flight.client.telemetry`` (20 Hz, stamped ``t_s``)."""

    def __init__(self, f: Flight, rate_hz: float = 50.0) -> None:
        self.f = f
        self.period_s = 1.0 / rate_hz
        self.truth: list[TruthSample] = []
        self.statuses: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self.t0 = time.monotonic()
        self._tm0 = len(f.client.telemetry)

    def __enter__(self) -> Recorder:
        self._th.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._th.join(2.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                s = self.f.sim.status()
            except Exception:
                break
            self.statuses.append(s)
            self.truth.append(
                TruthSample(
                    float(s["t_mono_s"]),
                    np.array(s["p_enu_m"]),
                    np.array(s["v_enu_m_s"]),
                    str(s["mode"]),
                    bool(s["armed"]),
                    bool(s["landed"]),
                    str(s["failsafe"]),
                )
            )
            self._stop.wait(self.period_s)

    # --- views --------------------------------------------------------------------------

    def telemetry(self) -> list[dict[str, Any]]:
        """Telemetry received since the recorder was made."""
        return list(self.f.client.telemetry[self._tm0 :])

    def truth_at(self, t_s: float) -> np.ndarray:
        """True position at monotonic ``t_s`` (linear interpolation of the samples)."""
        ts = np.array([s.t_s for s in self.truth])
        ps = np.array([s.p_enu_m for s in self.truth])
        return np.array([np.interp(t_s, ts, ps[:, i]) for i in range(3)])

    def tracking_errors(self, t_from: float, t_to: float) -> np.ndarray:
        """|truth - reference| (m) at every telemetry message with a reference in the window."""
        out = []
        t_first = self.truth[0].t_s if self.truth else np.inf
        t_last = self.truth[-1].t_s if self.truth else -np.inf
        for m in self.telemetry():
            t = float(m["t_s"])
            if not (t_from <= t <= t_to and t_first <= t <= t_last) or m["reference"] is None:
                continue
            out.append(np.linalg.norm(self.truth_at(t) - np.array(m["reference"]["p_enu_m"])))
        return np.array(out)

    def estimate_errors(self, t_from: float, t_to: float) -> np.ndarray:
        """|estimate - truth| (m) at every telemetry message in the window."""
        out = []
        for m in self.telemetry():
            t = float(m["t_s"])
            inside = bool(self.truth) and self.truth[0].t_s <= t <= self.truth[-1].t_s
            if t_from <= t <= t_to and m["pose"] is not None and inside:
                est = np.array(m["pose"]["p_enu_m"])
                out.append(np.linalg.norm(est - self.truth_at(t)))
        return np.array(out)

    def states(self) -> list[tuple[float, str]]:
        """(t, service state) at every change in the telemetry."""
        out: list[tuple[float, str]] = []
        for m in self.telemetry():
            if not out or out[-1][1] != m["state"]:
                out.append((float(m["t_s"]), str(m["state"])))
        return out

    def modes(self) -> list[tuple[float, str, bool]]:
        """(t, PX4 mode, armed) at every change."""
        out: list[tuple[float, str, bool]] = []
        for s in self.truth:
            if not out or out[-1][1:] != (s.mode, s.armed):
                out.append((s.t_s, s.mode, s.armed))
        return out


def timeline(f: Flight, t_from: float, seconds: float) -> list[tuple[float, str, str, bool]]:
    """(t since t_from, service state, PX4 mode, armed) at every change, polled at 50 Hz,
    until ``seconds`` passed or the vehicle is disarmed with the service idle or gone."""
    out: list[tuple[float, str, str, bool]] = []
    t_end = t_from + seconds
    while time.monotonic() < t_end:
        tm = f.client.last()
        st = f.sim.status()
        row = (str(tm["state"]) if tm else "?", str(st["mode"]), bool(st["armed"]))
        if not out or out[-1][1:] != row:
            out.append((time.monotonic() - t_from, *row))
        service_gone = time.monotonic() - f.client.last_rx > 1.0
        if not st["armed"] and (service_gone or (tm and tm["state"] in ("waiting", "ready"))):
            break
        time.sleep(0.02)
    return out


def first(rows: list[tuple[float, str, str, bool]], *, state: str = "", mode: str = "") -> float:
    """Time of the first row in ``state`` (service) or ``mode`` (PX4)."""
    for t, s, m, _ in rows:
        if (state and s == state) or (mode and m == mode):
            return t
    raise AssertionError(f"never reached {state or mode}: {rows}")


def counters(f: Flight) -> dict[str, Any]:
    st = f.client.status()
    assert st is not None, "no status reply"
    return st
