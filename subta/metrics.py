"""Session metrics as the paper defines them (Quantitative Analysis, Table III).

The first placed block (the anchor) defines the reference frame of the trial; every
other target pose is the goal graph's relative transform applied to that anchor.
Placed blocks are matched to goal nodes: in each goal variant, the assignment with the
least total position error over every goal node the anchor could be and the box's
symmetries; across variants, the one with the most correctly placed blocks, then the least
position error. Errors are means over the placed blocks other than the anchor, whose error
is zero by construction.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from subta.geometry import Pose, quat_angle_deg, quat_from_matrix
from subta.scene.graph import orientation_class

__all__ = ["BOX_SYMMETRIES", "box_angle_deg", "PlacementMetrics", "placement_metrics"]

# The four proper rotations that map a box with three distinct sides onto itself.
BOX_SYMMETRIES = [np.diag(d) for d in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))]


def box_angle_deg(a: Pose, b: Pose) -> float:
    """Orientation error between two poses of the same box, ignoring its symmetries."""
    best = math.inf
    for s in BOX_SYMMETRIES:
        qb = quat_from_matrix(b.rotation @ s)
        best = min(best, quat_angle_deg(a.q, qb))
    return best


@dataclass
class PlacementMetrics:
    success: bool
    progress: float
    pos_err_m: float | None
    ori_err_deg: float | None
    n_placed: int
    n_correct: int
    n_goal: int
    goal: str | None = None
    per_block: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "success": self.success,
            "progress": self.progress,
            "pos_err_m": self.pos_err_m,
            "ori_err_deg": self.ori_err_deg,
            "n_placed": self.n_placed,
            "n_correct": self.n_correct,
            "n_goal": self.n_goal,
            "goal": self.goal,
            "per_block": self.per_block,
        }


def _assign(cost: np.ndarray) -> list[tuple[int, int]]:
    """Min-cost assignment of rows (placed) to columns (goal). Exact up to 7, greedy beyond."""
    n_r, n_c = cost.shape
    if n_r == 0 or n_c == 0:
        return []
    if min(n_r, n_c) <= 7 and max(n_r, n_c) <= 8:
        best, best_pairs = math.inf, []
        if n_r <= n_c:
            for cols in itertools.permutations(range(n_c), n_r):
                c = sum(cost[i, j] for i, j in enumerate(cols))
                if c < best:
                    best, best_pairs = c, list(enumerate(cols))
        else:
            for rows in itertools.permutations(range(n_r), n_c):
                c = sum(cost[i, j] for j, i in enumerate(rows))
                if c < best:
                    best, best_pairs = c, [(i, j) for j, i in enumerate(rows)]
        return best_pairs
    pairs, used_r, used_c = [], set(), set()
    for flat in np.argsort(cost, axis=None):
        i, j = divmod(int(flat), n_c)
        if i not in used_r and j not in used_c:
            pairs.append((i, j))
            used_r.add(i)
            used_c.add(j)
    return pairs


def placement_metrics(
    placed: list[tuple[str, Pose]],
    goals: list[tuple[str, dict[str, Pose]]],
    pos_tol_m: float,
    ori_tol_deg: float,
    size_m: tuple[float, float, float] | None = None,
) -> PlacementMetrics:
    """Metrics for blocks placed in order (``placed[0]`` is the anchor) against goal variants.

    ``goals`` holds ``(variant name, {node: pose in the task frame})``. With ``size_m``
    the anchor may only stand for goal nodes of its own orientation class (stand / lie /
    side-lie); without it any node will do.
    """
    n_goal = max((len(g) for _, g in goals), default=0)
    if not placed:
        return PlacementMetrics(False, 0.0, None, None, 0, 0, n_goal)
    anchor_name, anchor_pose = placed[0]
    anchor_class = orientation_class(anchor_pose, size_m) if size_m else None
    rest = placed[1:]
    chosen = None
    for gname, gposes in goals:
        best: tuple | None = None  # this variant's frame and matching with the least position error
        nodes = list(gposes)
        same = [n for n in nodes if size_m is None or orientation_class(gposes[n], size_m) == anchor_class]
        for anchor_node in same or nodes:
            anchor_ok = bool(same)
            for s in BOX_SYMMETRIES:
                # World <- task frame, given that the anchor block sits where goal node `anchor_node` is.
                sym = Pose.from_matrix(s, np.zeros(3))
                t_world_task = anchor_pose.compose(sym).compose(gposes[anchor_node].inverse())
                targets = {n: t_world_task.compose(gposes[n]) for n in nodes}
                others = [n for n in nodes if n != anchor_node]
                cost = np.array([[float(np.linalg.norm(p.p - targets[n].p)) for n in others] for _, p in rest])
                pairs = _assign(cost.reshape(len(rest), len(others)))
                total = sum(cost[i, j] for i, j in pairs) + 1.0 * (len(rest) - len(pairs))
                total += 0.0 if anchor_ok else 10.0
                if best is None or total < best[0] - 1e-12:
                    best = (total, gname, nodes, anchor_node, targets, others, pairs, anchor_ok)
        if best is None:
            continue
        # The anchor defines the frame, so its own error is zero; it is correct if its
        # orientation class is that of the goal node it stands for.
        total, gname, nodes, anchor_node, targets, others, pairs, anchor_ok = best
        per_block = [{"block": anchor_name, "goal_node": anchor_node, "pos_err_m": 0.0, "ori_err_deg": 0.0,
                      "anchor": True, "correct": anchor_ok}]
        pos, ori, correct = [], [], int(anchor_ok)
        for i, j in pairs:
            name, pose = rest[i]
            target = targets[others[j]]
            pe = float(np.linalg.norm(pose.p - target.p))
            oe = box_angle_deg(pose, target)
            ok = pe <= pos_tol_m and oe <= ori_tol_deg
            correct += int(ok)
            pos.append(pe)
            ori.append(oe)
            per_block.append({"block": name, "goal_node": others[j], "pos_err_m": pe, "ori_err_deg": oe,
                              "anchor": False, "correct": ok})
        # Across goal variants (a tail lying or on its side), the one the build matches in more
        # correctly placed blocks, then the least position error: a lying tail 1 cm from the
        # side-lying tail's spot is the lying variant's tail, not a side-lying tail turned 90 deg.
        if chosen is None or correct > chosen[0] or (correct == chosen[0] and total < chosen[1] - 1e-12):
            chosen = (correct, total, gname, nodes, per_block, pos, ori)
    assert chosen is not None
    correct, _total, gname, nodes, per_block, pos, ori = chosen
    n_goal = len(nodes)
    n_correct = min(correct, n_goal)
    return PlacementMetrics(
        success=n_correct == n_goal,
        progress=n_correct / n_goal,
        pos_err_m=float(np.mean(pos)) if pos else None,
        ori_err_deg=float(np.mean(ori)) if ori else None,
        n_placed=len(placed),
        n_correct=n_correct,
        n_goal=n_goal,
        goal=gname,
        per_block=per_block,
    )
