"""A picture of a task's goal assembly (``subta tasks render``). Needs matplotlib."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from subta.errors import UserError
from subta.tasks.library import Task

_FACES = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]

__all__ = ["render_task", "draw_box"]


def draw_box(ax, pose, size, color, alpha: float = 0.95, edge: str = "k") -> np.ndarray:
    """Draw one block (an oriented box of ``size``) on a matplotlib 3-D axis; returns its corners."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.asarray(size) / 2
    world = pose.p + corners @ pose.rotation.T
    ax.add_collection3d(Poly3DCollection([[world[j] for j in f] for f in _FACES], facecolor=color, edgecolor=edge,
                                         linewidth=0.6, alpha=alpha))
    return world


def render_task(task: Task, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UserError("rendering needs matplotlib", hint="pip install 'subta[visualization]'") from None
    n = len(task.goals)
    fig = plt.figure(figsize=(5 * n, 4.6))
    for k, goal in enumerate(task.goals):
        ax = fig.add_subplot(1, n, k + 1, projection="3d")
        pts = []
        for i, (name, pose) in enumerate(goal.poses.items()):
            shade = 0.55 + 0.45 * (i % 2)
            color = tuple(np.array(task.spec.block.color_rgba[:3]) * shade)
            pts.append(draw_box(ax, pose, task.size_m, color))
            ax.text(*pose.p, name, fontsize=7, zorder=10)
        allp = np.vstack(pts)
        lo, hi = allp.min(0), allp.max(0)
        c, r = (lo + hi) / 2, (hi - lo).max() / 2 + 0.02
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(0, 2 * r)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.view_init(elev=28, azim=-60)
        ax.set_title(f"{task.name} / {goal.name}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
