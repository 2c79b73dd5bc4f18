"""How long the support behaviors hold each hand, and how plane snaps end, in a study's sessions.

    python benchmarks/scan_support.py runs/study-v7-m23 [--mode m2] [--grasps]

Reads ``events.jsonl`` of every ``STUDY/*-MODE-seed*`` session folder and prints: per
behavior state, how often it was entered and how long it lasted on average; how Snap to
Surface ended (by cause, numbers removed); per task, the sessions in which the person
lifted out of a surface snap at least once; and the mean time from an operator ``grasp``
to that hand's next ``placed`` event. With ``--grasps`` it also reads each session's tick
log and counts, for every end of a surface snap, how the gripper pointed (down, sideways or
up: the EE's approach axis against world -z) and whether the held block stood (its long axis
vertical) in the tick before, split into lift-outs and the other ends.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from subta.geometry import quat_to_matrix  # noqa: E402
from subta.session.recorder import read_log  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--mode", default="m2")
    ap.add_argument("--grasps", action="store_true", help="also count snap ends by gripper and block pose (reads the tick logs)")
    args = ap.parse_args()
    poses: collections.Counter = collections.Counter()
    folders = sorted(args.study.glob(f"*-{args.mode}-seed*"))
    if not folders:
        ap.error(f"no {args.mode} sessions in {args.study}")
    durations: dict[str, list[float]] = collections.defaultdict(list)
    snap_exits: collections.Counter = collections.Counter()
    lifted: dict[str, set[str]] = collections.defaultdict(set)
    sessions: dict[str, set[str]] = collections.defaultdict(set)
    grasp_to_placed: list[float] = []
    for folder in folders:
        task = folder.name.rsplit(f"-{args.mode}-seed", 1)[0]
        sessions[task].add(folder.name)
        entered: dict[str, tuple[str, float]] = {}
        grasped: dict[str, float] = {}
        snap_ends: list[tuple[dict, bool]] = []
        for line in (folder / "events.jsonl").read_text(encoding="utf-8").splitlines():
            e = json.loads(line)
            hand, t = e.get("hand"), float(e.get("t_s", 0.0))
            if e.get("type") == "behavior":
                if hand in entered:
                    state, t0 = entered[hand]
                    durations[state].append(t - t0)
                    if state == "snap_to_surface":
                        cause = re.sub(r"[-\d.]+", "#", str(e.get("cause", "")))
                        snap_exits[(e.get("to"), cause)] += 1
                        if "lifted past" in cause:
                            lifted[task].add(folder.name)
                        snap_ends.append((e, "lifted past" in cause))
                entered[hand] = (str(e.get("to")), t)
            elif e.get("type") == "operator":
                if e.get("event") == "grasp":
                    grasped[hand] = t
                elif e.get("event") == "placed" and hand in grasped:
                    grasp_to_placed.append(t - grasped.pop(hand))
        if args.grasps and snap_ends:
            _count_poses(folder, snap_ends, poses)
    print(f"{len(folders)} {args.mode} sessions in {args.study}")
    print(f"{'state':22s} {'entered':>8s} {'mean s':>7s}")
    for state, v in sorted(durations.items(), key=lambda kv: -sum(kv[1])):
        print(f"{state:22s} {len(v):8d} {statistics.mean(v):7.2f}")
    print("Snap to Surface ended:")
    for (to, cause), n in snap_exits.most_common():
        print(f"  {n:6d}  -> {to}: {cause}")
    print("sessions with a lift out of a surface snap:")
    for task in sorted(sessions):
        print(f"  {task:14s} {len(lifted[task])} of {len(sessions[task])}")
    if grasp_to_placed:
        print(f"grasp -> placed: {statistics.mean(grasp_to_placed):.2f} s mean over {len(grasp_to_placed)}")
    if args.grasps:
        print("Snap to Surface ends by gripper and held block (the tick before):")
        print(f"  {'gripper':9s} {'block':9s} {'lift-outs':>9s} {'other ends':>10s}")
        for grip in ("down", "sideways", "up"):
            for block in ("lying", "standing"):
                a, b = poses[("lift", grip, block)], poses[("other", grip, block)]
                if a or b:
                    print(f"  {grip:9s} {block:9s} {a:9d} {b:10d}")
    return 0


def _count_poses(folder: Path, snap_ends: list[tuple[dict, bool]], poses: collections.Counter) -> None:
    log = read_log(folder).to_pydict()
    row_of = {int(t): i for i, t in enumerate(log["tick"])}
    for e, lift in snap_ends:
        i = row_of.get(int(e.get("tick", 0)) - 1)
        hand, block = e.get("hand"), e.get("block")
        if i is None or not block or f"block.{block}.qw" not in log:
            continue
        ee = quat_to_matrix([log[f"{hand}.ee.{k}"][i] for k in ("qx", "qy", "qz", "qw")])
        rb = quat_to_matrix([log[f"block.{block}.{k}"][i] for k in ("qx", "qy", "qz", "qw")])
        down = -float(ee[2, 2])  # the approach axis (EE z) against world -z
        grip = "down" if down > 0.7 else ("sideways" if down > -0.3 else "up")
        poses[("lift" if lift else "other", grip, "standing" if abs(float(rb[2, 0])) > 0.7 else "lying")] += 1


if __name__ == "__main__":
    raise SystemExit(main())
