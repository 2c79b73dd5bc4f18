"""The operator's troubles and the robot's safety counters, summed over the sessions of studies.

    python benchmarks/scan_troubles.py runs/study-DIR [runs/study-DIR2 ...] [--by-task]

Counts, per mode, the operator's events in every session's `events.jsonl` (`grasp_failed`,
`placement_failed`, `repair`, `abandon_block`, `adjust`, ...), the knocked blocks and lost
blocks of `results.jsonl`, and sums the robot's `safety_clips` counters (joint limit,
clearance, escapes, IK restarts, wrist turns ...). With `--by-task` each task gets its own
rows. Folders are pooled; a session that appears in two of them is counted once.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

EVENTS = ("grasp_failed", "placement_failed", "repair", "abandon_block", "adjust", "clear_way", "set_down")
CLIPS = ("joint_limit", "joint_speed", "clearance", "clearance_escape", "ik_restart", "ik_restart_blocked",
         "wrist_flip", "wrist_flip_held")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("studies", nargs="+", type=Path, help="`subta study --output` folders")
    ap.add_argument("--by-task", action="store_true", help="one row per task and mode")
    args = ap.parse_args()
    seen: set[tuple] = set()
    rows: dict[tuple, collections.Counter] = collections.defaultdict(collections.Counter)
    for study in args.studies:
        results = study / "results.jsonl"
        if not results.is_file():
            print(f"error: {results}: no such file (not a `subta study` folder)", file=sys.stderr)
            return 2
        for n, line in enumerate(results.read_text(encoding="utf-8").splitlines(), 1):
            try:
                r = json.loads(line)
                key = (r["task"], r["mode"], int(r["seed"]))
            except (ValueError, KeyError, TypeError) as exc:
                print(f"error: {results}:{n}: not a session record ({exc})", file=sys.stderr)
                return 2
            if key in seen:
                continue
            seen.add(key)
            row = rows[(r["task"] if args.by_task else "all", r["mode"])]
            row["sessions"] += 1
            row["knocked"] += len(r.get("knocked") or [])
            row["lost"] += len(r.get("lost_blocks") or [])
            for k in CLIPS:
                row[k] += int((r.get("safety_clips") or {}).get(k, 0))
            ev = study / f"{key[0]}-{key[1]}-seed{key[2]}" / "events.jsonl"
            if ev.is_file():
                for e in map(json.loads, ev.read_text(encoding="utf-8").splitlines()):
                    if e.get("type") == "operator" and e.get("event") in EVENTS:
                        row[e["event"]] += 1
    cols = ["sessions", *EVENTS, "knocked", "lost", *CLIPS]
    print("| task | mode | " + " | ".join(cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for (task, mode), row in sorted(rows.items()):
        print(f"| {task} | {mode.upper()} | " + " | ".join(str(row[c]) for c in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
