"""Measuring tools for the fault matrix: a background recorder of the simulator's truth
and mode next to the service's telemetry, on the one clock both processes share
(CLOCK_MONOTONIC on this host), and timeline helpers."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.service.lifecycle import STREAMING
from sim.harness import Flight, FlightStack, fly_up

#: service states in which it streams setpoints (and owns offboard once airborne)
STREAMING_STATES = frozenset(s.value for s in STREAMING)
#: PX4's offboard-loss timeout (the shim's default, as PX4's)
COM_OF_LOSS_T_S = 1.0
#: the PX4 links a row that involves the link runs on (issue 24): MAVLink through MAVSDK,
#: and PX4 v1.18's own Zenoh bridge (``[px4] link = "zenoh"``, ``sim run --px4-link zenoh``)
LINKS = ("mavlink", "zenoh")


# --- the shared flight ---------------------------------------------------------------------


class SharedFlight:
    """One flying stack shared by the fly-through rows (``airborne``); rebuilt when a row
    left the vehicle anywhere but hovering in offboard. Every instance is in
    :data:`SHARED_FLIGHTS`, so that :func:`close_shared_flights` can stop them all before a
    test that flies a stack of its own."""

    def __init__(self, base: Path, px4_link: str = "mavlink") -> None:
        SHARED_FLIGHTS.append(self)
        self.base = base
        self.px4_link = px4_link
        self.n = 0
        self.stack: FlightStack | None = None
        self.flight: Flight | None = None

    def healthy(self) -> bool:
        f = self.flight
        if f is None or f.svc.poll() is not None:
            return False
        try:
            st = f.sim.status()
        except Exception:
            return False
        return (
            f.client.state() == "flying"
            and st["mode"] == "Offboard"
            and st["armed"]
            and (f.client.last() or {}).get("task", {}).get("kind") in ("hover", "takeoff")
        )

    def get(self) -> Flight:
        if not self.healthy():
            close_shared_flights()  # one stack at a time: the other link's flight too
            self.n += 1
            d = self.base / f"{self.px4_link}-flight{self.n}"
            d.mkdir(parents=True)
            self.stack = FlightStack(d)
            self.flight = self.stack.make(px4_link=self.px4_link)
            fly_up(self.flight)
            time.sleep(2.0)  # the take-off transient settles (else it shows in row figures)
        assert self.flight is not None
        return self.flight

    def close(self) -> None:
        if self.stack is not None:
            self.stack.close()
        self.stack = self.flight = None


SHARED_FLIGHTS: list[SharedFlight] = []


def close_shared_flights() -> None:
    """Stop every shared flight (a test with its own stack is about to fly)."""
    for sf in SHARED_FLIGHTS:
        sf.close()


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

    def truth_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """True position(s) at monotonic ``t_s`` (linear interpolation of the samples)."""
        ts = np.array([s.t_s for s in self.truth])
        ps = np.array([s.p_enu_m for s in self.truth])
        return np.stack([np.interp(t_s, ts, ps[:, i]) for i in range(3)], axis=-1)

    def _errors(self, t_from: float, t_to: float, field: str) -> np.ndarray:
        """|truth - telemetry ``field``.p_enu_m| (m) at every telemetry message in the
        window that has the field and lies within the recorded truth."""
        if not self.truth:
            return np.zeros(0)
        lo, hi = max(t_from, self.truth[0].t_s), min(t_to, self.truth[-1].t_s)
        rows = [
            (float(m["t_s"]), m[field]["p_enu_m"])
            for m in self.telemetry()
            if m[field] is not None and lo <= float(m["t_s"]) <= hi
        ]
        if not rows:
            return np.zeros(0)
        t = np.array([r[0] for r in rows])
        p = np.array([r[1] for r in rows], dtype=float)
        return np.linalg.norm(self.truth_at(t) - p, axis=1)

    def tracking_errors(self, t_from: float, t_to: float) -> np.ndarray:
        """|truth - reference| (m) at every telemetry message with a reference in the window."""
        return self._errors(t_from, t_to, "reference")

    def estimate_errors(self, t_from: float, t_to: float) -> np.ndarray:
        """|estimate - truth| (m) at every telemetry message in the window."""
        return self._errors(t_from, t_to, "pose")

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


def event_after(f: Flight, t_from: float, text: str) -> float | None:
    """When the service itself logged the first event containing ``text`` after
    ``t_from`` (its CLOCK_MONOTONIC, the tests' clock), as seconds since ``t_from``; the
    20 Hz telemetry shows a state up to 170 ms later on a busy host."""
    st = f.client.status()
    for e in (st or {}).get("events", []):
        if e["t_s"] >= t_from and text in e["text"]:
            return float(e["t_s"]) - t_from
    return None


def modes_since(f: Flight, t_s: float) -> list[tuple[float, str, bool]]:
    """The shim's mode log (monotonic s, mode, armed) since ``t_s``."""
    return [(float(t), str(m), bool(a)) for t, m, a in f.sim.call("mode_log", since_s=t_s)]


class HostSteal:
    """The share of CPU time the hypervisor took from this VM (``steal`` in /proc/stat)
    between entering and leaving; 0 on bare metal or where the kernel does not count it.

    A guest cannot keep deadlines through steal: no priority inside the VM runs a vCPU
    the host has descheduled (measured here: 13-22 % steal with both cores loaded turns a
    SCHED_FIFO loop's 2 ms p99 lateness into 11-17 ms)."""

    def __init__(self) -> None:
        self.fraction = 0.0

    @staticmethod
    def _read() -> tuple[int, int]:
        try:
            with open("/proc/stat") as fh:
                v = [int(x) for x in fh.readline().split()[1:9]]
        except (OSError, ValueError):
            return 0, 0
        return (v[7] if len(v) > 7 else 0), sum(v)

    def __enter__(self) -> HostSteal:
        self._s0, self._t0 = self._read()
        return self

    def __exit__(self, *exc: object) -> None:
        s1, t1 = self._read()
        self.fraction = (s1 - self._s0) / (t1 - self._t0) if t1 > self._t0 else 0.0
