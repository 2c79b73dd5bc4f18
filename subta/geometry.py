"""Rigid-body helpers shared by every part of SUBTA.

Conventions, stated once and kept everywhere:

* World frame: z up, metres. The operator stands at -y looking toward +y.
* Quaternions are ``(x, y, z, w)``, the order pybullet uses.
* A pose is ``(position_m, quaternion_xyzw)``, a block's pose is its centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Pose",
    "quat_from_matrix",
    "quat_from_rpy",
    "quat_multiply",
    "quat_conjugate",
    "quat_to_matrix",
    "quat_angle_deg",
    "quat_slerp",
    "rotation_z",
    "yaw_of",
    "vnorm",
]


def vnorm(x) -> float:
    """``np.linalg.norm`` of a vector, bit for bit (for float64 it is ``sqrt(x . x)``), at a
    fraction of its cost: the session loop takes some 20 norms of 3- and 4-vectors a tick."""
    a = np.asarray(x)
    if a.dtype != np.float64 or a.ndim != 1:
        return float(np.linalg.norm(a))
    a = a.ravel(order="K")  # as norm does: a strided view is copied first (dot's summation may differ on it)
    return math.sqrt(a.dot(a))


def quat_to_matrix(q: np.ndarray | tuple[float, ...]) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0.0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= vnorm(q)
    return q if q[3] >= 0 else -q


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion of the fixed-axis rotation roll about x, then pitch about y, then yaw about z."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # in Python floats (the same IEEE arithmetic as numpy's scalars, at a fraction of the cost)
    ax, ay, az, aw = a.tolist() if isinstance(a, np.ndarray) else a
    bx, by, bz, bw = b.tolist() if isinstance(b, np.ndarray) else b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation that takes orientation ``a`` to ``b``."""
    d = abs(float(np.dot(np.asarray(a) / vnorm(a), np.asarray(b) / vnorm(b))))
    return math.degrees(2 * math.acos(min(1.0, d)))


def quat_slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation from orientation ``a`` (t = 0) to ``b`` (t = 1), shortest way."""
    a = np.asarray(a, dtype=float) / vnorm(a)
    b = np.asarray(b, dtype=float) / vnorm(b)
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:  # nearly equal: linear interpolation is exact enough and stable
        q = a + t * (b - a)
        return q / vnorm(q)
    th = math.acos(min(1.0, d))
    q = (math.sin((1 - t) * th) * a + math.sin(t * th) * b) / math.sin(th)
    return q / vnorm(q)


def rotation_z(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(q: np.ndarray) -> float:
    m = quat_to_matrix(q)
    return math.atan2(m[1, 0], m[0, 0])


@dataclass(frozen=True)
class Pose:
    """An SE(3) pose: position in metres and an (x, y, z, w) quaternion."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @property
    def p(self) -> np.ndarray:
        return np.asarray(self.position, dtype=float)

    @property
    def q(self) -> np.ndarray:
        return np.asarray(self.quaternion, dtype=float)

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.quaternion)

    @classmethod
    def from_matrix(cls, rotation: np.ndarray, position: np.ndarray) -> Pose:
        q = quat_from_matrix(rotation)
        return cls(tuple(float(v) for v in position), tuple(float(v) for v in q))  # type: ignore[arg-type]

    def matrix(self) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = self.rotation
        t[:3, 3] = self.p
        return t

    def compose(self, other: Pose) -> Pose:
        """``self * other``: ``other`` expressed in this pose's frame, taken to the world."""
        r = self.rotation @ other.rotation
        return Pose.from_matrix(r, self.p + self.rotation @ other.p)

    def inverse(self) -> Pose:
        r = self.rotation.T
        return Pose.from_matrix(r, -r @ self.p)

    def as_list(self) -> list[float]:
        return [*self.position, *self.quaternion]
