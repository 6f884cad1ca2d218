"""Link fault injection for the shim: drop or delay traffic for a window, packet loss,
jitter, silenced heartbeats. All off by default; random draws use a seeded generator, so
the same seed and the same traffic give the same losses.

Thread-safe: tests and the control channel configure faults from other threads while the
autopilot loop asks :meth:`LinkFaults.route` for every datagram.
"""

from __future__ import annotations

import math
import random
import threading
from dataclasses import dataclass, field

DIRECTIONS = ("rx", "tx", "both")


def _dirs(direction: str) -> tuple[str, ...]:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction {direction!r} must be one of {DIRECTIONS}")
    return ("rx", "tx") if direction == "both" else (direction,)


@dataclass
class _Window:
    start_s: float
    end_s: float
    delay_s: float = 0.0

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


@dataclass
class _DirFaults:
    drops: list[_Window] = field(default_factory=list)
    delays: list[_Window] = field(default_factory=list)
    loss_probability: float = 0.0
    jitter_s: float = 0.0
    last_release_s: float = -math.inf
    dropped: int = 0
    delayed: int = 0


class LinkFaults:
    """Per-direction fault state: ``rx`` is traffic *to* the autopilot, ``tx`` from it."""

    def __init__(self, seed: int = 0) -> None:
        self._lock = threading.Lock()
        self._rng = random.Random(seed)
        self._seed = seed
        self._dirs = {"rx": _DirFaults(), "tx": _DirFaults()}
        self._heartbeat_stop: _Window | None = None

    # --- configuration (any thread) ---------------------------------------------------

    def drop(self, now_s: float, duration_s: float, direction: str = "both") -> None:
        """Drop every datagram in ``direction`` for ``duration_s`` from ``now_s``."""
        _check_duration(duration_s)
        with self._lock:
            for d in _dirs(direction):
                self._dirs[d].drops.append(_Window(now_s, now_s + duration_s))

    def delay(
        self, now_s: float, duration_s: float, delay_s: float, direction: str = "both"
    ) -> None:
        """Hold back every datagram sent during the window by ``delay_s`` (order kept)."""
        _check_duration(duration_s)
        if not (math.isfinite(delay_s) and 0.0 <= delay_s <= 60.0):
            raise ValueError(f"delay_s = {delay_s!r} must be in 0..60 s")
        with self._lock:
            for d in _dirs(direction):
                self._dirs[d].delays.append(_Window(now_s, now_s + duration_s, delay_s))

    def set_loss(self, probability: float, direction: str = "both") -> None:
        """Lose each datagram independently with ``probability`` (seeded)."""
        if not (math.isfinite(probability) and 0.0 <= probability <= 1.0):
            raise ValueError(f"loss probability {probability!r} must be in 0..1")
        with self._lock:
            for d in _dirs(direction):
                self._dirs[d].loss_probability = probability

    def set_jitter(self, max_s: float, direction: str = "both") -> None:
        """Delay each datagram by a uniform random 0..``max_s`` (FIFO order kept)."""
        if not (math.isfinite(max_s) and 0.0 <= max_s <= 10.0):
            raise ValueError(f"jitter {max_s!r} must be in 0..10 s")
        with self._lock:
            for d in _dirs(direction):
                self._dirs[d].jitter_s = max_s

    def stop_heartbeats(self, now_s: float, duration_s: float | None = None) -> None:
        """Stop sending HEARTBEAT (everything else flows) for ``duration_s`` (None: until
        :meth:`resume_heartbeats`)."""
        end = math.inf if duration_s is None else now_s + _check_duration(duration_s)
        with self._lock:
            self._heartbeat_stop = _Window(now_s, end)

    def resume_heartbeats(self) -> None:
        with self._lock:
            self._heartbeat_stop = None

    def clear(self) -> None:
        """Remove every fault (counters are kept)."""
        with self._lock:
            for f in self._dirs.values():
                f.drops.clear()
                f.delays.clear()
                f.loss_probability = 0.0
                f.jitter_s = 0.0
            self._heartbeat_stop = None

    # --- queries (loop thread) ----------------------------------------------------------

    def heartbeats_stopped(self, now_s: float) -> bool:
        with self._lock:
            w = self._heartbeat_stop
            return w is not None and w.active(now_s)

    def route(self, now_s: float, direction: str) -> float | None:
        """Release time of one datagram seen at ``now_s``, or ``None`` if it is lost."""
        with self._lock:
            f = self._dirs[direction]
            f.drops = [w for w in f.drops if w.end_s > now_s]
            f.delays = [w for w in f.delays if w.end_s > now_s]
            if any(w.active(now_s) for w in f.drops):
                f.dropped += 1
                return None
            if f.loss_probability > 0.0 and self._rng.random() < f.loss_probability:
                f.dropped += 1
                return None
            delay = max((w.delay_s for w in f.delays if w.active(now_s)), default=0.0)
            if f.jitter_s > 0.0:
                delay += self._rng.uniform(0.0, f.jitter_s)
            release = now_s + delay
            if release < f.last_release_s:
                release = f.last_release_s  # keep FIFO order
            f.last_release_s = release
            if release > now_s:
                f.delayed += 1
            return release

    def counters(self) -> dict[str, int]:
        with self._lock:
            return {
                "rx_dropped": self._dirs["rx"].dropped,
                "tx_dropped": self._dirs["tx"].dropped,
                "rx_delayed": self._dirs["rx"].delayed,
                "tx_delayed": self._dirs["tx"].delayed,
            }

    def active(self, now_s: float) -> bool:
        with self._lock:
            any_window = any(
                w.active(now_s) for f in self._dirs.values() for w in f.drops + f.delays
            )
            rand = any(f.loss_probability > 0 or f.jitter_s > 0 for f in self._dirs.values())
            hb = self._heartbeat_stop is not None and self._heartbeat_stop.active(now_s)
            return any_window or rand or hb


