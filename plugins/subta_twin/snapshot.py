"""A still picture of the digital twin at one tick of a recorded session (matplotlib).

The rerun recording is the interactive twin; this draws the same content (tracked
blocks, end effectors, the planner's target ghost, behavior states) into a PNG, for
documents and for machines without a viewer.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from subta.contracts import HANDS
from subta.errors import UserError
from subta.geometry import Pose
from subta.session.recorder import pose_columns, read_log
from subta.tasks.render import draw_box


def snapshot(session_dir: Path, out: Path, tick: int | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = read_log(session_dir).to_pandas()
    cfg = json.loads((session_dir / "config.json").read_text())
    if tick is None:
        tick = int(table["tick"].iloc[-1])
    rows = table[table["tick"] == tick]
    if rows.empty:
        raise UserError(f"tick {tick} is not in the log (ticks {table['tick'].min()}..{table['tick'].max()})",
                        file=str(session_dir), field="--tick")
    r = rows.iloc[0]
    from subta.tasks.library import TaskLibrary

    size = np.asarray(TaskLibrary().get(cfg["task"]).size_m)
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(111, projection="3d")
    names = sorted({c.split(".")[1] for c in table.columns if c.startswith("tracked.") and c.endswith(".x")})
    for n in names:
        v = [r[c] for c in pose_columns(f"tracked.{n}")]
        if np.any(np.isnan(v)):
            continue
        draw_box(ax, Pose(tuple(v[:3]), tuple(v[3:])), size, (0.80, 0.62, 0.40), 0.95)
        ax.text(v[0], v[1], v[2] + 0.03, n, fontsize=7)
    plan = json.loads(r["plan"]) if r.get("plan") else {}
    if plan.get("next_target_pose"):
        t = plan["next_target_pose"]
        draw_box(ax, Pose(tuple(t[:3]), tuple(t[3:])), size, (0.9, 0.1, 0.1), 0.35, edge="r")
    states = []
    for h, col in zip(HANDS, ("tab:blue", "tab:green"), strict=True):
        v = [r[c] for c in pose_columns(f"{h}.ee")]
        ee = Pose(tuple(v[:3]), tuple(v[3:]))
        w = float(r[f"{h}.gripper_width_m"])
        fingers = np.array([ee.p + ee.rotation[:, 1] * s * w / 2 for s in (-1, 1)])
        ax.plot(*fingers.T, color=col, lw=3)
        ax.plot(*np.array([ee.p, ee.p - ee.rotation[:, 2] * 0.08]).T, color=col, lw=1.5)
        states.append(f"{h}: {r.get(f'{h}.behavior') or 'M1 (no behaviors)'} / label {r[f'{h}.label']}")
    ax.set_xlim(-0.45, 0.45)
    ax.set_ylim(0.2, 0.8)
    ax.set_zlim(0, 0.4)
    ax.set_box_aspect((0.9, 0.6, 0.4))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.view_init(elev=32, azim=-70)
    title = f"{cfg['task']} {cfg['mode'].upper()} seed {cfg['seed']}, t = {r['t_s']:.1f} s"
    if plan:
        title += f"; GED {plan.get('distance')}, next: {plan.get('next_goal_node')} (red ghost)"
    ax.set_title(title + "\n" + "\n".join(states), fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def add_parsers(sub) -> None:
    p = sub.add_parser("twin", help="digital-twin pictures of recorded sessions")
    ps = p.add_subparsers(dest="twin_command", required=True)
    s = ps.add_parser("snapshot", help="draw the twin at one tick of a session to a PNG")
    s.add_argument("dir", help="session output folder")
    s.add_argument("--tick", type=int, help="tick to draw (default: the last)")
    s.add_argument("-o", "--output", required=True, metavar="FILE.png")
    s.set_defaults(fn=lambda a: print(f"wrote {snapshot(Path(a.dir), Path(a.output), a.tick)}") or 0)
