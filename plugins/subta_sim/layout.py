"""Random, non-overlapping start poses for the blocks (numpy only)."""

from __future__ import annotations

import math

import numpy as np

from subta.errors import UserError
from subta.geometry import Pose, quat_from_rpy

__all__ = ["place_blocks", "footprints_overlap"]


def _corners(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    ax = np.array([c, s]) * length / 2
    ay = np.array([-s, c]) * width / 2
    ctr = np.array([x, y])
    return np.array([ctr + ax + ay, ctr - ax + ay, ctr - ax - ay, ctr + ax - ay])


def _rect_point_distance(x: float, y: float, yaw: float, length: float, width: float, pt: np.ndarray) -> float:
    """Distance from ``pt`` to the rectangle (0 inside)."""
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = float(pt[0]) - x, float(pt[1]) - y
    u, v = c * dx + s * dy, -s * dx + c * dy
    return math.hypot(max(abs(u) - length / 2, 0.0), max(abs(v) - width / 2, 0.0))


def footprints_overlap(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """Separating-axis test of two convex polygons (corners in order), grown by ``gap``/2 each."""
    for poly in (a, b):
        for i in range(len(poly)):
            edge = poly[(i + 1) % len(poly)] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            n = np.linalg.norm(axis)
            if n == 0:
                continue
            axis /= n
            pa, pb = a @ axis, b @ axis
            if pa.max() + gap <= pb.min() or pb.max() + gap <= pa.min():
                return False
    return True


def place_blocks(n: int, size_m: tuple[float, float, float], seed: int, *, x_range: tuple[float, float],
                 y_range: tuple[float, float], clearance: float, min_center_distance: float,
                 keep_free_center: tuple[float, float], keep_free_radius: float,
                 attempts: int = 2000, restarts: int = 50) -> dict[str, Pose]:
    """``n`` flat blocks ``b0..b{n-1}`` with random yaw in the band, seeded by ``seed``."""
    length, width, height = size_m
    rng = np.random.default_rng(seed)
    free = np.asarray(keep_free_center, dtype=float)
    for _ in range(restarts):
        placed: list[tuple[float, float, float, np.ndarray]] = []
        for _i in range(n):
            for _a in range(attempts):
                x = float(rng.uniform(*x_range))
                y = float(rng.uniform(*y_range))
                yaw = float(rng.uniform(-math.pi / 2, math.pi / 2))
                corners = _corners(x, y, yaw, length, width)
                if keep_free_radius > 0 and _rect_point_distance(x, y, yaw, length, width, free) < keep_free_radius:
                    continue
                ok = True
                for px, py, _pyaw, pc in placed:
                    if math.hypot(x - px, y - py) < min_center_distance or footprints_overlap(corners, pc, clearance):
                        ok = False
                        break
                if ok:
                    placed.append((x, y, yaw, corners))
                    break
            else:
                break
        if len(placed) == n:
            return {
                f"b{i}": Pose((x, y, height / 2), tuple(float(v) for v in quat_from_rpy(0.0, 0.0, yaw)))  # type: ignore[arg-type]
                for i, (x, y, yaw, _c) in enumerate(placed)
            }
    raise UserError(
        f"could not place {n} blocks of size {size_m} in the pick-up band x {tuple(x_range)}, y {tuple(y_range)} "
        f"with {clearance} m clearance and {min_center_distance} m between centres (seed {seed})",
        field="robot.block_x_range_m, robot.block_y_range_m",
        hint="widen the band or lower robot.block_clearance_m / robot.block_min_center_distance_m; for example "
             "12 blocks of 15 cm fit --set 'robot.block_x_range_m=[-0.5,0.5]' --set 'robot.block_y_range_m=[0.22,0.62]' "
             "and 20 fit x [-0.55, 0.55], y [0.2, 0.7] (docs/robot.md)")
