"""What touched one block, tick by tick, in a time window of a fresh session.

    python benchmarks/trace_block_contacts.py --task horse --mode m3 --seed 0 --block b3 --from 43.5 --to 45.2 [--set K=V]

Runs the session (output in a temporary folder, observers off) with the robot's physics
step wrapped. On every control tick inside [--from, --to] s it prints: the height of each
arm's EE, the lowest point of each of its two fingers (the bottom of their bounding
boxes), the block's bounding box, and the bodies touching the block (an arm link, another
block, the table) with the contact's normal force. Prints the session's result at the end.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

from subta.config.loader import load_config  # noqa: E402
from subta.errors import UserError  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.runner import run_session  # noqa: E402
from subta_sim.robot import EE_LINK, FINGER_JOINTS, PybulletRobot  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--mode", default="m3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--block", required=True, help="block name, e.g. b3")
    ap.add_argument("--from", dest="t0", type=float, required=True, help="window start, simulated s")
    ap.add_argument("--to", dest="t1", type=float, required=True, help="window end, simulated s")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override, as for subta run (repeatable)")
    args = ap.parse_args(argv)
    if args.t1 < args.t0:
        ap.error("--to must not be before --from")
    import pybullet as p

    plain = PybulletRobot.step

    def step(self: PybulletRobot, dt: float) -> None:
        plain(self, dt)
        t = self.sim_time_s
        if not (args.t0 <= t <= args.t1):
            return
        if args.block not in self._blocks:
            raise SystemExit(f"trace_block_contacts: no block {args.block!r} (blocks: {', '.join(self._blocks)})")
        cid, bid = self._cid, self._blocks[args.block]
        names = {v: k for k, v in self._blocks.items()}
        names.update({a.body: f"arm-{h}" for h, a in self._arms.items()})
        names[self._table] = "table"
        parts = []
        for h, a in self._arms.items():
            ee_z = p.getLinkState(a.body, EE_LINK, physicsClientId=cid)[4][2]
            fz = [p.getAABB(a.body, j, physicsClientId=cid)[0][2] for j in FINGER_JOINTS]
            parts.append(f"{h} EE z {ee_z:.3f} fingers' bottoms {fz[0]:.3f} {fz[1]:.3f}")
        lo, hi = p.getAABB(bid, -1, physicsClientId=cid)
        parts.append(f"{args.block} x {lo[0]:.3f}..{hi[0]:.3f} y {lo[1]:.3f}..{hi[1]:.3f} top {hi[2]:.3f}")
        touch = sorted({f"{names.get(c[2], c[2])}{'/link' + str(c[4]) if c[2] in (a.body for a in self._arms.values()) else ''}"
                        f" {c[9]:.2f} N" for c in p.getContactPoints(bodyA=bid, physicsClientId=cid)})
        print(f"{t:7.2f} | " + " | ".join(parts) + " | touching: " + (", ".join(touch) or "-"))

    PybulletRobot.step = step
    cfg = ROOT / "configs" / f"{args.mode}.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        try:
            rc = load_config(cfg, ["observers=[]", *args.set], {"task": args.task, "seed": args.seed, "output": f"{tmp}/s"})
            res = run_session(rc, get_manager())
        except UserError as err:
            print(err, file=sys.stderr)
            return 2
    m = res.metrics
    print(f"session: success {m['success']}, progress {m['progress']:.0%}, {m['time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
