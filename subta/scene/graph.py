"""The rule-based scene-graph heuristic ``h`` (paper, Task Planning and Table I).

``h`` turns a set of block poses into a directed scene graph:

* one node per block, carrying its SE(3) pose, its orientation class (stand / lie /
  side-lie, from which block axis is closest to vertical) and its support
  (``table``, ``block`` or ``air``);
* an edge ``a -> b`` only where ``b`` rests on ``a`` (a *parent* edge) or where the two
  stand on the same height close to each other (a *neighbour* edge, both directions);
* edge attribute ``attr = (ori, front, pos_parent, pos_neighbor)`` with Table I labels
  (0 = not applicable):
  ``ori`` 1 stand, 2 lie, 3 side-lie (of ``b``); ``front`` 1 parallel, 2 perpendicular
  (``b``'s long horizontal axis against ``a``'s); ``pos_parent`` 1 center, 2 left,
  3 right; ``pos_neighbor`` 1 left, 2 right.

Left and right are measured along ``a``'s long horizontal axis (left is its negative
side), with that axis pointed into a fixed half-turn of the table's frame (heading in
[-45, 135) degrees). A box looks the same turned by 180 degrees, so the sign of its own
axis is arbitrary (it depends on how the block was grasped, or on what the tracker
reports); read along the pointed axis, ``h`` does not change when a block is replaced by a
symmetric copy of itself, nor when the scene is translated or turned about the vertical
by less than 45 degrees. The same function runs on goal poses and on tracked poses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import networkx as nx
import numpy as np

from subta.geometry import Pose

__all__ = ["SceneGraphParams", "BlockGeometry", "scene_graph", "orientation_class", "EDGE_ATTR_NAMES"]

EDGE_ATTR_NAMES = ("ori_parent", "ori_front", "pos_parent", "pos_neighbor")
_COS45 = math.cos(math.radians(45))


@dataclass(frozen=True)
class SceneGraphParams:
    """Tolerances of ``h``. Units in the names; all documented in docs/tasks.md."""

    contact_tol_m: float = 0.012  # vertical slack for "resting on" (tracker noise, block tilt)
    same_height_tol_m: float = 0.012  # bottom faces this close count as the same height
    neighbor_gap_m: float = 0.085  # neighbours: footprints at most this far apart (off the 5 cm grid on purpose)
    center_tol_m: float = 0.015  # |offset| along the long axis below this is "center"
    table_z_m: float | None = None  # table top; None: anything not on a block is on the table


class BlockGeometry:
    """Derived geometry of one block pose: axes, extents, footprint."""

    def __init__(self, pose: Pose, size_m: tuple[float, float, float]):
        self.pose = pose
        self.size = np.asarray(size_m, dtype=float)
        self.r = pose.rotation
        self.c = pose.p
        # |R| @ half-size: half-extent of the oriented box along each world axis.
        half = 0.5 * self.size
        self.half_world = np.abs(self.r) @ half
        self.bottom = self.c[2] - self.half_world[2]
        self.top = self.c[2] + self.half_world[2]
        vertical = int(np.argmax(np.abs(self.r[2, :])))
        self.vertical_axis = vertical
        # Long horizontal axis: the longest block axis that is not the vertical one.
        horiz = [k for k in range(3) if k != vertical]
        self.u_axis = horiz[0]
        self.v_axis = horiz[1]
        u = self.r[:, self.u_axis].copy()
        u[2] = 0.0
        n = np.linalg.norm(u)
        self.u = u / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
        self.v = np.array([-self.u[1], self.u[0], 0.0])
        self._half = half
        # Plain floats for _separation_estimate: the centre, the two horizontal axes and the
        # box's three half-axes (columns of R scaled by the half sizes), each in x and y.
        self.cx, self.cy = float(self.c[0]), float(self.c[1])
        self.ux, self.uy = float(self.u[0]), float(self.u[1])
        r, h = self.r.tolist(), half.tolist()
        self.half_axes_xy = tuple((r[0][i] * h[i], r[1][i] * h[i]) for i in range(3))

    @cached_property
    def corners_xy(self) -> np.ndarray:
        """The box's eight corners in x and y (its footprint's hull is theirs)."""
        return (self.c + (_UNIT_CORNERS * self._half) @ self.r.T)[:, :2]

    @cached_property
    def pu(self) -> np.ndarray:
        """``u`` pointed as ``h`` reads left and right (see the module doc, ``pointed_axis``)."""
        return pointed_axis(self.u)

    @cached_property
    def pv(self) -> np.ndarray:
        """``pu`` turned by +90 degrees about the vertical."""
        return np.array([-self.pu[1], self.pu[0], 0.0])

    @property
    def orientation(self) -> int:
        # Table I: 1 stand (x vertical), 2 lie (z vertical), 3 side-lie (y vertical).
        return {0: 1, 2: 2, 1: 3}[self.vertical_axis]

    def extent_along(self, direction: np.ndarray) -> float:
        """Full length of the block's footprint projected on a horizontal direction."""
        proj = self.corners_xy @ direction[:2]
        return float(proj.max() - proj.min())


_UNIT_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def orientation_class(pose: Pose, size_m: tuple[float, float, float]) -> int:
    return BlockGeometry(pose, size_m).orientation


