"""Accuracy and speed of the vision trackers against the simulator's ground truth.

Scripted frames: the pybullet robot's task blocks at their start poses (several seeds),
tracked for a few frames. Session: a short simulated-operator session with the tracker
in the loop (``tracker: {type: aruco|pointcloud}``), every tick compared with the truth.
Tracker time is per update with new frames (rendering excluded).

    .venv/bin/python benchmarks/bench_trackers.py --seeds 3 --frames 4 --session-s 6 [--images docs/img]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
try:
    import subta_vision  # noqa: F401
except ImportError:
    sys.path.insert(0, str(ROOT / "plugins"))

from subta.contracts import SessionContext, WorldState  # noqa: E402
from subta.metrics import box_angle_deg  # noqa: E402


class Stats:
    def __init__(self):
        self.pos, self.ang, self.ms, self.frames, self.full, self.swaps = [], [], [], 0, 0, 0

    def add(self, out, truth):
        self.frames += 1
        ok = True
        for n, g in truth.items():
            tb = out.get(n)
            if tb is None or tb.stale:
                ok = False
                continue
            e = float(np.linalg.norm(tb.pose.p - g.p))
            self.pos.append(e * 1000)
            self.ang.append(box_angle_deg(tb.pose, g))
            if any(float(np.linalg.norm(tb.pose.p - h.p)) < e for m, h in truth.items() if m != n):
                self.swaps += 1
        self.full += ok

    def row(self, name):
        p = np.asarray(self.pos) if self.pos else np.array([np.nan])
        a = np.asarray(self.ang) if self.ang else np.array([np.nan])
        ms = np.asarray(self.ms) * 1000 if self.ms else np.array([np.nan])
        return (name, f"{np.median(p):.2f}", f"{np.percentile(p, 90):.2f}", f"{np.median(a):.2f}",
                f"{np.percentile(a, 90):.2f}", str(self.swaps), f"{self.full}/{self.frames}",
                f"{np.median(ms):.1f}", f"{np.percentile(ms, 90):.1f}")


def _tracker(kind, renderer):
    if kind == "aruco":
        from subta_vision.aruco import ArucoTracker
        from subta_vision.params import ArucoParams

        return ArucoTracker(ArucoParams(renderer=renderer))
    from subta_vision.params import PointCloudParams
    from subta_vision.pointcloud import PointCloudTracker

    return PointCloudTracker(PointCloudParams(renderer=renderer))


def scripted(kind, task_name, seeds, frames, renderer, images=None):
    from subta_sim.params import PybulletParams
    from subta_sim.robot import PybulletRobot
    from subta.tasks.library import TaskLibrary

    task = TaskLibrary().get(task_name)
    st = Stats()
    for seed in range(seeds):
        robot = PybulletRobot(PybulletParams())
        ctx = SessionContext(task=task, mode="m1", seed=seed, rate_hz=20.0, retarget=None)
        robot.connect(ctx)
        ctx.robot = robot
        tr = _tracker(kind, renderer)
        tr.reset(ctx)
        for k in range(frames):
            obs = robot.observe()
            out = tr.update(WorldState(tick=k, t_s=k / 20.0, robot=obs))
            st.add(out, obs.blocks)
            robot.step(0.05)
        st.ms += tr.timing_s[1:]  # the first update acquires every block from scratch
        if images and seed == 0:
            _pictures(kind, tr, robot, Path(images))
        tr.close()
        robot.close()
    return st


def session(kind, task_name, seconds, renderer):
    from subta.config.loader import load_config
    from subta.plugins.manager import PluginManager
    from subta.session.runner import Session

    mgr = PluginManager(extra=[] if _registered() else ["subta_vision"])
    rc = load_config(None, [], {"task": task_name, "seed": 0, "output": "/tmp/subta_bench_trackers",
                                "tracker": {"type": kind, "renderer": renderer}, "timeout_s": seconds})
    s = Session(rc, mgr)
    st = Stats()
    tracker = s.built["tracker"]
    orig = tracker.update

    def update(world):
        out = orig(world)
        if world.robot is not None:
            st.add(out, s.built["robot"].observe().blocks)
        return out

    tracker.update = update
    t0 = time.perf_counter()
    s.run()
    st.ms = tracker.timing_s[1:]
    st.wall = time.perf_counter() - t0
    return st


def _registered():
    from subta.plugins.manager import get_manager

    return "aruco" in get_manager().components.get("tracker", {})


def _pictures(kind, tr, robot, folder):
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    if kind == "aruco":
        cam = tr.cams[0]
        frame = tr.source.render(cam)
        img = frame.rgb[:, :, ::-1].copy()
        for name, tb in tr.state.items():
            if tb.stale:
                continue
            t = np.linalg.inv(cam.T_wc) @ tb.pose.matrix()
            rvec = cv2.Rodrigues(t[:3, :3])[0]
            cv2.drawFrameAxes(img, cam.K, cam.dist, rvec, t[:3, 3], 0.04, 2)
            uv, _ = cam.project(tb.pose.p[None])
            cv2.putText(img, name, (int(uv[0, 0]) + 5, int(uv[0, 1]) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1)
        for _cam, c, _mid in [d for d in tr.last_detections if d[0] == cam.name]:
            cv2.polylines(img, [c.astype(np.int32)], True, (0, 255, 0), 1)
        cv2.imwrite(str(folder / "vision_aruco_axes.png"), img)
    else:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        pts, own = tr.last_cloud, tr.last_owner
        fig = plt.figure(figsize=(7, 5))
        ax = fig.add_subplot(projection="3d")
        sel = np.random.default_rng(0).permutation(len(pts))[:6000]
        ax.scatter(pts[sel, 0], pts[sel, 1], pts[sel, 2], c=own[sel], s=1, cmap="tab10")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title("fused 3-camera cloud (table removed), colour = block owning the point")
        fig.savefig(folder / "vision_pointcloud.png", dpi=110, bbox_inches="tight")
        plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="horse")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--session-s", type=float, default=6.0, help="session length (0 = skip the session)")
    ap.add_argument("--renderer", default="tiny", choices=["auto", "egl", "tiny"])
    ap.add_argument("--trackers", nargs="+", default=["pointcloud", "aruco"])
    ap.add_argument("--images", default=None, help="folder for the pictures (vision_*.png)")
    a = ap.parse_args(argv)
    rows = [("tracker / run", "pos med mm", "pos p90 mm", "ang med deg", "ang p90 deg", "id swaps",
             "frames all tracked", "ms med", "ms p90")]
    for kind in a.trackers:
        rows.append(scripted(kind, a.task, a.seeds, a.frames, a.renderer, a.images).row(f"{kind} scripted"))
        if a.session_s > 0:
            rows.append(session(kind, a.task, a.session_s, a.renderer).row(f"{kind} session {a.session_s:g}s"))
    print("| " + " | ".join(rows[0]) + " |")
    print("|" + "---|" * len(rows[0]))
    for r in rows[1:]:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