def _check_duration(duration_s: float) -> float:
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= 3600.0):
        raise ValueError(f"duration_s = {duration_s!r} must be in (0, 3600] s")
    return duration_s


# --- bad data in the outgoing telemetry (fault row 26) ---------------------------------------

#: the streams :class:`DataFaults` corrupts: HIGHRES_IMU; ATTITUDE and ATTITUDE_QUATERNION;
#: LOCAL_POSITION_NED
DATA_STREAMS = ("imu", "attitude", "local_position")
#: what it does to them: NaN values; values out of any physical range (a 50 rad/s gyro and
#: a 20 g accelerometer, a quaternion of norm 1.5, a position 100 km out at 500 m/s);
#: the values of the window's first message repeated (a stuck sensor, stamps advancing);
#: stamps shifted by ``offset_s`` (default +5 s for time_jump, -0.3 s for time_back)
DATA_FAULT_KINDS = ("non_finite", "implausible", "frozen", "time_jump", "time_back")
_DEFAULT_OFFSET_S = {"time_jump": 5.0, "time_back": -0.3}


@dataclass
class _DataFault:
    kind: str
    start_s: float
    end_s: float
    offset_s: float = 0.0
    frozen: dict[str, tuple[float, ...]] = field(default_factory=dict)  # by message name


class DataFaults:
    """Corrupts the content of the companion link's telemetry for a window (the values
    and stamps PX4 puts into the messages, not the transport: the messages still arrive,
    well-formed, at their rates). Used from the autopilot loop only (the runner posts
    the configuration there)."""

    def __init__(self) -> None:
        self._faults: dict[str, _DataFault] = {}
        self.corrupted: dict[str, int] = {}  # messages sent corrupted, by message name

    def set(
        self,
        now_s: float,
        stream: str,
        kind: str,
        duration_s: float,
        offset_s: float | None = None,
    ) -> None:
        if stream not in DATA_STREAMS:
            raise ValueError(f"stream {stream!r} must be one of {DATA_STREAMS}")
        if kind not in DATA_FAULT_KINDS:
            raise ValueError(f"kind {kind!r} must be one of {DATA_FAULT_KINDS}")
        _check_duration(duration_s)
        off = _DEFAULT_OFFSET_S.get(kind, 0.0) if offset_s is None else float(offset_s)
        if not (math.isfinite(off) and abs(off) <= 3600.0):
            raise ValueError(f"offset_s = {offset_s!r} must be within +-3600 s")
        self._faults[stream] = _DataFault(kind, now_s, now_s + duration_s, off)

    def clear(self) -> None:
        self._faults.clear()

    def apply(
        self, stream: str, message: str, now_s: float, stamp_s: float, values: tuple[float, ...]
    ) -> tuple[float, tuple[float, ...]]:
        """(stamp, values) as the faulty PX4 sends them (unchanged outside a window).
        ``values``' layout per stream: imu (ax, ay, az, gx, gy, gz) FRD; attitude
        (w, x, y, z), or (roll, pitch, yaw, p, q, r) for ATTITUDE (6 values); local_position
        (x, y, z, vx, vy, vz) NED."""
        f = self._faults.get(stream)
        if f is None or not (f.start_s <= now_s < f.end_s):
            if f is not None and now_s >= f.end_s:
                del self._faults[stream]
            return stamp_s, values
        self.corrupted[message] = self.corrupted.get(message, 0) + 1
        if f.kind == "non_finite":
            return stamp_s, (math.nan,) * len(values)
        if f.kind == "implausible":
            return stamp_s, _implausible(stream, values)
        if f.kind == "frozen":
            return stamp_s, f.frozen.setdefault(message, values)
        return stamp_s + f.offset_s, values  # time_jump, time_back

    def counters(self) -> dict[str, int]:
        return dict(self.corrupted)


def _implausible(stream: str, values: tuple[float, ...]) -> tuple[float, ...]:
    if stream == "imu":  # 20 g down, 50 rad/s roll: beyond a 16 g / 2000 deg/s sensor
        return (values[0], values[1], -200.0, 50.0, values[4], values[5])
    if stream == "attitude":
        if len(values) == 4:  # a quaternion of norm 1.5
            return tuple(1.5 * v for v in values)
        return (7.0, values[1], values[2], *values[3:])  # a roll angle beyond pi
    return (1.0e5, values[1], values[2], values[3], values[4], 500.0)
