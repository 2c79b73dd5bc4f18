"""Cost of the robot's clearance guard: the pybullet queries it uses, and its time per tick in a session.

    python benchmarks/bench_guard.py [--task arch] [--mode m1] [--seed 0]

Part 1 times, in a fresh DIRECT client holding two Pandas and a table, a Panda's loadURDF
with and without visual meshes, and the queries the guard makes: an arm-arm and an
arm-table closest-point query, and one link's bounding box. Part 2 runs one session and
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
