"""Which robot links touch blocks that no hand holds, in full sessions (what knocks blocks over).

    python benchmarks/scan_contacts.py --task horse --mode m1 --seeds 0,1 [--set robot.arm_block_clearance_m=0.01]

Runs each session (to a temporary folder) and, after every control tick, counts the ticks in
which a link of an arm (fingers, hand, or arm link N), or a block held by a hand, touches a
block that no hand holds, split by whether that arm holds a block. Prints, per session,
success, the `knocked` count of metrics.json and those tick counts.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

from subta.config.loader import load_config  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.runner import run_session  # noqa: E402
from subta_sim.robot import FINGER_JOINTS, HAND_LINK, PybulletRobot  # noqa: E402


def _counting_step(touch: collections.Counter):
    plain = PybulletRobot.step

    def step(self: PybulletRobot, dt_s: float) -> None:
        plain(self, dt_s)
        p, cid = self._p, self._cid
        held = {a.grasped for a in self._arms.values() if a.grasped}
        for name, bid in self._blocks.items():
            if name in held:
                continue
            for arm in self._arms.values():
                for c in p.getContactPoints(bodyA=arm.body, bodyB=bid, physicsClientId=cid):
                    link = c[3]
                    kind = "fingers" if link in FINGER_JOINTS else ("hand" if link == HAND_LINK else f"link {link}")
                    touch[(kind, "holding" if arm.grasped else "empty")] += 1
                    break
            if any(p.getContactPoints(bodyA=self._blocks[h], bodyB=bid, physicsClientId=cid) for h in held):
                touch[("a held block", "")] += 1

    return step


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--mode", default="m1")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds")
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE (as `subta run`)")
    args = ap.parse_args()
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    touch: collections.Counter = collections.Counter()
    PybulletRobot.step = _counting_step(touch)
    cfg = ROOT / "configs" / f"{args.mode}.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            touch.clear()
            rc = load_config(cfg, args.set, {"task": args.task, "seed": seed, "output": f"{tmp}/{seed}"})
            res = run_session(rc, get_manager())
            print(f"{args.task} {args.mode} seed {seed}: success {res.metrics['success']}, "
                  f"knocked {len(res.metrics['knocked'])}", flush=True)
            for (kind, holding), n in touch.most_common():
                print(f"    {kind}{' (arm ' + holding + ')' if holding else ''}: {n} ticks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
