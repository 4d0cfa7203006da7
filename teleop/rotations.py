"""Rotations as (w, x, y, z) quaternions and 3x3 matrices: the one copy of this maths that the
filters, the mapping, the devices and the calibration share."""

from __future__ import annotations

import math

import numpy as np


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product `a ⊗ b` of two (4,) wxyz quaternions (rotation b, then a)."""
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


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """The conjugate (the inverse, for a unit quaternion) of a (4,) wxyz quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """The unit quaternion of a rotation vector (axis times angle, rad)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, *(0.5 * rotvec)]) / math.sqrt(1.0 + 0.25 * angle**2)
    return np.array([math.cos(0.5 * angle), *(math.sin(0.5 * angle) / angle * rotvec)])


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """The rotation vector (rad) of a unit quaternion, taking the shorter way (angle <= pi)."""
    q = np.asarray(q, dtype=np.float64)
    if q[0] < 0:
        q = -q
    vector_norm = float(np.linalg.norm(q[1:]))
    if vector_norm < 1e-12:
        return 2.0 * q[1:]
    angle = 2.0 * math.atan2(vector_norm, q[0])
    return angle / vector_norm * q[1:]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """The (3, 3) rotation matrix of a wxyz quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """The unit wxyz quaternion (w >= 0) of a (3, 3) rotation matrix."""
    r = np.asarray(rotation, dtype=np.float64)
    trace = np.trace(r)
    # Divide by a component far from zero: w's while the trace is positive, else the largest
    # diagonal's axis.
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (degrees) of the rotation between two unit quaternions, sign-blind."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    relative = quat_multiply(quat_conjugate(a / np.linalg.norm(a)), b / np.linalg.norm(b))
    # atan2 of the relative rotation's sine and cosine parts, not acos of the dot product: the
    # arc cosine loses half the digits near 1, so equal rotations would come out ~1e-6 deg apart.
    return math.degrees(2.0 * math.atan2(float(np.linalg.norm(relative[1:])), abs(float(relative[0]))))
