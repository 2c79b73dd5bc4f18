"""Accuracy and speed of the vision trackers against the simulator's ground truth.

Scripted frames: the pybullet robot's task blocks at their start poses (several seeds),
tracked for a few frames. Session: a short simulated-operator session with the tracker
in the loop (``tracker: {type: aruco|pointcloud}``), every tick compared with the truth.
Tracker time is per update with new frames (rendering excluded), wall clock and process CPU time
(all threads; less hit by other jobs on the machine).

    .venv/bin/python benchmarks/bench_trackers.py --seeds 3 --frames 4 --session-s 6 [--images docs/img]
        [--set camera_rate_hz=10] [--baseline GITREV]

``--baseline REV`` also runs the trackers of that git revision on the very same frames, timed in
alternating order, so a speed-up is measured under the same machine load; a second table gives the
baseline's own accuracy, swaps and all-tracked count on those frames (in a session the operator sees
the tracker under test; the baseline, in the shadow, moves held blocks with the hand between frames
too).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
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
        self.base_ms: list[float] = []  # the baseline tracker's time on the same frames (--baseline)
        self.cpu, self.base_cpu = [], []  # the same in process CPU time
        self.base: Stats | None = None  # the baseline tracker's accuracy on the same frames (--baseline)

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
        row = (name, f"{np.median(p):.2f}", f"{np.percentile(p, 90):.2f}", f"{np.median(a):.2f}",
               f"{np.percentile(a, 90):.2f}", str(self.swaps), f"{self.full}/{self.frames}",
               f"{np.median(ms):.1f}", f"{np.percentile(ms, 90):.1f}")
        cpu = np.asarray(self.cpu) * 1000 if self.cpu else np.array([np.nan])
        row += (f"{np.median(cpu):.1f}",)
        if self.base_ms:
            b = np.asarray(self.base_ms) * 1000
            bc = np.asarray(self.base_cpu) * 1000 if self.base_cpu else np.array([np.nan])
            row += (f"{np.median(b):.1f}", f"{np.percentile(b, 90):.1f}", f"{np.median(bc):.1f}")
        return row


def _base_row(st, name, rev):
    """The baseline's own row: its accuracy on the same frames, its times in the time columns."""
    b = st.base
    b.ms, b.cpu = st.base_ms, st.base_cpu
    return b.row(f"{name}, baseline {rev[:7]} on the same frames")


def _tracker(kind, renderer, extra=None):
    if kind == "aruco":
        from subta_vision.aruco import ArucoTracker
        from subta_vision.params import ArucoParams

        return ArucoTracker(ArucoParams(renderer=renderer, **(extra or {})))
    from subta_vision.params import PointCloudParams
    from subta_vision.pointcloud import PointCloudTracker

    return PointCloudTracker(PointCloudParams(renderer=renderer, **(extra or {})))


_BASELINE: dict = {}


def load_baseline(rev: str):
    """The subta_vision package as of git revision ``rev``, importable as ``subta_vision_base``."""
    if "mod" in _BASELINE:
        return _BASELINE["mod"]
    tmp = Path(tempfile.mkdtemp(prefix="subta_vision_base_"))
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "plugins/subta_vision"], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=tar, check=True)
    src = tmp / "plugins" / "subta_vision"
    dst = tmp / "subta_vision_base"
    src.rename(dst)
    for py in dst.glob("*.py"):
        py.write_text(re.sub(r"\bsubta_vision\b", "subta_vision_base", py.read_text()))
    sys.path.insert(0, str(tmp))
    import importlib

    _BASELINE["mod"] = importlib.import_module("subta_vision_base")
    _BASELINE["rev"] = rev
    return _BASELINE["mod"]


