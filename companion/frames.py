"""Every frame and rotation convention of the project, in one module.

Conventions (stated once, used everywhere):

* World frames: **ENU** (x east, y north, z up; the paper's z-up world, `-m g e3`)
  and **NED** (x north, y east, z down; PX4 and MAVLink).
* Body frames: **FLU** (x forward, y left, z up; the paper's body, `F = (0, 0, T)`)
  and **FRD** (x forward, y right, z down; PX4).
* A rotation matrix ``R_a_b`` maps vectors from frame ``b`` into frame ``a``:
  ``v_a = R_a_b @ v_b``. The paper's ``R`` is ``R_enu_flu``.
* Quaternions are **Hamilton, scalar first: q = (w, x, y, z)**, unit norm, and
  ``q_a_b`` means the same rotation as ``R_a_b``. MAVLink ``ATTITUDE_QUATERNION``
  and MAVSDK use this order; ROS ``geometry_msgs/Quaternion`` stores (x, y, z, w)
  and is reordered only where it is decoded. ``q`` and ``-q`` are the same rotation:
  compare rotations with :func:`rotation_angle_between`.

The controller, planner and estimator work in ENU/FLU only. Conversions to NED/FRD
happen at the MAVLink boundary, conversions from a mocap system's frame at the mocap
boundary, each by calling a function of this module.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import NDArray

Vec3 = NDArray[np.float64]
Mat3 = NDArray[np.float64]
Quat = NDArray[np.float64]

#: Change of basis between ENU and NED (its own inverse): ``v_ned = T_NED_ENU @ v_enu``.
T_NED_ENU: Mat3 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Change of basis between FLU and FRD (its own inverse): ``v_frd = T_FRD_FLU @ v_flu``.
T_FRD_FLU: Mat3 = np.diag([1.0, -1.0, -1.0])

E3: Vec3 = np.array([0.0, 0.0, 1.0])


# --- vectors ---------------------------------------------------------------------------


def enu_to_ned(v_enu: Vec3) -> Vec3:
    """Vector (position, velocity, force, ...) from world ENU to world NED."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v_ned: Vec3) -> Vec3:
    """Vector from world NED to world ENU (the same swap as :func:`enu_to_ned`)."""
    v = np.asarray(v_ned, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def flu_to_frd(v_flu: Vec3) -> Vec3:
    """Body vector (rate, torque, specific force, ...) from FLU to FRD."""
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu(v_frd: Vec3) -> Vec3:
    """Body vector from FRD to FLU (the same flip as :func:`flu_to_frd`)."""
    v = np.asarray(v_frd, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def body_flu_from_world_enu(R_enu_flu: Mat3, v_enu: Vec3) -> Vec3:
    """A world ENU vector (a velocity, a force) expressed in the body FLU frame of the
    attitude ``R_enu_flu`` (body -> world): ``R_enu_flu^T v_enu``."""
    v_flu: Vec3 = np.asarray(R_enu_flu, dtype=float).T @ np.asarray(v_enu, dtype=float)
    return v_flu


# --- rotations ---------------------------------------------------------------------------


def R_ned_frd_from_R_enu_flu(R_enu_flu: Mat3) -> Mat3:
    """Attitude of the body in PX4's frames from the attitude in the paper's frames."""
    return np.asarray(T_NED_ENU @ np.asarray(R_enu_flu, dtype=float) @ T_FRD_FLU)


def R_enu_flu_from_R_ned_frd(R_ned_frd: Mat3) -> Mat3:
    """Attitude in the paper's frames from the attitude in PX4's frames."""
    return np.asarray(T_NED_ENU @ np.asarray(R_ned_frd, dtype=float) @ T_FRD_FLU)


def cross(a: Vec3, b: Vec3) -> Vec3:
    """``a x b`` for 3-vectors: numpy's ``np.cross`` costs ~35 us a call here, this ~1 us."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def hat(w: Vec3) -> Mat3:
    """Skew-symmetric matrix ``Q(w)`` of docs/paper.md eq. (2): ``hat(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(M: Mat3) -> Vec3:
    """Inverse of :func:`hat` (``Q^{-1}`` in the paper), of the skew part of ``M``.

    docs/paper.md §3 reads ``Q^{-1}(M)`` as ``vee((M - M^T)/2)``; this does exactly that,
    so it is exact for skew matrices and well defined for any ``M``.
    """
    S = 0.5 * (np.asarray(M) - np.asarray(M).T)
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def quat_to_matrix(q: Quat) -> Mat3:
    """Rotation matrix ``R_a_b`` of the unit quaternion ``q_a_b = (w, x, y, z)``.

    The quaternion is normalised first; a zero quaternion raises ``ValueError``.
    """
    c = [float(v) for v in np.asarray(q, dtype=float).ravel()]
    n = math.sqrt(sum(v * v for v in c)) if len(c) == 4 else math.nan
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {q!r} has no direction")
    w, x, y, z = (v / n for v in c)  # Python floats: the same doubles, faster arithmetic
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: Mat3) -> Quat:
    """Unit quaternion (w, x, y, z) of a rotation matrix, with ``w >= 0`` (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array(
            [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
        )
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array(
            [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
        )
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array(
            [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
        )
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a ⊗ b`` (so ``R(a ⊗ b) = R(a) @ R(b)``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


_S = math.sqrt(0.5)


def _swap_ned_frd(q: Quat) -> Quat:
    """``q1 ⊗ q ⊗ q2`` for ``R_a_b = T_NED_ENU R T_FRD_FLU``, normalised, ``w >= 0``.

    Both changes of basis are half-turns: ``T_NED_ENU`` about ``(1, 1, 0)/sqrt(2)``
    (``q1 = (0, s, s, 0)``, ``s = sqrt(1/2)``), ``T_FRD_FLU`` about x (``q2 = (0, 1, 0, 0)``).
    Multiplied out, ``q ⊗ q2 = (-x, w, z, -y)`` and ``q1 ⊗ (a, b, c, d) = s (-(b + c),
    a + d, a - d, c - b)``, i.e. ``-s (w + z, x + y, x - y, w - z)``: its own inverse, as
    both bases changes are. A few float operations instead of two 3x3 products.
    """
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {q!r} has no direction")
    k = _S / n if w + z >= 0.0 else -_S / n  # the sign that makes the result's w >= 0
    return np.array([k * (w + z), k * (x + y), k * (x - y), k * (w - z)])


def quat_ned_frd_from_quat_enu_flu(q_enu_flu: Quat) -> Quat:
    """PX4 attitude quaternion (NED world, FRD body) from the paper-frame quaternion
    (the rotation of :func:`R_ned_frd_from_R_enu_flu`; unit, ``w >= 0``)."""
    return _swap_ned_frd(q_enu_flu)


def quat_enu_flu_from_quat_ned_frd(q_ned_frd: Quat) -> Quat:
    """Paper-frame quaternion (ENU world, FLU body) from a PX4 attitude quaternion (the
    rotation of :func:`R_enu_flu_from_R_ned_frd`; unit, ``w >= 0``)."""
    return _swap_ned_frd(q_ned_frd)


def quat_xyzw_to_wxyz(q_xyzw: Quat) -> Quat:
    """Reorder a ROS-style (x, y, z, w) quaternion into this project's (w, x, y, z)."""
    q = np.asarray(q_xyzw, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def quat_wxyz_to_xyzw(q_wxyz: Quat) -> Quat:
    """Reorder this project's (w, x, y, z) quaternion into ROS-style (x, y, z, w)."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.array([q[1], q[2], q[3], q[0]])


def exp_so3(phi: Vec3) -> Mat3:
    """Rotation matrix ``exp(hat(phi))`` (Rodrigues), rotation vector ``phi`` in rad."""
    phi = np.asarray(phi, dtype=float)
    theta = float(np.linalg.norm(phi))
    K = hat(phi)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (math.sin(theta) / theta) * K + ((1 - math.cos(theta)) / theta**2) * (K @ K)


def log_so3(R: Mat3) -> Vec3:
    """Rotation vector ``phi`` (rad) with ``exp_so3(phi) == R``, ``|phi| <= pi``."""
    q = matrix_to_quat(R)
    v = q[1:]
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v
    angle = 2.0 * math.atan2(s, q[0])
    return np.asarray(v * (angle / s), dtype=float)


def rotation_angle_between(R_a: Mat3, R_b: Mat3) -> float:
    """Angle (rad, in [0, pi]) of the relative rotation ``R_a^T R_b``."""
    # via the quaternion of the relative rotation: accurate near 0 and near pi, unlike acos
    q = matrix_to_quat(np.asarray(R_a).T @ np.asarray(R_b))
    return 2.0 * math.atan2(float(np.linalg.norm(q[1:])), abs(float(q[0])))


def orthonormalize(R: Mat3) -> Mat3:
    """Nearest rotation matrix to ``R`` (polar decomposition by SVD)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=float))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return np.asarray(U @ D @ Vt, dtype=float)


# --- angles ------------------------------------------------------------------------------


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def yaw_enu_from_R_enu_flu(R_enu_flu: Mat3) -> float:
    """Heading of the body x axis in ENU, rad, counter-clockwise from east."""
    return math.atan2(float(R_enu_flu[1, 0]), float(R_enu_flu[0, 0]))


def yaw_ned_from_yaw_enu(yaw_enu_rad: float) -> float:
    """PX4 yaw (clockwise from north) from ENU yaw (counter-clockwise from east)."""
    return wrap_angle(math.pi / 2.0 - yaw_enu_rad)


def yaw_enu_from_yaw_ned(yaw_ned_rad: float) -> float:
    """ENU yaw from PX4 yaw (the same reflection as :func:`yaw_ned_from_yaw_enu`)."""
    return wrap_angle(math.pi / 2.0 - yaw_ned_rad)


def R_from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Mat3:
    """``Rz(yaw) Ry(pitch) Rx(roll)``: intrinsic z-y'-x'' Euler angles, in any right frame."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return np.asarray(Rz @ Ry @ Rx, dtype=float)


def euler_zyx_from_R(R: Mat3) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad with ``R == R_from_euler_zyx(roll, pitch, yaw)``."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def euler_zyx_from_quat(q: Quat) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a unit quaternion (w, x, y, z): the angles of
    :func:`euler_zyx_from_R` without building the matrix."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - x * z))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def tilt_angle(R_enu_flu: Mat3) -> float:
    """Angle (rad) between the body z axis and world up."""
    return math.acos(max(-1.0, min(1.0, float(R_enu_flu[2, 2]))))


# --- y-up motion-capture frames ------------------------------------------------------------

#: Change of basis from a right-handed **y-up** motion-capture frame into ENU:
#: ``v_enu = T_ENU_YUP @ v_yup``, i.e. ``(x_enu, y_enu, z_enu) = (x_m, -z_m, y_m)``.
#: This is a +90 deg rotation about x, the same conversion as the NatNet SDK's
#: ``ConvertRHSPosYupToZUp`` (OptiTrack Motive: right-handed, +y up, calibration square
#: short arm +x, long arm +z; so Motive +x becomes ENU x and the long arm points to -y).
#: The rigid body's own axes are taken to follow the same convention (x forward, y up,
#: z right: Motive aligns a new rigid body with the world axes), so the same change of
#: basis maps that body frame into FLU.
T_ENU_YUP: Mat3 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def yup_to_enu(v_yup: Vec3) -> Vec3:
    """Vector from a y-up mocap world (see :data:`T_ENU_YUP`) to world ENU."""
    v = np.asarray(v_yup, dtype=float)
    return np.array([v[0], -v[2], v[1]])


def enu_to_yup(v_enu: Vec3) -> Vec3:
    """Vector from world ENU to a y-up mocap world (inverse of :func:`yup_to_enu`)."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[0], v[2], -v[1]])


def R_enu_flu_from_R_yup_body(R_yup_body: Mat3) -> Mat3:
    """Attitude in the paper's frames from a y-up mocap attitude (body x fwd, y up, z right)."""
    return np.asarray(T_ENU_YUP @ np.asarray(R_yup_body, dtype=float) @ T_ENU_YUP.T, dtype=float)


def R_yup_body_from_R_enu_flu(R_enu_flu: Mat3) -> Mat3:
    """Inverse of :func:`R_enu_flu_from_R_yup_body`."""
    return np.asarray(T_ENU_YUP.T @ np.asarray(R_enu_flu, dtype=float) @ T_ENU_YUP, dtype=float)


def quat_enu_flu_from_quat_yup(q_yup_body: Quat) -> Quat:
    """Paper-frame quaternion (w, x, y, z) from a y-up mocap quaternion (w, x, y, z)."""
    return matrix_to_quat(R_enu_flu_from_R_yup_body(quat_to_matrix(q_yup_body)))


def quat_yup_from_quat_enu_flu(q_enu_flu: Quat) -> Quat:
    """Y-up mocap quaternion (w, x, y, z) from the paper-frame quaternion."""
    return matrix_to_quat(R_yup_body_from_R_enu_flu(quat_to_matrix(q_enu_flu)))


# --- a mocap system's frames -> the paper's frames -------------------------------------------


class MocapFrame(enum.StrEnum):
    """World and body frame a mocap system reports its poses in.

    ``enu``  ROS REP-103: world x east, y north, z up; body FLU. No conversion.
    ``ned``  world NED, body FRD (PX4 / aerospace convention).
    ``yup``  right-handed y-up (OptiTrack Motive's default, Vicon/Unity-style y-up
             exports): world (x, y up, z) with ``ENU = (x, -z, y)``, body x forward,
             y up, z right; see :data:`T_ENU_YUP` for the exact axes.
    """

    ENU = "enu"
    NED = "ned"
    YUP = "yup"


def _unit(q: Quat) -> Quat:
    w, x, y, z = (float(v) for v in q)
    k = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return np.array([k * w, k * x, k * y, k * z])


def mocap_pose_to_enu_flu(frame: MocapFrame, p_m: Vec3, q_m_wxyz: Quat) -> tuple[Vec3, Quat]:
    """Position (m) and attitude (w, x, y, z) in ``frame`` -> ``(p_enu_m, q_enu_flu)``.

    The quaternion is normalised; its sign is not significant.
    """
    if frame is MocapFrame.ENU:
        return np.asarray(p_m, dtype=float).copy(), _unit(q_m_wxyz)
    if frame is MocapFrame.NED:
        return ned_to_enu(p_m), quat_enu_flu_from_quat_ned_frd(q_m_wxyz)
    if frame is MocapFrame.YUP:
        return yup_to_enu(p_m), quat_enu_flu_from_quat_yup(q_m_wxyz)
    raise ValueError(f"unknown mocap frame {frame!r}")


def enu_flu_pose_to_mocap(frame: MocapFrame, p_enu_m: Vec3, q_enu_flu: Quat) -> tuple[Vec3, Quat]:
    """Inverse of :func:`mocap_pose_to_enu_flu` (the simulator's mocap publisher uses it)."""
    if frame is MocapFrame.ENU:
        return np.asarray(p_enu_m, dtype=float).copy(), _unit(q_enu_flu)
    if frame is MocapFrame.NED:
        return enu_to_ned(p_enu_m), quat_ned_frd_from_quat_enu_flu(q_enu_flu)
    if frame is MocapFrame.YUP:
        return enu_to_yup(p_enu_m), quat_yup_from_quat_enu_flu(q_enu_flu)
    raise ValueError(f"unknown mocap frame {frame!r}")
