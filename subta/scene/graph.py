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
        corners = _UNIT_CORNERS * half
        self.corners_xy = (self.c + corners @ self.r.T)[:, :2]
        # The footprint's centre and a radius no corner is beyond (the box's half diagonal), in
        # plain floats: a cheap lower bound on the footprint separation (_separation_lower_bound).
        self.cx, self.cy = float(self.c[0]), float(self.c[1])
        self.radius_xy = math.sqrt(float(half @ half))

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


def _separation_lower_bound(a: BlockGeometry, b: BlockGeometry) -> float:
    """A lower bound on :func:`_footprint_separation` from the centres and radii alone.

    Along a unit horizontal axis k every corner of ``a`` projects within ``radius_xy`` of
    its centre's projection, so the separation along k is at least |d . k| - r_a - r_b
    (d the centres' offset); and of ``a``'s two orthonormal axes u, v one has
    |d . k| >= |d| / sqrt(2), since (d . u)^2 + (d . v)^2 = |d|^2. The 1e-7 m covers rounding
    (the bound only decides which pairs need the exact test, so ``h`` is unchanged)."""
    d = math.hypot(b.cx - a.cx, b.cy - a.cy)
    return d * _INV_SQRT2 - a.radius_xy - b.radius_xy - 1e-7


_INV_SQRT2 = 1.0 / math.sqrt(2.0)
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
    # The separation is symmetric (the same four values, maximised), so each pair's is computed once.
    seps: dict[tuple[int, int], float] = {}
    index = {name: i for i, name in enumerate(names)}

    def separation(a, b) -> float:
        i, j = index[a], index[b]
        key = (i, j) if i < j else (j, i)
        sep = seps.get(key)
        if sep is None:
            sep = seps[key] = _footprint_separation(geo[a], geo[b])
        return sep

    for a in names:
        for b in names:
            if a == b:
                continue
            ga, gb = geo[a], geo[b]
            # the cheap tests first: b resting at a's top, footprints that may overlap
            if (abs(gb.bottom - ga.top) <= params.contact_tol_m and _separation_lower_bound(ga, gb) < -1e-4
                    and separation(a, b) < -1e-4):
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
            if _separation_lower_bound(ga, gb) > params.neighbor_gap_m or separation(a, b) > params.neighbor_gap_m:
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
