"""Solve a goal's relations into block poses, and check them with ``h``.

The task frame: the table top is ``z = 0``; the anchor (first block) stands on the table
at the origin with yaw 0. Every other block is placed from the one relation it states.
Afterwards the goal graph is ``h`` of the solved poses, and every stated relation must
come back out of ``h`` unchanged; if it does not, the relations contradict each other.
"""

from __future__ import annotations

import math

import numpy as np

from subta.errors import Problem
from subta.geometry import Pose, quat_from_rpy, rotation_z
from subta.scene.graph import BlockGeometry, SceneGraphParams, scene_graph
from subta.tasks.schema import (
    FRONTS,
    NEIGHBOR_SIDES,
    ORIENTATIONS,
    PARENT_POSITIONS,
    Goal,
    GoalBlock,
)

__all__ = ["solve_goal", "orientation_rotation", "boxes_overlap_depth", "relation_problems"]

# Rotation taking the block frame to the canonical resting pose of each class.
_ORIENT = {
    "lie": np.eye(3),
    # x (length) up: rotate -90 degrees about y.
    "stand": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    # y (width) up: rotate +90 degrees about x.
    "side-lie": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
}


def orientation_rotation(orientation: str, yaw: float) -> np.ndarray:
    """Rotation of a block resting in ``orientation`` whose long horizontal axis has heading ``yaw``."""
    r = _ORIENT[orientation]
    # The long horizontal axis of a standing block is its y axis, which the canonical
    # rotation leaves along world y; turn it back onto world x so yaw means the same for all.
    if orientation == "stand":
        r = rotation_z(-math.pi / 2) @ r
    return rotation_z(yaw) @ r


def _half_height(orientation: str, size: np.ndarray) -> float:
    return {"stand": size[0], "side-lie": size[1], "lie": size[2]}[orientation] / 2


def boxes_overlap_depth(a: BlockGeometry, b: BlockGeometry) -> float:
    """Penetration depth of two oriented boxes (<= 0 when they do not interpenetrate)."""
    ha, hb = a.size / 2, b.size / 2
    axes = [a.r[:, i] for i in range(3)] + [b.r[:, i] for i in range(3)]
    axes += [np.cross(a.r[:, i], b.r[:, j]) for i in range(3) for j in range(3)]
    d = b.c - a.c
    depth = math.inf
    for ax in axes:
        n = np.linalg.norm(ax)
        if n < 1e-9:
            continue
        ax = ax / n
        ra = float(np.sum(ha * np.abs(a.r.T @ ax)))
        rb = float(np.sum(hb * np.abs(b.r.T @ ax)))
        depth = min(depth, ra + rb - abs(float(d @ ax)))
    return depth


def solve_goal(goal: Goal, size_m: tuple[float, float, float]) -> tuple[dict[str, Pose], list[Problem]]:
    """Anchor-relative poses of every block, and the problems found while placing them.

    Problems carry a ``field`` path (``goals.<i>.blocks.<j>...``) filled in by the caller.
    """
    size = np.asarray(size_m, dtype=float)
    poses: dict[str, Pose] = {}
    geo: dict[str, BlockGeometry] = {}
    yaw: dict[str, float] = {}
    problems: list[Problem] = []
    if not goal.blocks:
        return poses, [Problem("the goal has no blocks", field="blocks",
                               hint="list at least one block; the first one is the anchor")]
    anchor_rot = None
    for j, blk in enumerate(goal.blocks):
        where = f"blocks.{j}"
        if blk.id in poses:
            problems.append(Problem(f"block id '{blk.id}' is used twice", field=f"{where}.id"))
            continue
        refs = blk.parents + ([blk.beside] if blk.beside else [])
        missing = [r for r in refs if r not in poses]
        if missing:
            known = ", ".join(poses) or "none yet"
            problems.append(Problem(
                f"block '{blk.id}' refers to '{missing[0]}', which is not defined before it",
                field=f"{where}.{'rests_on' if missing[0] in blk.parents else 'beside'}",
                hint=f"blocks defined so far: {known}; list blocks in build order"))
            continue
        if j == 0 and (refs or blk.pose):
            problems.append(Problem("the first block is the anchor: it stands on the table with no "
                                    "'rests_on', 'beside' or 'pose'", field=where))
            continue
        if blk.pose is not None:
            assert anchor_rot is not None
            anchor = poses[goal.blocks[0].id]
            rpy = [math.radians(a) for a in blk.pose.rpy_deg]
            local = Pose(tuple(blk.pose.xyz_m), tuple(quat_from_rpy(*rpy)))  # type: ignore[arg-type]
            pose = anchor.compose(local)
            rot = pose.rotation
            yaw_b = math.atan2(rot[1, 0], rot[0, 0])
        else:
            assert blk.orientation is not None
            hh = _half_height(blk.orientation, size)
            if not refs:  # on the table
                yaw_b = 0.0
                rot = orientation_rotation(blk.orientation, yaw_b)
                centre = np.array([0.0, 0.0, hh])
                if j > 0:
                    problems.append(Problem(
                        f"block '{blk.id}' has no relation to the blocks before it",
                        field=where, hint="give 'rests_on', 'beside' or 'pose' (only the first block is free)"))
                    continue
            else:
                ref = blk.parents[0] if blk.parents else blk.beside
                assert ref is not None
                gr = geo[ref]
                turn = 0.0 if (blk.front or "parallel") == "parallel" else math.pi / 2
                yaw_b = yaw[ref] + turn
                rot = orientation_rotation(blk.orientation, yaw_b)
                probe = BlockGeometry(Pose.from_matrix(rot, np.zeros(3)), size_m)
                # left/right/offset along the reference's long axis, pointed as h reads it
                # (subta.scene.graph.pointed_axis: a box's own axis sign is arbitrary)
                gu, gv = gr.pu, gr.pv
                ext_child = probe.extent_along(gu)
                ext_ref = gr.extent_along(gu)
                if blk.parents:
                    parents = [geo[p] for p in blk.parents]
                    base = np.mean([p.c for p in parents], axis=0)
                    top = max(p.top for p in parents)
                    shift = 0.0
                    if len(parents) == 1:
                        at = blk.at if isinstance(blk.at, str) else (blk.at[0] if blk.at else "center")
                        if at != "center":
                            flush = abs(ext_ref - ext_child) / 2
                            mag = blk.offset_m if blk.offset_m is not None else flush
                            shift = -abs(mag) if at == "left" else abs(mag)
                    elif blk.offset_m is not None:
                        shift = blk.offset_m
                    centre = base + shift * gu + blk.lateral_m * gv
                    centre[2] = top + hh
                else:
                    sign = 1.0 if blk.side == "right" else -1.0
                    dist = (ext_ref + ext_child) / 2 + blk.gap_m
                    if blk.offset_m is not None:
                        dist = abs(blk.offset_m)
                    centre = gr.c + sign * dist * gu + blk.lateral_m * gv
                    centre[2] = gr.bottom + hh
            pose = Pose.from_matrix(rot, centre)
        if j == 0:
            anchor_rot = pose.rotation
        poses[blk.id] = pose
        geo[blk.id] = BlockGeometry(pose, size_m)
        yaw[blk.id] = yaw_b
    # Two blocks in one place.
    names = list(geo)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            depth = boxes_overlap_depth(geo[a], geo[b])
            if depth > 0.002:
                jb = next(k for k, blk in enumerate(goal.blocks) if blk.id == b)
                problems.append(Problem(
                    f"blocks '{a}' and '{b}' would occupy the same space ({depth * 1000:.0f} mm overlap)",
                    field=f"blocks.{jb}", hint="change its relation, 'gap_m', 'offset_m' or 'lateral_m'"))
    return poses, problems


