"""How long the support behaviors hold each hand, and how plane snaps end, in a study's sessions.

    python benchmarks/scan_support.py runs/study-v7-m23 [--mode m2]

Reads ``events.jsonl`` of every ``STUDY/*-MODE-seed*`` session folder and prints: per
behavior state, how often it was entered and how long it lasted on average; how Snap to
Surface ended (by cause, numbers removed); per task, the sessions in which the person
lifted out of a surface snap at least once; and the mean time from an operator ``grasp``
to that hand's next ``placed`` event.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import statistics
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--mode", default="m2")
    args = ap.parse_args()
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
                entered[hand] = (str(e.get("to")), t)
            elif e.get("type") == "operator":
                if e.get("event") == "grasp":
                    grasped[hand] = t
                elif e.get("event") == "placed" and hand in grasped:
                    grasp_to_placed.append(t - grasped.pop(hand))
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
