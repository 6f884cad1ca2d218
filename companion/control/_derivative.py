"""Filtered numerical derivative of a 3-vector, for the ``w_ref'`` / ``Omega_d'`` terms of the
actuator-path torque laws (docs/paper.md §3: "a filtered numerical derivative is acceptable
where documented"). Plain floats (the control hot path, see :mod:`companion.control._v3`).

``update(x, t)`` forms the backward difference ``(x - x_prev) / (t - t_prev)``, clamps each
component to ``+-max_abs`` (so a jump of the reference, e.g. a path that starts at full speed,
gives a bounded kick instead of ``jump / dt``), and low-passes it, first order and dt aware,
at ``cutoff_hz``. The output is zero on the first call, after :meth:`reset`, and unchanged
when time does not advance; ``cutoff_hz = 0`` disables the whole thing (always zero: the
paper's ``R_ref'' = 0``).
"""

from __future__ import annotations

import math

from companion.control._v3 import V

_ZERO: V = (0.0, 0.0, 0.0)


class FilteredDerivative:
    """``d x / dt`` of a 3-vector, clamped and low-passed (module docstring)."""

    def __init__(self, cutoff_hz: float, max_abs: float) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz >= 0.0):
            raise ValueError(f"cutoff_hz = {cutoff_hz!r} must be finite and >= 0 (Hz)")
        if not (max_abs > 0.0):  # inf is allowed: no clamp
            raise ValueError(f"max_abs = {max_abs!r} must be > 0 (units of x per s)")
        self.cutoff_hz = float(cutoff_hz)
        self.max_abs = float(max_abs)
        self._t: float | None = None
        self._x: V | None = None
        self._d: V = _ZERO

    @property
    def enabled(self) -> bool:
        return self.cutoff_hz > 0.0

    @property
    def value(self) -> V:
        return self._d

    def reset(self) -> None:
        self._t = None
        self._x = None
        self._d = _ZERO

    def update(self, x: V, t_s: float) -> V:
        """Feed ``x`` at time ``t_s`` (s); return the filtered derivative (units of x per s)."""
        if self.cutoff_hz <= 0.0:
            return _ZERO
        t_prev, x_prev = self._t, self._x
        if t_prev is not None and t_s <= t_prev:
            return self._d  # time did not advance (or went back): keep the last value
        self._t, self._x = t_s, x
        if t_prev is None or x_prev is None:
            return self._d
        dt = t_s - t_prev
        inv = 1.0 / dt
        lim = self.max_abs
        k = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
        d = self._d
        r0 = min(lim, max(-lim, (x[0] - x_prev[0]) * inv))
        r1 = min(lim, max(-lim, (x[1] - x_prev[1]) * inv))
        r2 = min(lim, max(-lim, (x[2] - x_prev[2]) * inv))
        self._d = (d[0] + k * (r0 - d[0]), d[1] + k * (r1 - d[1]), d[2] + k * (r2 - d[2]))
        return self._d
