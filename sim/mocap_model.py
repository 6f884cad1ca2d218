"""Motion-capture model: rate, noise, latency and dropouts, seeded (issue "Simulator" item 4).

:meth:`MocapModel.update` is called with the current time and the true state (as often as
the physics steps); it measures the pose on an exact grid of ``rate_hz`` (interpolating
the true state between calls: linear in position, geodesic in attitude), adds noise, and
returns the samples whose delivery time (measurement time + latency) has come. Each
:class:`companion.types.MocapSample` is stamped with its **measurement** time.

Noise: position white Gaussian, ``position_noise_m`` per axis (world ENU); attitude a
white Gaussian rotation vector, ``attitude_noise_deg`` per body axis, applied on the body
side (``R_meas = R exp(hat(delta))``). Latency: ``latency_s`` plus optional Gaussian
jitter of std ``latency_jitter_s`` (the total clipped at zero; deliveries kept in order).
Dropouts: each sample lost with ``dropout_probability`` and every sample measured inside
a scheduled window
``[start, end)`` lost. The measured point is the body point ``body_point_flu_m`` (FLU,
from the centre of gravity): the markers' origin, e.g. the geometric centre is
``-cg_offset_flu_m`` from the CG.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from companion.config import Section
from companion.frames import exp_so3, log_so3, matrix_to_quat
from companion.types import MocapSample, VehicleState


@dataclass(frozen=True, slots=True)
class MocapConfig:
    rate_hz: float = 120.0
    position_noise_m: float = 0.001
    attitude_noise_deg: float = 0.3
    latency_s: float = 0.008
    latency_jitter_s: float = 0.0
    dropout_probability: float = 0.0
    dropout_windows_s: tuple[tuple[float, float], ...] = ()
    body_point_flu_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    phase_s: float = 0.0  # first measurement time offset within a period

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 2000.0):
            raise ValueError(f"mocap rate_hz = {self.rate_hz} must be in [1, 2000] Hz")
        for name in ("position_noise_m", "attitude_noise_deg", "latency_s", "latency_jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"mocap {name} = {v} must be finite and >= 0")
        if not 0.0 <= self.dropout_probability <= 1.0:
            raise ValueError(f"dropout_probability = {self.dropout_probability} not in [0, 1]")
        for start, end in self.dropout_windows_s:
            if not end > start:
                raise ValueError(f"dropout window ({start}, {end}) must end after it starts")

    @classmethod
    def from_section(cls, s: Section) -> MocapConfig:
        """Read a ``[mocap]`` table (all keys optional; defaults are the paper's setup:
        120 Hz, 1 mm, 0.3 deg, 8 ms)."""
        d = cls()
        windows = []
        for w in s.tables("dropouts") if s.has("dropouts") else []:
            start = w.number("start_s", 0.0, 1e6, "s")
            end = w.number("end_s", 0.0, 1e6, "s")
            w.done()
            windows.append((start, end))
        cfg = cls(
            rate_hz=s.number("rate_hz", 1.0, 2000.0, "Hz", d.rate_hz),
            position_noise_m=s.number("position_noise_m", 0.0, 1.0, "m", d.position_noise_m),
            attitude_noise_deg=s.number(
                "attitude_noise_deg", 0.0, 45.0, "deg", d.attitude_noise_deg
            ),
            latency_s=s.number("latency_s", 0.0, 1.0, "s", d.latency_s),
            latency_jitter_s=s.number("latency_jitter_s", 0.0, 1.0, "s", d.latency_jitter_s),
            dropout_probability=s.number(
                "dropout_probability", 0.0, 1.0, "1", d.dropout_probability
            ),
            dropout_windows_s=tuple(windows),
            body_point_flu_m=s.vector("body_point_flu_m", -2.0, 2.0, "m", default=[0.0, 0.0, 0.0]),
            phase_s=s.number("phase_s", 0.0, 1.0, "s", 0.0),
        )
        s.done()
        return cfg


class MocapModel:
    """Seeded motion-capture system; see the module docstring."""

    def __init__(self, config: MocapConfig | None = None, seed: int = 0) -> None:
        self.config = config or MocapConfig()
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng((self.seed, 3))
        self._prev: VehicleState | None = None
        self._k_next: int | None = None  # index of the next measurement on the grid
        self._queue: deque[tuple[float, MocapSample]] = deque()
        self._last_delivery_s = -math.inf
        self.measured = 0
        self.dropped = 0

    def _grid_time(self, k: int) -> float:
        return self.config.phase_s + k / self.config.rate_hz

    def _measure(self, t_m: float, state0: VehicleState, state1: VehicleState) -> None:
        c = self.config
        # interpolate the true state to the measurement time
        span = state1.t_s - state0.t_s
        s = 0.0 if span <= 0.0 else min(1.0, max(0.0, (t_m - state0.t_s) / span))
        p = (1.0 - s) * state0.p_enu_m + s * state1.p_enu_m
        R = state0.R_enu_flu @ exp_so3(s * log_so3(state0.R_enu_flu.T @ state1.R_enu_flu))
        p = p + R @ np.asarray(c.body_point_flu_m, dtype=float)
        # noise drawn for every grid sample, dropped or not, so streams stay aligned
        dp = c.position_noise_m * self._rng.standard_normal(3)
        dphi = math.radians(c.attitude_noise_deg) * self._rng.standard_normal(3)
        u = self._rng.random()
        jitter = c.latency_jitter_s * self._rng.standard_normal() if c.latency_jitter_s else 0.0
        self.measured += 1
        in_window = any(a <= t_m < b for a, b in c.dropout_windows_s)
        if in_window or u < c.dropout_probability:
            self.dropped += 1
            return
        sample = MocapSample(t_s=t_m, p_enu_m=p + dp, q_enu_flu=matrix_to_quat(R @ exp_so3(dphi)))
        delivery = max(self._last_delivery_s, t_m + max(0.0, c.latency_s + jitter))
        self._last_delivery_s = delivery
        self._queue.append((delivery, sample))

    def update(self, t_s: float, true_state: VehicleState) -> list[MocapSample]:
        """Measure everything due up to ``true_state.t_s``; return what is delivered by ``t_s``."""
        if not (math.isfinite(t_s) and true_state.is_finite()):
            raise ValueError("mocap update needs a finite time and a finite true state")
        prev = self._prev if self._prev is not None else true_state
        if self._prev is not None and true_state.t_s < self._prev.t_s - 1e-12:
            raise ValueError(f"true state went back in time: {true_state.t_s} < {self._prev.t_s}")
        if self._k_next is None:
            self._k_next = max(
                0, math.ceil((true_state.t_s - self.config.phase_s) * self.config.rate_hz - 1e-9)
            )
        while (t_m := self._grid_time(self._k_next)) <= true_state.t_s + 1e-9:
            self._measure(t_m, prev, true_state)
            self._k_next += 1
        self._prev = true_state
        out: list[MocapSample] = []
        while self._queue and self._queue[0][0] <= t_s + 1e-9:
            out.append(self._queue.popleft()[1])
        return out
