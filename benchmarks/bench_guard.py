"""Cost of the robot's clearance guard: the pybullet queries it uses, and its time per tick in a session.

    python benchmarks/bench_guard.py [--task arch] [--mode m1] [--seed 0]

Part 1 times, in a fresh DIRECT client holding two Pandas and a table, a Panda's loadURDF
with and without visual meshes, and the queries the guard makes: an arm-arm and an
arm-table closest-point query, and one link's bounding box. Then, on a connected robot, an
arm posture's 13 link boxes from pybullet (the twin's joints set, 13 boxes read) against those
from the Panda's own kinematics (session 26, docs/robot.md), and, over random postures, how far
below the distance of the collision meshes' own vertices pybullet's arm-table query reports
(the meshes' collision margin, which the kinematics' boxes must cover). Part 2 runs one session and
times ``PybulletRobot._keep_clear`` (the guard) and ``_violation`` (its checks) per tick,
and counts the ticks in which the guard made at least 10 checks (it bisected the move).
To compare with another commit, copy this script into a worktree of it and run it there.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

from subta.config.loader import load_config  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.runner import run_session  # noqa: E402
from subta_sim.robot import PybulletRobot  # noqa: E402


def _per_call_us(f, n: int = 2000) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return 1e6 * (time.perf_counter() - t0) / n


def queries() -> None:
    import pybullet as p
    import pybullet_data

    urdf = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
    for name, flags in (("with visual meshes", p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES),
                        ("without visual meshes", p.URDF_IGNORE_VISUAL_SHAPES)):
        c = p.connect(p.DIRECT)
        p.loadURDF(urdf, [0, -1, 0], useFixedBase=True, flags=flags, physicsClientId=c)  # first load: file caches
        t0 = time.perf_counter()
        for k in range(4):
            p.loadURDF(urdf, [0, k, 0], useFixedBase=True, flags=flags, physicsClientId=c)
        print(f"loadURDF panda {name:22s} {1e3 * (time.perf_counter() - t0) / 4:7.1f} ms")
        p.disconnect(c)
    c = p.connect(p.DIRECT)
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.8, 0.5, 0.02], physicsClientId=c)
    table = p.createMultiBody(0, col, -1, [0, 0.4, -0.02], physicsClientId=c)
    a = p.loadURDF(urdf, [-0.5, 0, 0], useFixedBase=True, flags=p.URDF_IGNORE_VISUAL_SHAPES, physicsClientId=c)
    b = p.loadURDF(urdf, [0.5, 0, 0], [0, 0, 1, 0], useFixedBase=True, flags=p.URDF_IGNORE_VISUAL_SHAPES,
                   physicsClientId=c)
    q = [0.0, 0.8, 0.0, -1.5, 0.0, 2.2, 0.8]
    p.resetJointStatesMultiDof(a, list(range(7)), [[v] for v in q], physicsClientId=c)
    timings = (
        ("closest points arm-arm (3 cm)", lambda: p.getClosestPoints(a, b, 0.03, physicsClientId=c)),
        ("closest points arm-table (1 cm)", lambda: p.getClosestPoints(a, table, 0.01, physicsClientId=c)),
        ("bounding box of one link", lambda: p.getAABB(a, 5, physicsClientId=c)),
    )
    for name, f in timings:
        print(f"{name:32s} {_per_call_us(f):7.1f} us")
    p.disconnect(c)
    link_boxes()


def link_boxes() -> None:
    import numpy as np

    from subta.contracts import SessionContext
    from subta.geometry import quat_to_matrix
    from subta.tasks.library import TaskLibrary
    from subta_sim.params import PybulletParams

    robot = PybulletRobot(PybulletParams())
    robot.connect(SessionContext(task=TaskLibrary().get("arch"), mode="m1", seed=0, rate_hz=20.0, retarget=None))
    try:
        arm = robot._arms["left"]
        rng = np.random.default_rng(0)
        postures = [arm.lower + (arm.upper - arm.lower) * rng.uniform(0.05, 0.95, size=7) for _ in range(200)]
        native = robot._native_boxes
        for label, use_native in (("pybullet's (twin set, 13 boxes)", False), ("the kinematics' (C)", True)):
            if use_native and not native:
                print(f"link boxes of a posture, {label}: not built")
                continue
            robot._native_boxes = use_native
            def one(it=iter(range(10**9))):
                q = postures[next(it) % len(postures)]
                robot._clear_memo.clear()
                robot._link_boxes("left", {"left": q}, {"left": q.tobytes()})

            print(f"link boxes of a posture, {label:30s} {_per_call_us(one, 1000):7.1f} us")
        robot._native_boxes = native
        p, kc = robot._p, robot._kin_cid
        below = []
        for q in postures * 5:
            q = q.copy()
            q[1] = rng.uniform(0.8, 1.7)  # lean forward: the arm reaches down to the table
            robot._set_twin(arm.twin, q)
            for link in range(2, robot._n_links):
                pts = p.getClosestPoints(arm.twin, robot._kin_table, 0.05, linkIndexA=link, physicsClientId=kc)
                if not pts:
                    continue
                _n, verts = p.getMeshData(arm.twin, link, physicsClientId=kc)
                st = p.getLinkState(arm.twin, link, computeForwardKinematics=True, physicsClientId=kc)
                z = (np.asarray(verts) @ quat_to_matrix(np.asarray(st[1])).T + st[0])[:, 2].min()
                if z > 0:  # above the table top: the query's distance is measured downward, as z
                    below.append(z - min(c[8] for c in pts))
        print(f"arm-table query below the mesh vertices' distance: at most {1e3 * max(below):.2f} mm "
              f"({len(below)} link postures within 5 cm)")
    finally:
        robot.close()


def session(task: str, mode: str, seed: int) -> None:
    spent = {"_keep_clear": 0.0, "_violation": 0.0}
    checks = {"now": 0, "bisecting_ticks": 0, "ticks": 0}
    originals = {name: getattr(PybulletRobot, name) for name in (*spent, "step")}

    def timed(name):
        def wrapper(self, *a, **k):
            if name == "_violation":
                checks["now"] += 1
            t0 = time.perf_counter()
            try:
                return originals[name](self, *a, **k)
            finally:
                spent[name] += time.perf_counter() - t0
        return wrapper

    def step(self, dt):
        checks["ticks"] += 1
        checks["bisecting_ticks"] += checks["now"] >= 10
        checks["now"] = 0
        return originals["step"](self, dt)

    for name in spent:
        setattr(PybulletRobot, name, timed(name))
    PybulletRobot.step = step
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = ROOT / "configs" / f"{mode}.yaml"
            rc = load_config(cfg, [], {"task": task, "seed": seed, "output": f"{tmp}/s"})
            t0 = time.perf_counter()
            run_session(rc, get_manager())
            wall = time.perf_counter() - t0
    finally:
        for name, f in originals.items():
            setattr(PybulletRobot, name, f)
    n = max(1, checks["ticks"])
    print(f"{task} {mode} seed {seed}: {n} ticks, {1e3 * wall / n:.2f} ms per tick in all")
    print(f"  guard (_keep_clear)   {1e3 * spent['_keep_clear'] / n:6.3f} ms per tick")
    print(f"  its checks (_violation) {1e3 * spent['_violation'] / n:4.3f} ms per tick")
    print(f"  ticks in which it bisected (>= 10 checks): {checks['bisecting_ticks']} of {n}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="arch")
    ap.add_argument("--mode", default="m1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-session", action="store_true", help="only the query timings")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    queries()
    if not args.no_session:
        session(args.task, args.mode, args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
