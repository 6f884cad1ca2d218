"""The flight controller's IMU errors: white noise and a bias that starts off and walks.

One seeded model per vehicle, sampled by whatever reads the IMU (the inner loop at its
rate, HIGHRES_IMU, the lockstep estimator's samples), so every reader sees the *same* bias
(one physical sensor) and its own white noise:

* **Bias.** Each axis starts at a draw of ``N(0, bias)`` and then walks (a Wiener process
  with ``bias_walk`` per square-root second), advanced by the time between reads. The bias
  here is what is left *after* PX4's calibration; the inner loop sees it less the part
  EKF2's bias estimate removes (:class:`ImuErrors.inner_bias_fraction`).
* **Noise.** White Gaussian, ``gyro_noise_rad_s`` / ``accel_noise_m_s2`` per sample at
  :data:`NOISE_REF_RATE_HZ` (PX4's published gyro, ``IMU_GYRO_RATEMAX`` 400 Hz, with the
  airframe's vibration in it). A reader that averages over a longer interval (PX4's
  ``vehicle_imu`` integrates over ``1 / IMU_INTEG_RATE``, HIGHRES_IMU at 50 Hz carries that
  average) sees it divided by the square root of the ratio.

Body FRD or FLU, whichever the caller passes: the errors are per body axis.
"""

from __future__ import annotations

import math

import numpy as np

from companion.frames import Vec3
from companion.params import boolean, check_fields, real, settings

#: The rate at which ``*_noise_*`` is the per-sample standard deviation (Hz).
NOISE_REF_RATE_HZ = 400.0

#: PX4's vehicle_imu integrates over 1 / IMU_INTEG_RATE (200 Hz): HIGHRES_IMU carries that
#: average, so its noise is the 400 Hz sample's over sqrt(2)
HIGHRES_AVERAGE_S = 1.0 / 200.0


@settings
class ImuErrors:
    """``[imu_errors]``: the IMU's noise and bias (all 1-sigma, per body axis).

    Defaults: a soft-mounted flight controller on a 450-650 size quad. The gyro noise is
    what PX4 logs before its low-pass on such a frame (sensor noise plus vibration, about
    1.7 deg/s); the biases are the residuals of a factory calibration (0.2 deg/s, 0.05 m/s^2)
    and MEMS random walks of the ICM-42688 class.
    """

    gyro_noise_rad_s: float = real(0.0, 1.0, "rad/s", default=0.03, doc="per 400 Hz sample")
    gyro_bias_rad_s: float = real(0.0, 0.5, "rad/s", default=0.0035, doc="at start")
    gyro_bias_walk_rad_s_rt_s: float = real(
        0.0, 0.1, "rad/s/sqrt(s)", default=1e-4, doc="random walk of the gyro bias"
    )
    accel_noise_m_s2: float = real(0.0, 10.0, "m/s^2", default=0.05, doc="per 400 Hz sample")
    accel_bias_m_s2: float = real(0.0, 2.0, "m/s^2", default=0.05, doc="at start")
    accel_bias_walk_m_s2_rt_s: float = real(
        0.0, 1.0, "m/s^2/sqrt(s)", default=1e-3, doc="random walk of the accelerometer bias"
    )
    inner_bias_fraction: float = real(
        0.0,
        1.0,
        "1",
        default=0.2,
        doc="share of the gyro bias the inner loop sees after EKF2's bias estimate removes "
        "the rest (PX4 vehicle_angular_velocity subtracts estimator_sensor_bias)",
    )

    highres_noise: bool = boolean(
        default=True,
        doc="HIGHRES_IMU (what the service's estimator reads) carries the white noise too, "
        "as PX4's does (off: only the bias residual, for error budgets)",
    )

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def none(cls) -> ImuErrors:
        """A perfect IMU (error budgets, unit tests)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class _Normals:
    """Standard normal 3-vectors drawn in blocks (a draw per call costs more than the rest
    of a 400 Hz tick's IMU model)."""

    BLOCK = 4096

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf = rng.standard_normal((self.BLOCK, 3))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i >= self.BLOCK:
            self._buf = self._rng.standard_normal((self.BLOCK, 3))
            self._i = 0
        v: np.ndarray = self._buf[self._i]
        self._i += 1
        return v


class ImuErrorModel:
    """Seeded IMU errors; see the module docstring."""

    def __init__(self, errors: ImuErrors | None = None, seed: int = 0) -> None:
        self.errors = errors or ImuErrors()
        self._rng = np.random.default_rng(seed)
        e = self.errors
        self.gyro_bias = self._rng.normal(0.0, 1.0, 3) * e.gyro_bias_rad_s
        self.accel_bias = self._rng.normal(0.0, 1.0, 3) * e.accel_bias_m_s2
        self._t_s: float | None = None
        self._n = _Normals(self._rng)

    def advance(self, t_s: float) -> None:
        """Walk the biases to ``t_s`` (reads at earlier times do not walk them back)."""
        if self._t_s is None:
            self._t_s = t_s
            return
        dt = t_s - self._t_s
        if dt <= 0.0:
            return
        self._t_s = t_s
        e = self.errors
        rt = math.sqrt(dt)
        if e.gyro_bias_walk_rad_s_rt_s > 0.0:
            self.gyro_bias = self.gyro_bias + self._n.next() * (e.gyro_bias_walk_rad_s_rt_s * rt)
        if e.accel_bias_walk_m_s2_rt_s > 0.0:
            self.accel_bias = self.accel_bias + self._n.next() * (e.accel_bias_walk_m_s2_rt_s * rt)

    @staticmethod
    def _scale(average_s: float) -> float:
        """Noise of an average over ``average_s`` relative to one 400 Hz sample."""
        return math.sqrt(min(1.0, 1.0 / (NOISE_REF_RATE_HZ * max(average_s, 1e-9))))

    def gyro(
        self,
        t_s: float,
        omega_rad_s: Vec3,
        *,
        average_s: float = 0.0,
        inner: bool = False,
        noise: bool = True,
    ) -> np.ndarray:
        """The measured rate of the true ``omega_rad_s`` at ``t_s``; ``inner``: as PX4
        publishes it (its rate controller, HIGHRES_IMU): the bias less EKF2's estimate."""
        self.advance(t_s)
        e = self.errors
        bias = self.gyro_bias * (e.inner_bias_fraction if inner else 1.0)
        white = self._n.next() * (e.gyro_noise_rad_s * self._scale(average_s)) if noise else 0.0
        gyro: np.ndarray = np.asarray(omega_rad_s, dtype=float) + bias + white
        return gyro

    def accel(
        self,
        t_s: float,
        f_m_s2: Vec3,
        *,
        average_s: float = 0.0,
        inner: bool = False,
        noise: bool = True,
    ) -> np.ndarray:
        """The measured specific force of the true ``f_m_s2`` at ``t_s``; ``inner``: less
        EKF2's bias estimate, as PX4 publishes it (HIGHRES_IMU)."""
        self.advance(t_s)
        e = self.errors
        bias = self.accel_bias * (e.inner_bias_fraction if inner else 1.0)
        white = self._n.next() * (e.accel_noise_m_s2 * self._scale(average_s)) if noise else 0.0
        accel: np.ndarray = np.asarray(f_m_s2, dtype=float) + bias + white
        return accel