def relation_problems(goal: Goal, poses: dict[str, Pose], size_m: tuple[float, float, float],
                      params: SceneGraphParams | None = None) -> list[Problem]:
    """Stated relations that ``h`` does not reproduce from the solved poses."""
    params = params or SceneGraphParams(table_z_m=0.0)
    g = scene_graph(poses, size_m, params)
    problems = []
    for j, blk in enumerate(goal.blocks):
        if blk.id not in poses or blk.pose is not None:
            continue
        for field_name, want in _stated(blk, g):
            problems.append(Problem(want, field=f"blocks.{j}.{field_name}"))
    return problems


def _stated(blk: GoalBlock, g) -> list[tuple[str, str]]:
    out = []
    assert blk.orientation is not None
    ori = ORIENTATIONS.index(blk.orientation) + 1
    if g.nodes[blk.id]["orientation"] != ori:
        out.append(("orientation", f"'{blk.id}' does not come out as {blk.orientation}"))
    ats = blk.at if isinstance(blk.at, list) else ([blk.at] * len(blk.parents) if blk.at else [])
    if ats and len(ats) != len(blk.parents):
        out.append(("at", f"'at' lists {len(ats)} positions for {len(blk.parents)} parents"))
        ats = []
    for k, parent in enumerate(blk.parents):
        e = g.get_edge_data(parent, blk.id)
        if e is None or e["kind"] != "parent":
            out.append(("rests_on", f"'{blk.id}' does not rest on '{parent}' once placed "
                              "(check the parents' heights and footprints)"))
            continue
        attr = e["attr"]
        if k == 0 and blk.front and attr[1] != FRONTS.index(blk.front) + 1:
            out.append(("front", f"'{blk.id}' is not {blk.front} to '{parent}'"))
        if ats and attr[2] != PARENT_POSITIONS.index(ats[k]) + 1:
            got = PARENT_POSITIONS[attr[2] - 1]
            out.append(("at", f"'{blk.id}' comes out at '{got}' of '{parent}', not '{ats[k]}'"))
        if not ats and len(blk.parents) == 1 and attr[2] != 1:
            out.append(("at", f"'{blk.id}' is not centred on '{parent}'"))
    if blk.beside:
        e = g.get_edge_data(blk.beside, blk.id)
        if e is None or e["kind"] != "neighbor":
            out.append(("beside", f"'{blk.id}' is not a neighbour of '{blk.beside}' once placed "
                                  "(too far apart, at another height, or resting on it)"))
        else:
            attr = e["attr"]
            if blk.front and attr[1] != FRONTS.index(blk.front) + 1:
                out.append(("front", f"'{blk.id}' is not {blk.front} to '{blk.beside}'"))
            if blk.side and attr[3] != NEIGHBOR_SIDES.index(blk.side) + 1:
                out.append(("side", f"'{blk.id}' does not come out on the {blk.side} of '{blk.beside}'"))
    return out
