"""What the estimator's two filters and its facade share: the kinematic state type, the
innovation gate's signature and its verdicts.

Owns no state. World ENU, body FLU, quaternion ``q_enu_flu`` (w, x, y, z), stamps on the
receiver's monotonic clock (see :mod:`companion.estimation.estimator`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final, NamedTuple


class KinematicState(NamedTuple):
    """One state of either filter: a buffered inertial state or the mocap-only state.

    The filters store their states as plain tuples in this field order (:data:`Entry`): a
    ``NamedTuple`` costs about 250 ns more to build and unpack, 4 % of an IMU sample's
    processing. Code reads them by unpacking into locals of the same names, or wraps one
    (``KinematicState._make(entry)``) to read it by field name.
    """

    t_s: float  # stamp, receiver monotonic clock (s)
    px: float  # position, world ENU (m)
    py: float
    pz: float
    vx: float  # velocity, world ENU (m/s)
    vy: float
    vz: float
    qw: float  # attitude q_enu_flu, unit (w, x, y, z)
    qx: float
    qy: float
    qz: float
    ax: float  # kinematic acceleration dv/dt, world ENU (m/s^2)
    ay: float
    az: float
    wx: float  # body rate, body FLU (rad/s)
    wy: float
    wz: float


#: A :class:`KinematicState` as a plain tuple (same fields, same order): the type of the
#: inertial filter's ring-buffer entries (one built at every IMU sample) and of the
#: mocap-only state. A ``KinematicState`` is an ``Entry`` too.
Entry = tuple[
    float, float, float, float, float, float, float, float, float,
    float, float, float, float, float, float, float, float,
]  # fmt: skip

#: Position of ``t_s`` in an :data:`Entry`: the one field read alone (the buffer search, the
#: mocap-only state's stamp).
T_S: Final = KinematicState._fields.index("t_s")

#: Placeholder before any state: stamped ``-inf``, all else zero.
EMPTY: Final = KinematicState(-math.inf, *(0.0,) * 16)

#: The innovation gate (:meth:`~.gating.InnovationGate.verdict`): position innovation ``y``
#: (ENU, m), attitude innovation ``e`` (rad), their predicted variances per axis ``s_p``,
#: ``s_q`` -> :data:`FUSE`, :data:`REJECT` or :data:`RESET`.
Gate = Callable[[float, float, float, float, float, float, float, float], int]

# Gate verdicts, and what a filter's mocap correction returns.
FUSE: Final = 0  # inside the gate: the sample was fused
REJECT: Final = 1  # outside the gate: not used
RESET: Final = 2  # outside, and the offset is sustained: the filter jumped to the pose
TOO_OLD: Final = 3  # (correction only) older than the filter's state or buffer: not used