def _shadow(tr, kind, renderer):
    """Run the baseline tracker (--baseline) on the same frames as ``tr``, timing both, in alternating
    order (the machine's load hits both alike)."""
    import importlib

    importlib.import_module("subta_vision_base.params")
    mod = importlib.import_module(f"subta_vision_base.{kind}")
    params = importlib.import_module("subta_vision_base.params")
    cls = mod.ArucoTracker if kind == "aruco" else mod.PointCloudTracker
    pcls = params.ArucoParams if kind == "aruco" else params.PointCloudParams
    orig_reset, orig_process = tr.reset, tr.process
    tr.base_timing_s, tr.own_timing_s = [], []  # timing_s would hold both
    tr.base_cpu_s, tr.own_cpu_s = [], []
    holder = {}

    def reset(ctx):
        orig_reset(ctx)
        holder["base"] = cls(pcls(renderer=renderer), source=tr.source)
        holder["base"].reset(ctx)

    orig_carry = tr._carry

    def carry(world):  # between camera frames the baseline moves held blocks with the hand too
        orig_carry(world)
        holder["base"]._carry(world)

    def process(frames, world):
        order = (0, 1) if len(tr.base_timing_s) % 2 == 0 else (1, 0)
        for which in order:
            if which == 0:
                t0, c0 = time.perf_counter(), time.process_time()
                out = orig_process(frames, world)
                tr.own_timing_s.append(time.perf_counter() - t0)
                tr.own_cpu_s.append(time.process_time() - c0)
            else:
                base = holder["base"]
                t0, c0 = time.perf_counter(), time.process_time()
                seen = base.process(frames, world)
                tr.base_timing_s.append(time.perf_counter() - t0)
                tr.base_cpu_s.append(time.process_time() - c0)
                base.n_updates += 1
                base._merge(seen)
        return out

    tr.reset, tr.process, tr._carry = reset, process, carry
    tr.shadow = holder  # holder["base"].state: what the baseline reports after each update
    return tr


def scripted(kind, task_name, seeds, frames, renderer, images=None, extra=None, baseline=False):
    from subta.tasks.library import TaskLibrary
    from subta_sim.params import PybulletParams
    from subta_sim.robot import PybulletRobot

    task = TaskLibrary().get(task_name)
    st = Stats()
    st.base = Stats() if baseline else None
    for seed in range(seeds):
        robot = PybulletRobot(PybulletParams())
        ctx = SessionContext(task=task, mode="m1", seed=seed, rate_hz=20.0, retarget=None)
        robot.connect(ctx)
        ctx.robot = robot
        tr = _tracker(kind, renderer, extra)
        if baseline:
            _shadow(tr, kind, renderer)
        tr.reset(ctx)
        for k in range(frames):
            obs = robot.observe()
            out = tr.update(WorldState(tick=k, t_s=k / 20.0, robot=obs))
            st.add(out, obs.blocks)
            if baseline:
                st.base.add(dict(tr.shadow["base"].state), obs.blocks)
            robot.step(0.05)
        st.ms += getattr(tr, "own_timing_s", tr.timing_s)[1:]  # the first update acquires every block
        st.base_ms += getattr(tr, "base_timing_s", [])[1:]
        st.cpu += getattr(tr, "own_cpu_s", tr.cpu_s)[1:]
        st.base_cpu += getattr(tr, "base_cpu_s", [])[1:]
        if images and seed == 0:
            _pictures(kind, tr, robot, Path(images))
        tr.close()
        robot.close()
    return st


