"""Benchmark: the scene-graph heuristic ``h`` (subta.scene.graph.scene_graph), optionally beside
the ``h`` of another commit, on the same states, with a check that both give the same graphs.

    python benchmarks/bench_scene_graph.py [--reps 20] [--against REF]

The states are every task's goal variants through the planner benchmark's case types
(plugins/subta_planning/states.py: partial, partial+loose, misplaced, over-complete,
random-drop), each as drawn and with tracker-like noise (4 mm, 2 degrees), each under three
parameter sets (the goal graphs', the planner's with the table at z = 0, and wide
tolerances). ``--against REF`` loads ``subta/scene/graph.py`` of git commit ``REF`` beside
this checkout's and times both on every state in turn; any state on which the two graphs
differ (nodes, labels, edges, attributes, edge order) is printed and makes the exit code 1.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

from subta.geometry import Pose, quat_from_rpy, quat_multiply  # noqa: E402
from subta.scene import graph as this  # noqa: E402
from subta.tasks.library import GOAL_GRAPH_PARAMS, TaskLibrary  # noqa: E402
from subta_planning.states import CASE_TYPES, make_case  # noqa: E402


def _load_ref(ref: str, tmp: str):
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:subta/scene/graph.py"], check=True,
                             capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"error: --against {ref}: no subta/scene/graph.py at that commit ({exc})", file=sys.stderr)
        raise SystemExit(2) from None
    path = Path(tmp) / "graph_ref.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("graph_ref", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["graph_ref"] = mod
    spec.loader.exec_module(mod)
    return mod


def _states(reps: int):
    lib = TaskLibrary()
    noise = np.random.default_rng(3)
    params = [GOAL_GRAPH_PARAMS, this.SceneGraphParams(table_z_m=0.0),
              this.SceneGraphParams(neighbor_gap_m=0.2, contact_tol_m=0.03)]
    for name in lib.names():
        task = lib.get(name)
        for goal in task.goals:
            rng = random.Random(7)
            for kind in CASE_TYPES:
                for _ in range(reps):
                    poses = make_case(kind, goal.poses, rng)
                    noisy = {}
                    for k, p in poses.items():
                        dq = quat_from_rpy(*noise.normal(0, math.radians(2), 3))
                        noisy[k] = Pose(tuple(np.asarray(p.position) + noise.normal(0, 0.004, 3)),
                                        tuple(quat_multiply(np.asarray(p.quaternion), dq)))
                    for ps in (poses, noisy):
                        for prm in params:
                            yield name, kind, ps, task.size_m, prm


def _same(a, b) -> bool:
    return (list(a.nodes(data=True)) == list(b.nodes(data=True)) and list(a.edges(data=True)) == list(b.edges(data=True)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20, help="states per task goal and case type")
    ap.add_argument("--against", metavar="REF", default=None, help="also time (and compare with) this commit's h")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ref = _load_ref(args.against, tmp) if args.against else None
        times = {"this": {}, "ref": {}}
        n = bad = 0
        for name, kind, poses, size, prm in _states(args.reps):
            t0 = time.perf_counter()
            g = this.scene_graph(poses, size, prm)
            times["this"].setdefault(name, []).append(time.perf_counter() - t0)
            if ref is not None:
                t0 = time.perf_counter()
                gr = ref.scene_graph(poses, size, ref.SceneGraphParams(**vars(prm)))
                times["ref"].setdefault(name, []).append(time.perf_counter() - t0)
                if not _same(g, gr):
                    bad += 1
                    print(f"  !! {name} {kind}: the graphs differ", flush=True)
            n += 1
    lib = TaskLibrary()
    print(f"{n} states" + (f", graphs equal to {args.against}'s on {n - bad}" if ref is not None else ""))
    head = f"{'task':14s} {'blocks':>6s} {'this med us':>12s} {'this p99 us':>12s}"
    if ref is not None:
        head += f" {'ref med us':>11s} {'ref p99 us':>11s} {'speedup (total)':>16s}"
    print(head)
    for name, ts in times["this"].items():
        t = np.array(ts) * 1e6
        line = f"{name:14s} {lib.get(name).n_blocks:6d} {np.median(t):12.1f} {np.percentile(t, 99):12.1f}"
        if ref is not None:
            r = np.array(times["ref"][name]) * 1e6
            line += f" {np.median(r):11.1f} {np.percentile(r, 99):11.1f} {r.sum() / t.sum():15.1f}x"
        print(line)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
