"""How deep the blocks are pressed into the table top during a session (pybullet backend).

    python benchmarks/scan_penetration.py [--mode m3] [--task pyramid] [--seed 5] [--set robot.rigid_blocks=true]

Runs one full headless session (the mode's config, observers off, output in a temporary
folder) and after every control step reads pybullet's contact points between the table and
the blocks. Prints the deepest contact (the most negative contact distance) and when it was,
and in how many control steps some block was deeper than 5 mm. A block that a finger presses
down sinks into the table until the solver pushes it out again; docs/robot.md (`rigid_blocks`)
compares the two body types with it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "plugins"))

DEEP_M = 0.005


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", default="m3")
    ap.add_argument("--task", default="pyramid")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--set", action="append", default=[], help="config override key=value (repeatable)")
    args = ap.parse_args()

    import pybullet as p

    from subta.cli.main import main as subta_main
    from subta_sim.robot import PybulletRobot

    worst = {"depth_m": 0.0, "t_s": None}
    counts = {"deep": 0, "steps": 0}
    step = PybulletRobot.step

    def watched(self, dt_s):
        step(self, dt_s)
        counts["steps"] += 1
        depth = 0.0
        for c in p.getContactPoints(bodyA=self._table, physicsClientId=self._cid):
            if c[2] in self._block_names:
                depth = min(depth, c[8])
        if depth < -DEEP_M:
            counts["deep"] += 1
        if depth < worst["depth_m"]:
            worst["depth_m"], worst["t_s"] = depth, round(self.sim_time_s, 2)

    PybulletRobot.step = watched
    root = Path(__file__).resolve().parents[1]
    sets = [a for kv in args.set for a in ("--set", kv)]
    with tempfile.TemporaryDirectory() as tmp:
        rc = subta_main(["run", str(root / "configs" / f"{args.mode}.yaml"), "--task", args.task, "--seed",
                         str(args.seed), "--output", str(Path(tmp) / "out"), "--set", "observers=[]", *sets])
    print(f"{args.mode} {args.task} seed {args.seed} {' '.join(args.set)}: deepest block-table contact "
          f"{-worst['depth_m'] * 1000:.1f} mm at {worst['t_s']} s; control steps with a block deeper than "
          f"{DEEP_M * 1000:.0f} mm: {counts['deep']} of {counts['steps']}")
    return int(rc or 0)


if __name__ == "__main__":
    raise SystemExit(main())
