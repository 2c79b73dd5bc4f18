"""Time of one physics step (pybullet's stepSimulation) in full headless sessions, with the
arms tested against the floor under the table and without (the default), side by side.

    python benchmarks/bench_physics.py [--task pyramid] [--seeds 0,1] [--mode m1] [--repeat 2]
    python benchmarks/bench_physics.py --task horse --against-set robot.rigid_blocks=true

Pins itself to one CPU core. For each seed it runs the session twice per repeat, once as
shipped (the arms are not collision-tested against the floor, docs/robot.md) and once with
those pairs switched back on, alternating, and prints the median microseconds per physics
step of each. The sessions differ a little (the pair order changes the contacts' order), so
compare the per-step times, not the session lengths. With ``--against-set KEY=VALUE``
(repeatable) the second run of each pair is the shipped config with those overrides instead
(the floor as shipped), e.g. another body type for the blocks.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins"))

import pybullet as p  # noqa: E402

from subta.config.loader import load_config  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.runner import run_session  # noqa: E402
from subta_sim.robot import PybulletRobot  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pyramid")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--mode", default="m1")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--against-set", metavar="KEY=VALUE", action="append", default=[],
                    help="compare with these config overrides instead of the arms tested against the floor")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    stats = {"t": 0.0, "n": 0}
    step = p.stepSimulation

    def timed_step(*a, **k):
        t0 = time.perf_counter()
        step(*a, **k)
        stats["t"] += time.perf_counter() - t0
        stats["n"] += 1

    connect = PybulletRobot.connect
    floor_on = {"v": False}

    def connect_with_floor(self, ctx):
        obs = connect(self, ctx)
        if floor_on["v"]:
            for arm in self._arms.values():
                for link in range(-1, p.getNumJoints(arm.body, physicsClientId=self._cid)):
                    p.setCollisionFilterPair(self._floor, arm.body, -1, link, 1, physicsClientId=self._cid)
        return obs

    p.stepSimulation = timed_step
    PybulletRobot.connect = connect_with_floor
    cfg = Path(__file__).resolve().parents[1] / "configs" / f"{args.mode}.yaml"
    other = " ".join(args.against_set) if args.against_set else "arms vs floor on"
    per_step: dict[str, list[float]] = {"as shipped": [], other: []}
    mgr = get_manager()
    print(f"one core, {args.task} {args.mode}, seeds {args.seeds}, {args.repeat} repeats")
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            for seed in (int(s) for s in args.seeds.split(",")):
                for name in per_step:
                    floor_on["v"] = name != "as shipped" and not args.against_set
                    sets = args.against_set if name != "as shipped" else []
                    stats.update(t=0.0, n=0)
                    rc = load_config(cfg, sets, {"task": args.task, "seed": seed, "output": f"{tmp}/{len(sets)}-{seed}"})
                    run_session(rc, mgr)
                    per_step[name].append(1e6 * stats["t"] / max(1, stats["n"]))
    for name, v in per_step.items():
        print(f"{name:18s} {statistics.median(v):7.1f} us per physics step (min {min(v):.1f}, max {max(v):.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