def _footprint_separation(a: BlockGeometry, b: BlockGeometry) -> float:
    """Largest separation of the two footprints over the boxes' own axes (<0: overlap depth)."""
    best = -math.inf
    for axis in (a.u, a.v, b.u, b.v):
        pa = a.corners_xy @ axis[:2]
        pb = b.corners_xy @ axis[:2]
        sep = max(pb.min() - pa.max(), pa.min() - pb.max())
        best = max(best, sep)
    return best


def _separation_estimate(a: BlockGeometry, b: BlockGeometry) -> float:
    """:func:`_footprint_separation` from the boxes' centres and half-axes, in plain floats.

    A box projects on a horizontal unit axis k onto the interval centred at its centre's
    projection with half-width sum_i |k . r_i| h_i (r_i its axes, h_i its half sizes): that is
    the projection of its eight corners, so along k the footprints are |d . k| - w_a - w_b
    apart (d the centres' offset). It equals the corner-by-corner figure up to rounding (some
    1e-16 m; :data:`_SEP_TOL` leaves a wide margin), at a fraction of the cost, so ``h`` only
    tests corners where a pair is within that margin of a threshold."""
    dx, dy = b.cx - a.cx, b.cy - a.cy
    best = -math.inf
    for kx, ky in ((a.ux, a.uy), (-a.uy, a.ux), (b.ux, b.uy), (-b.uy, b.ux)):
        w = 0.0
        for ex, ey in a.half_axes_xy:
            w += abs(kx * ex + ky * ey)
        for ex, ey in b.half_axes_xy:
            w += abs(kx * ex + ky * ey)
        sep = abs(dx * kx + dy * ky) - w
        if sep > best:
            best = sep
    return best


_SEP_TOL = 1e-9  # m: an estimate this close to a threshold is decided by the exact corner test
_CUT = math.radians(-45.0)


def pointed_axis(u: np.ndarray) -> np.ndarray:
    """``u`` or ``-u``, whichever heads into [-45, 135) degrees (see the module doc)."""
    a = math.atan2(float(u[1]), float(u[0]))
    return u if _CUT - 1e-9 <= a < math.pi + _CUT - 1e-9 else -u


def _front(a: BlockGeometry, b: BlockGeometry) -> int:
    return 1 if abs(float(a.u @ b.u)) >= _COS45 else 2


def scene_graph(
    poses: Mapping[str, Pose],
    size_m: tuple[float, float, float],
    params: SceneGraphParams | None = None,
) -> nx.DiGraph:
    """The heuristic ``h``: block poses -> directed scene graph with Table I edge attributes."""
    params = params or SceneGraphParams()
    geo = {k: BlockGeometry(p, size_m) for k, p in poses.items()}
    g = nx.DiGraph()
    names = list(geo)
    for name in names:
        g.add_node(name, pose=poses[name], orientation=geo[name].orientation, support="table")
    # Both separation figures are symmetric in the pair (the same four values, maximised), so
    # each pair's are computed once.
    est: dict[tuple[int, int], float] = {}
    exact: dict[tuple[int, int], float] = {}
    index = {name: i for i, name in enumerate(names)}

    def versus(a, b, limit: float) -> int:
        """The sign of (footprint separation - ``limit``): the exact corner test's, which runs
        only where the estimate is within _SEP_TOL of the limit."""
        i, j = index[a], index[b]
        key = (i, j) if i < j else (j, i)
        e = est.get(key)
        if e is None:
            e = est[key] = _separation_estimate(geo[a], geo[b])
        if e < limit - _SEP_TOL:
            return -1
        if e > limit + _SEP_TOL:
            return 1
        x = exact.get(key)
        if x is None:
            x = exact[key] = _footprint_separation(geo[a], geo[b])
        return 1 if x > limit else (-1 if x < limit else 0)

    for a in names:
        for b in names:
            if a == b:
                continue
            ga, gb = geo[a], geo[b]
            # the cheap test first: b resting at a's top; then footprints overlapping
            if abs(gb.bottom - ga.top) <= params.contact_tol_m and versus(a, b, -1e-4) < 0:
                offset = float((gb.c - ga.c) @ ga.pu)
                if abs(offset) < params.center_tol_m:
                    pos = 1
                else:
                    pos = 3 if offset > 0 else 2
                g.add_edge(a, b, attr=(gb.orientation, _front(ga, gb), pos, 0), kind="parent")
                g.nodes[b]["support"] = "block"
    parent_pairs = {frozenset(e) for e in g.edges}
    for a in names:
        for b in names:
            if a == b or frozenset((a, b)) in parent_pairs:
                continue
            ga, gb = geo[a], geo[b]
            if abs(ga.bottom - gb.bottom) > params.same_height_tol_m:
                continue
            if versus(a, b, params.neighbor_gap_m) > 0:
                continue
            d = gb.c - ga.c
            along = float(d @ ga.pu)
            if abs(along) < params.center_tol_m:
                along = float(d @ ga.pv)
            side = 2 if along > 0 else 1
            g.add_edge(a, b, attr=(gb.orientation, _front(ga, gb), 0, side), kind="neighbor")
    if params.table_z_m is not None:
        for name in names:
            if g.nodes[name]["support"] == "table" and abs(geo[name].bottom - params.table_z_m) > params.contact_tol_m:
                g.nodes[name]["support"] = "air"
    return g
