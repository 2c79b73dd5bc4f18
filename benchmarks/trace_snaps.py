"""What the robot's safety limits did while each Snap to Surface held a hand, in fresh sessions.

    python benchmarks/trace_snaps.py [--task arch] [--mode m2] [--seeds 0,1,2]

Runs each session (output in a temporary folder) with the robot's ``command`` wrapped, so
that the safety counters it raised in each tick are kept, together with the arm joints
that were within 0.02 rad of their limit (less the margin). For every Snap to Surface it
prints: the hand, the block, when it began and ended, whether the person lifted out of it,
the counters summed over the snap's ticks, and, per joint (1-7), the ticks in which that
joint was at its limit.

    python benchmarks/trace_snaps.py --grasp-failures [--task pyramid] [--mode m1] [--seeds 10]

prints, instead, for every failed grasp (the operator's ``grasp_failed`` event): the
counters over the 3 s before it, and in how many of those ticks the clearance guard found
the new joint command too close to the other arm (``arm-arm``) or, for the hand whose grasp
failed, too close to the table (``table``).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

from subta.config.loader import load_config  # noqa: E402
from subta.plugins.manager import get_manager  # noqa: E402
from subta.session.runner import run_session  # noqa: E402
from subta_sim.robot import PybulletRobot  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="arch")
    ap.add_argument("--mode", default="m2")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--grasp-failures", action="store_true", help="trace failed grasps instead of surface snaps")
    args = ap.parse_args()
    ticks: list[tuple[float, dict, dict]] = []
    guard: list[tuple[float, bool, dict[str, bool]]] = []  # (t, arm-arm over, table over per hand)
    original = PybulletRobot.command
    original_keep_clear = PybulletRobot._keep_clear

    def keep_clear(self, previous):
        new = {h: a.q_cmd.copy() for h, a in self._arms.items()}
        keys = {h: q[:7].tobytes() for h, q in new.items()}
        guard.append((round(self.sim_time_s, 2), self._arms_part(new, keys) > 1e-9,
                      {h: self._table_part(h, new, keys) > 1e-9 for h in new}))
        original_keep_clear(self, previous)

    def command(self, cmd):
        before = dict(self.safety_counts)
        original(self, cmd)
        raised = {k: v - before.get(k, 0) for k, v in self.safety_counts.items() if v != before.get(k, 0)}
        m = self.params.joint_limit_margin_rad
        at_limit = {h: [i + 1 for i in range(7) if min(a.q_cmd[i] - a.lower[i], a.upper[i] - a.q_cmd[i]) < m + 0.02]
                    for h, a in self._arms.items()}
        ticks.append((round(self.sim_time_s, 2), raised, at_limit))

    PybulletRobot.command = command
    if args.grasp_failures:
        PybulletRobot._keep_clear = keep_clear
    n_lift = n_all = 0
    with tempfile.TemporaryDirectory() as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            ticks.clear()
            guard.clear()
            out = Path(tmp) / f"{args.task}-{seed}"
            rc = load_config(ROOT / "configs" / f"{args.mode}.yaml", [],
                             {"task": args.task, "seed": seed, "output": str(out)})
            run_session(rc, get_manager())
            began: dict[str, float] = {}
            for line in (out / "events.jsonl").read_text(encoding="utf-8").splitlines():
                e = json.loads(line)
                if args.grasp_failures:
                    if e.get("type") == "operator" and e.get("event") == "grasp_failed":
                        hand, t1 = e["hand"], float(e["t_s"])
                        raised = collections.Counter()
                        for t, r, _lim in ticks:
                            if t1 - 3.0 <= t <= t1:
                                raised.update(r)
                        win = [(a, tb[hand]) for t, a, tb in guard if t1 - 3.0 <= t <= t1]
                        n_all += 1
                        print(f"seed {seed} {hand:5s} {e.get('block')} grasp failed at {t1:6.2f} s; over the 3 s "
                              f"before: limits {dict(raised)}; guard held by arm-arm {sum(a for a, _ in win)}, "
                              f"table {sum(b for _, b in win)} of {len(win)} ticks")
                    continue
                if e.get("type") != "behavior":
                    continue
                hand = e.get("hand")
                if e.get("to") == "snap_to_surface":
                    began[hand] = float(e["t_s"])
                elif e.get("from") == "snap_to_surface" and hand in began:
                    t0, t1 = began.pop(hand), float(e["t_s"])
                    lift = "lifted past" in str(e.get("cause", ""))
                    raised: collections.Counter = collections.Counter()
                    joints: collections.Counter = collections.Counter()
                    for t, r, lim in ticks:
                        if t0 <= t <= t1:
                            raised.update(r)
                            joints.update(lim[hand])
                    n_all += 1
                    n_lift += lift
                    print(f"seed {seed} {hand:5s} {e.get('block')} {t0:6.2f}-{t1:6.2f} s "
                          f"{'lifted out' if lift else 'ended     '} limits {dict(raised)} joints at limit {dict(joints)}")
    print(f"{n_all} failed grasps" if args.grasp_failures else f"{n_all} surface snaps, {n_lift} lifted out of")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