def session(kind, task_name, seconds, renderer, extra=None, baseline=False):
    from subta.config.loader import load_config
    from subta.plugins.manager import PluginManager
    from subta.session.runner import Session

    mgr = PluginManager(extra=[] if _registered() else ["subta_vision"])
    rc = load_config(None, [], {"task": task_name, "seed": 0, "output": "/tmp/subta_bench_trackers",
                                "tracker": {"type": kind, "renderer": renderer, **(extra or {})},
                                "timeout_s": seconds})
    s = Session(rc, mgr)
    st = Stats()
    st.base = Stats() if baseline else None
    tracker = s.built["tracker"]
    if baseline:
        _shadow(tracker, kind, renderer)
    orig = tracker.update

    def update(world):
        out = orig(world)
        if world.robot is not None:
            truth = s.built["robot"].observe().blocks
            st.add(out, truth)
            if baseline:
                st.base.add(dict(tracker.shadow["base"].state), truth)
        return out

    tracker.update = update
    t0 = time.perf_counter()
    s.run()
    st.ms = getattr(tracker, "own_timing_s", tracker.timing_s)[1:]
    st.base_ms = getattr(tracker, "base_timing_s", [])[1:]
    st.cpu = getattr(tracker, "own_cpu_s", tracker.cpu_s)[1:]
    st.base_cpu = getattr(tracker, "base_cpu_s", [])[1:]
    st.wall = time.perf_counter() - t0
    st.render_s = float(getattr(tracker.source, "render_s", 0.0))
    st.track_s = float(sum(getattr(tracker, "own_timing_s", tracker.timing_s)))
    return st


def _fields(kind):
    from subta_vision.params import ArucoParams, PointCloudParams

    return (ArucoParams if kind == "aruco" else PointCloudParams).model_fields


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
        ax.set_title("3-camera tracking cloud (cropped around the predicted blocks, table removed),\n"
                     "colour = block owning the point", fontsize=9)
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
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="tracker parameter for both trackers (YAML value), e.g. --set camera_rate_hz=10")
    ap.add_argument("--baseline", default=None, metavar="GITREV",
                    help="also time subta_vision as of this git revision on the same frames (alternating)")
    a = ap.parse_args(argv)
    import os

    import yaml

    load0 = os.getloadavg()

    if a.baseline:
        load_baseline(a.baseline)
    extra = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    rows = [("tracker / run", "pos med mm", "pos p90 mm", "ang med deg", "ang p90 deg", "id swaps",
             "frames all tracked", "ms med", "ms p90", "cpu ms med")]
    if a.baseline:
        rows[0] += (f"{a.baseline[:7]} ms med", f"{a.baseline[:7]} ms p90", f"{a.baseline[:7]} cpu ms med")
    print("| " + " | ".join(rows[0]) + " |")
    print("|" + "---|" * len(rows[0]), flush=True)
    notes, base_rows = [], []
    for kind in a.trackers:
        ex = {k: v for k, v in extra.items() if k in _fields(kind)}
        bl = bool(a.baseline)
        if a.seeds > 0 and a.frames > 0:
            st = scripted(kind, a.task, a.seeds, a.frames, a.renderer, a.images, ex, bl)
            name = f"{kind} scripted ({a.seeds} seeds x {a.frames})"
            print("| " + " | ".join(st.row(name)) + " |", flush=True)
            if bl:
                base_rows.append(_base_row(st, name, a.baseline))
        if a.session_s > 0:
            st = session(kind, a.task, a.session_s, a.renderer, ex, bl)
            name = f"{kind} session {a.session_s:g} s"
            print("| " + " | ".join(st.row(name)) + " |", flush=True)
            if bl:
                base_rows.append(_base_row(st, name, a.baseline))
            notes.append(f"{kind} session: {a.session_s:g} s simulated in {st.wall:.0f} s wall "
                         f"(rendering {st.render_s:.0f} s, tracker {st.track_s:.1f} s, {len(st.ms) + 1} updates)")
    if base_rows:
        print()
        print(f"Baseline {a.baseline} (its default parameters) on the very same frames: accuracy, and its times "
              "in the ms columns")
        print("| " + " | ".join(rows[0][:10]) + " |")
        print("|" + "---|" * 10)
        for r in base_rows:
            print("| " + " | ".join(r) + " |")
    for n in notes:
        print(n)
    # Other jobs on the machine slow the wall-clock figures (less so the CPU ones): say how busy it was.
    print("load average (1, 5, 15 min): at start " + " ".join(f"{v:.2f}" for v in load0) + ", at end " +
          " ".join(f"{v:.2f}" for v in os.getloadavg()) + f" ({os.cpu_count()} CPUs)")


if __name__ == "__main__":
    main()
