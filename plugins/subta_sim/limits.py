"""Safety limits shared by the robot backends (numpy only; no simulator import).

Both ``pybullet`` and ``kinematic`` clamp each commanded end-effector target here, so the
limits hold the same way whichever backend runs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from subta.geometry import Pose, quat_angle_deg, quat_slerp, vnorm

__all__ = ["limit_ee_target", "finite", "solve"]


def finite(a: np.ndarray) -> bool:
    """``np.all(np.isfinite(a))`` for a small float vector, in plain floats."""
    return all(map(math.isfinite, a.tolist()))


# The gufunc behind np.linalg.solve, called directly: the same LAPACK solve (so the same
# result, bit for bit), without the wrapper's checks and error-state context, which cost
# twice the solve itself at the DLS IK's 6x6 size. Its matrices (J J^T + l^2 I) are never
# singular.
try:
    from numpy.linalg import _umath_linalg

    def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _umath_linalg.solve(a, b, signature="dd->d")
except ImportError:  # pragma: no cover - numpy moved it
    solve = np.linalg.solve


def limit_ee_target(pose: Pose, last_p: np.ndarray, last_q: np.ndarray, prm: Any, period: float,
                    counts: dict[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """The commanded EE target made safe: a non-finite position or quaternion keeps the last
    target (``invalid_target``), the position is clamped into the workspace box
    (``workspace``), and the move from the last target is limited to ``max_ee_speed_m_s`` and
    ``max_ee_angular_speed_deg_s`` over one control ``period`` (``ee_speed``,
    ``ee_angular_speed``). ``prm`` has those four fields; ``counts`` is incremented."""
    pos = np.asarray(pose.position, dtype=float)
    q = np.asarray(pose.quaternion, dtype=float)
    if pos.shape != (3,) or not finite(pos):
        counts["invalid_target"] += 1
        pos = last_p.copy()
    qn = vnorm(q) if q.shape == (4,) and finite(q) else 0.0
    if qn < 1e-9:
        counts["invalid_target"] += 1
        q = last_q.copy()
    else:
        q = q / qn
    # Workspace box.
    lo, hi = np.asarray(prm.workspace_min_m), np.asarray(prm.workspace_max_m)
    clamped = np.clip(pos, lo, hi)
    if clamped.tolist() != pos.tolist():
        counts["workspace"] += 1
    pos = clamped
    # Linear speed: the target moves at most v * period from the last commanded target.
    step = pos - last_p
    dmax = prm.max_ee_speed_m_s * period
    n = vnorm(step)
    if n > dmax:
        counts["ee_speed"] += 1
        pos = last_p + step * (dmax / n)
    # Angular speed.
    amax = prm.max_ee_angular_speed_deg_s * period
    ang = quat_angle_deg(last_q, q)
    if ang > amax:
        counts["ee_angular_speed"] += 1
        q = quat_slerp(last_q, q, amax / ang)
    return pos, q
