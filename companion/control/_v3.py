"""Plain-float 3-vector helpers for the control hot path.

numpy pays ~1 us per call on 3-vectors (``np.cross`` ~35 us); the controllers run at
100 Hz-1 kHz and must cost < 100 us a step, so their inner arithmetic is done on Python
floats held in tuples. Vectors are ``(x, y, z)`` tuples, matrices row-major tuples of rows.
"""

from __future__ import annotations

import math

V = tuple[float, float, float]
M = tuple[V, V, V]


def dot(a: V, b: V) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: V, b: V) -> V:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: V) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def scale(a: V, s: float) -> V:
    return (a[0] * s, a[1] * s, a[2] * s)


def col(R: M, j: int) -> V:
    return (R[0][j], R[1][j], R[2][j])


def from_cols(c0: V, c1: V, c2: V) -> M:
    return ((c0[0], c1[0], c2[0]), (c0[1], c1[1], c2[1]), (c0[2], c1[2], c2[2]))


def mtv(R: M, v: V) -> V:
    """``R^T v``."""
    return (
        R[0][0] * v[0] + R[1][0] * v[1] + R[2][0] * v[2],
        R[0][1] * v[0] + R[1][1] * v[1] + R[2][1] * v[2],
        R[0][2] * v[0] + R[1][2] * v[1] + R[2][2] * v[2],
    )


def mv(R: M, v: V) -> V:
    """``R v``."""
    return (dot(R[0], v), dot(R[1], v), dot(R[2], v))


def mtm(A: M, B: M) -> M:
    """``A^T B``: entry (i, j) is column i of A dotted with column j of B."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return (
        (
            a00 * b00 + a10 * b10 + a20 * b20,
            a00 * b01 + a10 * b11 + a20 * b21,
            a00 * b02 + a10 * b12 + a20 * b22,
        ),
        (
            a01 * b00 + a11 * b10 + a21 * b20,
            a01 * b01 + a11 * b11 + a21 * b21,
            a01 * b02 + a11 * b12 + a21 * b22,
        ),
        (
            a02 * b00 + a12 * b10 + a22 * b20,
            a02 * b01 + a12 * b11 + a22 * b21,
            a02 * b02 + a12 * b12 + a22 * b22,
        ),
    )


def skew_vee(A: M) -> V:
    """``vee((A - A^T) / 2)``."""
    return (
        0.5 * (A[2][1] - A[1][2]),
        0.5 * (A[0][2] - A[2][0]),
        0.5 * (A[1][0] - A[0][1]),
    )
