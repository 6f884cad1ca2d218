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

import numpy as np

from companion.frames import exp_so3, log_so3, matrix_to_quat
from companion.params import check_fields, load, load_each, real, settings, vector
from companion.section import Section
from companion.types import MocapSample, VehicleState


@settings
class _DropoutWindow:
    """A ``[[dropouts]]`` table: every sample measured in ``[start_s, end_s)`` is lost."""

    start_s: float = real(0.0, 1e6, "s")
    end_s: float = real(0.0, 1e6, "s")


@settings
class MocapConfig:
    rate_hz: float = real(1.0, 2000.0, "Hz", default=120.0)
    position_noise_m: float = real(0.0, 1.0, "m", default=0.001, doc="1-sigma per axis")
    attitude_noise_deg: float = real(0.0, 45.0, "deg", default=0.3, doc="1-sigma per body axis")
    latency_s: float = real(0.0, 1.0, "s", default=0.008)
    latency_jitter_s: float = real(0.0, 1.0, "s", default=0.0, doc="std of a Gaussian jitter")
    dropout_probability: float = real(0.0, 1.0, "1", default=0.0)
    #: ``(start_s, end_s)`` of the ``[[dropouts]]`` tables
    dropout_windows_s: tuple[tuple[float, float], ...] = ()
    body_point_flu_m: np.ndarray = vector(
        -2.0, 2.0, "m", default=[0.0, 0.0, 0.0], doc="measured point, from the CG"
    )
    phase_s: float = real(
        0.0, 1.0, "s", default=0.0, doc="first measurement time offset within a period"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        for start, end in self.dropout_windows_s:
            if not end > start:
                raise ValueError(f"dropout window ({start}, {end}) must end after it starts")

    @classmethod
    def from_section(cls, s: Section) -> MocapConfig:
        """Read a ``[mocap]`` table (all keys optional; defaults are the paper's setup:
        120 Hz, 1 mm, 0.3 deg, 8 ms)."""
        windows = tuple((w.start_s, w.end_s) for w in load_each(_DropoutWindow, s, "dropouts"))
        return load(cls, s, dropout_windows_s=windows)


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
